"""bench.latency --secure --concurrent end to end: two real fleets at once (tcp, and --secure
behind the delay relay), one stop, the windows' verdict says missed. Slow: two fleets of
three agents start and run for ~25 s."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

pytestmark = pytest.mark.slow


def test_a_fleet_slowed_on_one_side_is_missed(tmp_path, capsys):
    from bench.latency import main

    # 40 ms per link each way: ~160 ms more per registration, far beyond any load's spread
    assert main(["--secure", "--concurrent", "--pairs", "1", "--duration", "25",
                 "--window", "2", "--no-loop-closure", "--slow-mode", "secure",
                 "--slow-ms", "40", "--out", str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    p99 = result["windowed"]["secure"]["p99"]["median_of_windows"]
    assert p99["windows"] >= 5 and p99["bound"] is not None
    assert result["within_target"] == p99["verdict"] == "missed"
    assert result["slowed"] == {"mode": "secure", "delay_ms_each_way": 40.0}
    slowed = next(r for r in result["runs"] if r["mode"] == "secure")
    assert slowed["slowed_ms"] == 40.0 and slowed["stages_ms"]["link_in"][0] > 40.0
    # both fleets stopped at the one planned instant, and only their own robots registered
    stops = {json.loads((tmp_path / f"pair0_{m}" / "stop_at.json").read_text())["stop_at"]
             for m in ("tcp", "secure")}
    assert len(stops) == 1
    for run in result["runs"]:  # another fleet's agents in this center would double it
        assert 0 < run["samples_all"] <= run["registered_total"] < 1.5 * run["samples_all"]
