"""bench.latency --secure --concurrent --phased end to end: four real blocks of two fleets at
once (tcp, and --secure behind the delay relay), each fleet's lidars on the phase its block
planned, the slowed side's own verdict missed and the run's undecided without an A/A pair.
Slow: eight fleets of three agents start and run, two at a time, ~25 s a block."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

pytestmark = pytest.mark.slow

PERIOD_S = 0.025
OFFSET_MS = 5.0


def _phase_errors(out: Path, ref: float, shift_s: float) -> list[float]:
    """Every registration's capture instant against its robot's planned phase (robot k at
    ref + shift_s + k/3 of a scan period, modulo a period) [s]: the capture instants are
    planned (start + the scan's stamp), so these are rounding only."""
    errors = []
    for path in sorted((out / "agents").glob("agent_*.json")):
        summary = json.loads(path.read_text())
        k = int(summary["robot_id"][1:])
        planned = ref + shift_s + k * PERIOD_S / 3
        errors += [(row[1] - planned + PERIOD_S / 2) % PERIOD_S - PERIOD_S / 2
                   for row in summary["registration_timeline"]]
    return errors


def test_phased_blocks_set_the_fleets_phase_and_a_slowed_side_is_missed(tmp_path, capsys):
    from bench.latency import main

    # 40 ms per link each way: ~160 ms more per registration, far beyond any load's spread
    assert main(["--secure", "--concurrent", "--phased", "--blocks", "4", "--duration", "8",
                 "--modes", "tcp,secure", "--phase-offset-ms", str(OFFSET_MS),
                 "--no-loop-closure", "--slow-mode", "secure", "--slow-ms", "40",
                 "--out", str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    blocks = result["blocks"]
    assert [(b["offset_ms"], b["first"]) for b in blocks] == [
        (OFFSET_MS, "tcp"), (-OFFSET_MS, "secure"), (OFFSET_MS, "secure"), (-OFFSET_MS, "tcp")]
    for b in blocks:
        tcp_out, secure_out = (tmp_path / f"block{b['block']}_{m}" for m in ("tcp", "secure"))
        r0 = json.loads((tcp_out / "agents" / "agent_r0.json").read_text())
        ref = r0["registration_timeline"][0][1]
        for out, shift in ((tcp_out, 0.0), (secure_out, b["offset_ms"] / 1e3)):
            errors = _phase_errors(out, ref, shift)
            assert len(errors) > 30 and max(map(abs, errors)) < 2e-4  # --start-at's 0.1 ms
        assert b["samples"]["tcp"] > 0 and b["samples"]["secure"] > 0
        assert b["p99"]["ratio"] > 1.1 and b["slowed_ms"] == 40.0
    summary = result["summary"]["secure"]["p99"]
    assert summary["blocks"] == 4 and summary["interval"][0] > 1.1
    assert result["decided"]["secure"]["own_verdict"] == "missed"
    assert result["within_target"] == "undecided"  # no A/A pair beside it
    assert not result["decided"]["secure"]["aa_tight"]
