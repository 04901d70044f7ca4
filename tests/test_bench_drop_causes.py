"""bench.drop_causes: drops joined on the run's start and on the agents' corrections."""

from __future__ import annotations

import json
from datetime import datetime

from bench.drop_causes import classify, correction_instants, main, run_drop_causes


def _log_line(t: float, frame: int) -> str:
    stamp = datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S,%f")[:-3]
    return f"{stamp} mrmap.agent INFO robot r0: moved into map frame {frame} (0.02 m, 0.001 rad)"


def test_log_lines_give_the_corrections_instants():
    t = 1_800_000_000.25
    text = "\n".join(["2026-12-21 05:50:25,283 mrmap.agent INFO robot r3: tiles", _log_line(t, 1),
                      _log_line(t + 2.5, 2)])
    got = correction_instants(text)
    assert len(got) == 2 and abs(got[0] - t) < 2e-3 and abs(got[1] - t - 2.5) < 2e-3


def test_drops_at_a_fleet_correction_are_enriched_the_rest_is_not():
    t0 = 1000.0
    corrections = {a: [t0 + 20.0 + 0.1 * k] for k, a in enumerate(("a", "b", "c"))}
    corrections["d"] = [t0 + 40.0]  # one agent alone: not a fleet correction
    drops = {"a": [t0 + 1.0, t0 + 20.3], "b": [t0 + 20.35, t0 + 50.0],
             "c": [t0 + 20.4], "d": [t0 + 20.45, t0 + 40.1]}
    out = classify(t0, t0 + 60.0, drops, corrections)
    assert out["timed_drops"] == 7 and out["start"] == 1
    assert out["fleet_corrections"] == 1 and out["corrections"] == 4
    fleet = out["fleet_correction"]
    assert fleet["drops"] == 4 and abs(fleet["coverage"] - 1.0 / 57.0) < 2e-3
    assert fleet["enrichment"] > 10  # 4 of 6 steady drops in 2 % of the time
    # a, b, c dropped near their own corrections, d near its own at 40 s, not at 20 s
    assert out["own_correction"]["drops"] == 4
    assert out["burst_quarter_seconds"] == {"all": 1, "start": 0, "fleet_correction": 1}
    # since the fleet correction at 20.0 s: 0.3-0.45 s (bins 2 and 3), 40.1 s and 50 s too far
    assert out["after_fleet_correction"][:4] == [0, 0, 2, 2]
    assert sum(out["after_fleet_correction"]) == 4
    # after their own: a 0.3 s, b 0.25 s, c 0.2 s, d 0.1 s (its drop at 20.45 s precedes any)
    own = out["after_own_correction"]
    assert own[:4] == [1, 1, 2, 0] and sum(own) == 4


def test_no_drop_near_any_correction_gives_zero_enrichment():
    corrections = {a: [30.0] for a in "abc"}
    out = classify(0.0, 60.0, {"a": [10.0, 50.0]}, corrections)
    assert out["fleet_correction"]["drops"] == 0 and out["fleet_correction"]["enrichment"] == 0


def test_a_run_folder_is_read(tmp_path, capsys):
    (tmp_path / "agents").mkdir()
    (tmp_path / "logs").mkdir()
    start = 1_800_000_000.0
    for k, rid in enumerate(("r0", "r1", "r2")):
        (tmp_path / "agents" / f"agent_{rid}.json").write_text(json.dumps({
            "robot_id": rid, "dropped": 2,
            "source": {"start_epoch_s": start, "ready_lag_s": -3.0, "wall_s": 60.0,
                       "dropped_at_s": [0.5, 30.2 + 0.01 * k]}}))
        (tmp_path / "logs" / f"agent_{rid}.log").write_text(_log_line(start + 30.0, 1) + "\n")
    out = run_drop_causes(tmp_path)
    assert out["dropped_total"] == 6 and out["start"] == 3
    assert out["fleet_correction"]["drops"] == 3 and out["own_correction"]["drops"] == 3
    assert main([str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out)["timed_drops"] == 6
    assert main([str(tmp_path / "nothing")]) == 2
