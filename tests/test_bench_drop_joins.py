"""bench.drop_joins: steady drops joined on an agent's collections, registrations and acks, the
center's installs and the host's steal, each with its coverage and enrichment."""

from __future__ import annotations

import json

from bench.drop_causes import run_drop_causes
from bench.drop_joins import join, machine_spans, merged, start_detail


def test_a_drop_joins_its_own_agents_windows_only():
    spans = {"a": [(10.0, 10.2)], "b": [(30.0, 30.2)]}
    drops = {"a": [10.1, 30.1], "b": [10.1, 50.0]}
    out = join(drops, lambda agent: spans.get(agent, []), 3.0, 63.0)
    assert out["drops"] == 1 and out["of_steady"] == 4  # a's at 10.1; b's 10.1 is not b's
    assert abs(out["coverage"] - 0.2 / 60.0) < 1e-3
    assert out["enrichment"] > 50
    none = join(drops, lambda agent: [], 3.0, 63.0)
    assert none["drops"] == 0 and none["enrichment"] is None  # no coverage: no ratio


def test_the_hosts_stolen_periods_become_spans():
    series = {"period_s": 0.25, "rows": [[100.25, 0.0, 40.0], [100.5, 12.0, 30.0],
                                         [100.75, 9.0, 0.0], [101.0, 1.0, 0.5]]}
    assert machine_spans(series, lambda steal, idle: steal >= 5.0) == [(100.25, 100.75)]
    assert machine_spans(series, lambda steal, idle: idle <= 1.0) == [(100.5, 101.0)]
    assert merged([(3.0, 4.0), (1.0, 2.0), (1.5, 2.5)]) == [(1.0, 2.5), (3.0, 4.0)]


def test_the_start_by_bin_not_ready_agents_and_slow_first_frames():
    summaries = [{"robot_id": "a", "source": {"ready_lag_s": 0.4,
                                              "first_work_ms": [80.0, 3.0, 30.0]}},
                 {"robot_id": "b", "source": {"ready_lag_s": -2.0, "first_work_ms": [2.0]}}]
    out = start_detail(summaries, {"a": [100.1, 100.3, 104.0], "b": [102.9]}, 100.0)
    assert out["by_bin_since_first_capture"][:2] == [1, 1]
    assert out["by_bin_since_first_capture"][11] == 1 and sum(
        out["by_bin_since_first_capture"]) == 3  # 104.0 s is past the start's 3 s
    assert out["agents_not_ready"] == ["a"]
    assert out["first_frames_over_one_period"] == {"a": [[0, 80.0], [2, 30.0]]}


def test_a_run_folder_gives_every_join(tmp_path):
    (tmp_path / "agents").mkdir()
    (tmp_path / "center").mkdir()
    start = 1_800_000_000.0
    for rid in ("r0", "r1"):
        (tmp_path / "agents" / f"agent_{rid}.json").write_text(json.dumps({
            "robot_id": rid, "dropped": 2,
            "collector": {"collections": [5, 1, 1], "max_ms": [1.0, 2.0, 40.0],
                          "full_at_epoch_s": [start + 20.0] if rid == "r0" else []},
            "registration_timeline": [[0, start + 40.0, start + 40.01, start + 40.05]],
            "source": {"start_epoch_s": start, "ready_lag_s": -3.0, "wall_s": 60.0,
                       "dropped_at_s": [20.05, 40.02]}}))
    (tmp_path / "center" / "center_stages.json").write_text(json.dumps(
        {"installs": [[start + 20.0, start + 20.01]], "saves": [[start + 50.0, start + 51.0]]}))
    (tmp_path / "machine_series.json").write_text(json.dumps(
        {"period_s": 0.25, "rows": [[start + 40.25, 20.0, 0.0]]}))
    joins = run_drop_causes(tmp_path)["joins"]
    assert joins["full_collection"]["drops"] == 1  # r0's at 20.05 s; r1 had no collection
    assert joins["full_collection"]["collections"] == [10, 2, 2]
    assert joins["center_install"]["drops"] == 2 and joins["center_install"]["installs"] == 1
    assert joins["own_registration"]["drops"] == 2 and joins["own_ack"]["drops"] == 0
    assert joins["center_save"]["drops"] == 0
    assert joins["machine_stolen"]["drops"] == 2 and joins["machine_no_idle"]["drops"] == 2


def test_a_drop_is_joined_on_the_slow_frame_just_before_it():
    from bench.drop_joins import slow_frame_causes

    frames = [{"at_epoch_s": 10.0, "wall_ms": 60.0, "cpu_ms": 55.0, "installed": 4,
               "corrected": True, "registered": False, "looked": False, "collections": 0,
               "stages_ms": {"installs": 50.0, "match": 10.0}},
              {"at_epoch_s": 20.0, "wall_ms": 40.0, "cpu_ms": 5.0, "installed": 0,
               "corrected": False, "registered": True, "looked": False, "collections": 1,
               "runq_ms": 30.0,
               "stages_ms": {"installs": 1.0, "match": 39.0}}]
    summaries = [{"robot_id": "a", "slow_frames": {"kept": frames}}, {"robot_id": "b"}]
    # a: one right after each slow frame, one with none before it; b: no slow frames; one
    # start drop (before steady0) is not counted
    drops = {"a": [1.0, 10.07, 20.05, 30.0], "b": [10.07]}
    out = slow_frame_causes(summaries, drops, 3.0)
    assert out["drops"] == 4 and out["with_slow_frame"] == 2
    assert out["computed"] == 1 and out["waited"] == 1 and out["waited_in_run_queue"] == 1
    assert out["longest_stage"] == {"installs": 1, "match": 1}
    assert out["did"] == {"installed": 1, "corrected": 1, "registered": 1, "looked": 0,
                          "collected": 1}
