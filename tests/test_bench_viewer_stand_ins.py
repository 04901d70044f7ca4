"""bench.viewer's stand-ins do what their runs claim: the null recorder declares the
recorder's token (what makes the agents send raw frames) and subscribes to the recorder's
keys so that a publisher's put reaches it, while the burner spins no more than its share;
and a run's slow frames are counted per 10 s from the agents' summaries."""

import contextlib
import json
import threading
import time

import pytest
import zenoh
from zenoh_pair import until

from bench.viewer import slow_frame_figures
from bench.viewer_stand_ins import burner, null_observer
from mrmap.deploy.distributed import free_port
from mrmap.protocol import keys
from mrmap.protocol.endpoints import zenoh_config_json


def test_slow_frames_are_counted_per_10_s_of_the_run(tmp_path):
    start = 1000.0
    summaries = {"r0": {"frames": 100, "slow": 3, "kept": [
        {"at_epoch_s": 1001.0, "runq_ms": 20.0}, {"at_epoch_s": 1025.0, "runq_ms": 30.0},
        {"at_epoch_s": 1026.0, "runq_ms": None}]},
                 "r1": {"frames": 50, "slow": 7, "kept": [{"at_epoch_s": 1009.9,
                                                          "runq_ms": 40.0}]}}
    for rid, s in summaries.items():
        (tmp_path / f"agent_{rid}.json").write_text(json.dumps({"slow_frames": s}))
    (tmp_path / "agent_r2.json").write_text("{}")  # an agent of before the slow-frame clock
    figures = slow_frame_figures(tmp_path, start)
    assert figures["slow_frames"] == 10 and figures["frames"] == 150
    assert figures["slow_frames_kept_by_10s"] == [2, 0, 2]
    assert figures["slow_frames_runq_median_ms"] == 30.0


def test_no_summaries_give_no_slow_frames(tmp_path):
    assert slow_frame_figures(tmp_path, 0.0) == {
        "slow_frames": 0, "frames": 0, "slow_frames_kept_by_10s": [],
        "slow_frames_runq_median_ms": None}


def test_the_burner_spins_no_more_than_its_share_and_stops():
    stop = threading.Event()
    thread = threading.Thread(target=lambda: burner(0.2, stop))
    c0, t0 = time.process_time(), time.monotonic()
    thread.start()
    stop.wait(1.0)  # this thread sleeps: the process's CPU meanwhile is the burner's
    stop.set()
    thread.join(5)
    cpu, wall = time.process_time() - c0, time.monotonic() - t0
    assert not thread.is_alive()
    # at most its share and one period's overshoot (less when the cores are busy: it runs
    # under SCHED_IDLE, so no lower bound holds on a loaded machine)
    assert cpu <= 0.2 * wall + 0.03


@contextlib.contextmanager
def _fleet_and_null_observer(recorder: bool, *more):
    """A fleet's peer session, and a null observer thread (not yet started) connected to
    it: null_observer(port, recorder, stop, *more); stopped, joined and closed on the way
    out."""
    port = free_port()
    fleet = zenoh.open(zenoh.Config.from_json5(zenoh_config_json(
        "peer", listen=[f"tcp/127.0.0.1:{port}"])))
    stop = threading.Event()
    thread = threading.Thread(target=null_observer, args=(port, recorder, stop, *more))
    try:
        yield fleet, thread, stop
    finally:
        stop.set()
        if thread.is_alive():
            thread.join(10)
        fleet.close()


@pytest.mark.integration  # Zenoh sessions
def test_the_null_recorder_holds_the_recorders_token_and_takes_its_keys():
    with _fleet_and_null_observer(True) as (fleet, thread, stop):
        tokens = fleet.liveliness().declare_subscriber(
            keys.alive_recorders_wildcard_key("default"), zenoh.handlers.FifoChannel(16),
            history=True)
        frames = fleet.declare_publisher(keys.raw_frames_key("default", "r0"))
        register = fleet.declare_publisher(keys.register_key("default", "r0"))
        pose = fleet.declare_publisher(keys.pose_key("default", "r0"))
        truth = fleet.declare_publisher(keys.truth_key("default", "r0"))
        thread.start()
        # an agent's raw-frame stream starts on this token; its raw frames find a subscriber
        assert until(lambda: tokens.try_recv() is not None)
        assert until(lambda: frames.matching_status.matching)
        assert until(lambda: register.matching_status.matching)
        # declared together: the recorder takes the poses and truth from the raw frames
        assert not pose.matching_status.matching and not truth.matching_status.matching
        stop.set()
        thread.join(10)
        assert not thread.is_alive()
        assert until(lambda: not frames.matching_status.matching)


def test_the_recorder_streams_costs_are_each_mode_against_none_in_its_pair():
    from bench.viewer_recorder_streams import summary

    rows = [{"mode": "none", "cpu_percent": 1.0, "frame_thread_cpu_percent": 0.8},
            {"mode": "observer", "cpu_percent": 1.25, "frame_thread_cpu_percent": 0.8,
             "receiver_cpu_percent": 0.3},
            {"mode": "recorder", "cpu_percent": 2.0, "frame_thread_cpu_percent": 1.0,
             "receiver_cpu_percent": 1.5},
            {"mode": "none", "cpu_percent": 2.0, "frame_thread_cpu_percent": 1.5},
            {"mode": "observer", "cpu_percent": 2.0, "frame_thread_cpu_percent": 1.5,
             "receiver_cpu_percent": 0.2},
            {"mode": "recorder", "cpu_percent": 3.5, "frame_thread_cpu_percent": 2.0,
             "receiver_cpu_percent": 1.0}]
    by_mode = summary(rows, ["observer", "recorder"])
    assert by_mode["observer"]["publisher_cost_percent"] == [0.25, 0.0]
    assert by_mode["recorder"]["publisher_cost_percent"] == [1.0, 1.5]
    assert by_mode["recorder"]["frame_thread_cost_percent"] == [0.2, 0.5]
    assert by_mode["recorder"]["receiver_cpu_percent"] == [1.5, 1.0]
    assert set(summary(rows[:3], ["observer", "observer"])) == {"observer#0", "observer#1"}


@pytest.mark.integration  # processes over loopback
def test_only_a_recorder_makes_the_agent_like_publisher_send_raw_frames():
    from bench.viewer_recorder_streams import run_once

    none, recorder = run_once("none", 1.0), run_once("recorder", 1.0)
    assert none["raw_frames_sent"] == 0 and "receiver_cpu_percent" not in none
    assert recorder["raw_frames_sent"] > 0 and recorder["receiver_cpu_percent"] is not None


@pytest.mark.integration  # Zenoh sessions
def test_the_null_recorder_with_pose_and_truth_takes_every_robots_pose_and_truth_too():
    with _fleet_and_null_observer(True, False, True) as (fleet, thread, _stop):
        pose = fleet.declare_publisher(keys.pose_key("default", "r7"))
        truth = fleet.declare_publisher(keys.truth_key("default", "r7"))
        thread.start()
        assert until(lambda: pose.matching_status.matching and truth.matching_status.matching)
