"""bench.wal_sync runs both WALs side by side and reports each one's sync times."""

import json

from bench.wal_sync import main


def test_wal_sync_reports_both_variants(tmp_path, capsys):
    assert main(["--seconds", "0.5", "--rate", "40", "--rotate-s", "0.2",
                 "--dir", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["appended_ms"]["n"] == out["prepared_ms"]["n"] == 20
    assert 0 < out["prepared_ms"]["p50"] <= out["prepared_ms"]["max"]
    assert isinstance(out["prepared_p99_lower"], bool)
    assert list(tmp_path.iterdir()) == []  # its folders are removed


def test_wal_sync_refuses_a_zero_rate(capsys):
    assert main(["--rate", "0"]) == 2
    assert "bench.wal_sync:" in capsys.readouterr().err
