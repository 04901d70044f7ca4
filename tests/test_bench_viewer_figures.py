"""bench.viewer's figures can fall short: a tile version shown late or never counts against
the page's target, and a recording that holds fewer raw scans than the agents handled did
not keep up; its size per robot-minute and bytes by topic kind are reported."""

import foxglove
import numpy as np
import pytest

from bench.viewer import (
    TileArrivals,
    _recording,
    kinds_ratio,
    tile_to_page_latency,
    topic_kind,
)
from mrmap.deploy.viewer.raw_record import schema_for
from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Scan


def _arrivals(rows) -> TileArrivals:
    a = TileArrivals()
    for tile, t, version in rows:
        a.by_tile.setdefault(tile, []).append((t, version))
    return a


def test_tile_to_page_counts_late_and_missing_versions():
    center = _arrivals([((0, 0), 10.0, 1), ((0, 0), 10.1, 2), ((1, 0), 10.0, 1),
                        ((2, 0), 10.0, 7)])
    page = _arrivals([((0, 0), 10.3, 2),  # covers versions 1 and 2 (0.3 s, 0.2 s)
                      ((1, 0), 12.0, 1)])  # 2 s late; tile (2, 0) never shown
    figures = tile_to_page_latency(center, page)
    assert figures["n"] == 3 and figures["missing"] == 1
    assert abs(figures["max_s"] - 2.0) < 1e-9 and figures["within_target"] < 1.0


def test_a_recording_short_of_the_handled_scans_did_not_keep_up(tmp_path):
    path = tmp_path / "run.mcap"
    context = foxglove.Context()
    writer = foxglove.open_mcap(str(path), context=context)
    channel = foxglove.Channel("/mrmap/robot/r0/raw/scan", message_encoding="msgpack",
                               schema=schema_for(keys.KeyKind.RAW_SCAN), context=context)
    for k in range(90):
        channel.log(encode(Scan(k * 0.025, -1.0, 0.01, 0.1, 30.0,
                                np.full(201, 2.0, np.float32))))
    writer.close()
    short = _recording(path, robots=1, duration_s=60.0, handled=100)
    assert short["recorded_raw_scans"] == 90 and not short["recording_kept_up"]
    assert _recording(path, robots=1, duration_s=60.0, handled=90)["recording_kept_up"]
    assert short["recording_mb_per_robot_minute"] == round(path.stat().st_size / 1e6, 3)
    assert set(short["recording_payload_bytes_by_kind"]) == {"mrmap/raw/scan"}


def test_topic_kinds_drop_the_robot_id():
    assert topic_kind("/robots/r3/scan") == "robots/scan"
    assert topic_kind("/mrmap/robot/r10/raw/odom") == "mrmap/raw/odom"
    assert topic_kind("/map") == "map" and topic_kind("/center/stats") == "center/stats"


def test_the_tile_to_page_delay_is_split_along_the_path_where_stamped():
    center = _arrivals([((0, 0), 10.0, 1), ((1, 0), 10.0, 1)])
    page = _arrivals([((0, 0), 10.5, 1), ((1, 0), 10.2, 1)])
    # tile (0, 0): taken 0.1 s after the center sent it, decoded 0.3 s later, pushed at
    # once, at the page 0.1 s after; tile (1, 0) carries no stamps (not counted in stages)
    page.add_stamps([[0, 0, 1, 10.1, 10.4, 10.4]])
    figures = tile_to_page_latency(center, page)
    assert figures["n"] == 2 and figures["stamped_share"] == 0.5
    stages = figures["stages"]
    assert abs(stages["to_viewer"]["p50_s"] - 0.1) < 1e-6
    assert abs(stages["decode_wait"]["p99_s"] - 0.3) < 1e-6
    assert stages["to_push"]["p50_s"] == 0.0
    assert abs(stages["push"]["mean_in_tail_s"] - 0.1) < 1e-6


def test_viewer_pair_refuses_a_baseline_that_is_no_checkout(tmp_path, capsys):
    from bench.viewer_pair import main

    assert main(["--baseline", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--baseline" in err[0] and "deploy/viewer/" in err[0]


def test_a_process_cpu_reading_grows_with_work():
    import os

    from bench.viewer_pair import process_cpu_s

    before = process_cpu_s(os.getpid())
    sum(k * k for k in range(2_000_000))
    assert process_cpu_s(os.getpid()) > before
    assert process_cpu_s(2**22 + 12345) is None  # no such process


def test_the_run_plan_alternates_pairs_and_adds_a_control_run():
    from bench.viewer import pairs_of, run_plan

    assert run_plan(1, False) == ["without", "with"]
    plan = run_plan(2, True)
    assert plan == ["without", "with", "with", "without", "without"]
    rows = [{"n": k} for k in range(len(plan))]
    # each run with a viewer against the run without next to it; the control run is left
    assert [(a["n"], b["n"]) for a, b in pairs_of(plan, rows)] == [(0, 1), (3, 2)]
    assert run_plan(5, False, "without,with-normal,with-no-record") == [
        "without", "with-normal", "with-no-record"]
    with pytest.raises(ValueError):
        run_plan(1, False, "without,wiht")


def test_two_runs_without_a_viewer_give_the_noise_and_refuse_nothing_missing():
    from bench.viewer import noise_ratios

    rows = [{"latency_p99_ms": 100.0}, {"latency_p99_ms": 150.0}, {"latency_p99_ms": None},
            {"latency_p99_ms": 75.0}]
    assert noise_ratios(rows, "latency_p99_ms") == [1.5]
    assert noise_ratios(rows[:1], "latency_p99_ms") == []


def test_bench_viewer_refuses_an_unknown_run_kind_in_one_line(capsys):
    from bench.viewer import main

    assert main(["--runs", "without,sometimes"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench.viewer: --runs")


def test_the_recordings_cost_is_the_with_runs_against_the_no_record_runs():
    runs = {"with": [{"latency_p99_ms": 300.0}, {"latency_p99_ms": 500.0}],
            "with-no-record": [{"latency_p99_ms": 200.0}], "without": []}
    assert kinds_ratio(runs, "with", "with-no-record", "latency_p99_ms") == 2.0
    assert kinds_ratio(runs, "with", "without", "latency_p99_ms") is None
    assert kinds_ratio(runs, "with", "with-no-record", "viewer_cpu_percent") is None
