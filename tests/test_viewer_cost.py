"""What keeps the viewer cheap with many robots: the finest tiles come in the center's
batches, each installed at once; a busy tile on the agents' keys is decoded at most every
TILE_MIN_INTERVAL_S (its newest sample waits, none is lost), only each robot's newest pose
is decoded per drain, Foxglove trajectories reuse their poses and stay bounded, and the
viewer process lowers its own priority."""

import os
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from zenoh_pair import peer_sessions, recorder_on_peers, until

from mrmap.deploy.distributed import free_port
from mrmap.deploy.viewer.fleet import TILE_MIN_INTERVAL_S, FleetSubscriptions
from mrmap.deploy.viewer.foxglove_bridge import TRAJECTORY_MAX_POSES, TrailPoses
from mrmap.deploy.viewer.state import ViewState
from mrmap.protocol import keys
from mrmap.protocol.codec import encode, encode_tile_batch
from mrmap.protocol.messages import PoseStamped, Tile


def _tile(version: int, tx: int = 2, level: int = 0) -> bytes:
    return encode(Tile(level, tx, 3, version, np.full((64, 64), float(version), np.float32)))


@contextmanager
def _viewer_beside_a_center(counted_key: str, **streams):
    """(the fleet's session, the viewer's state, its subscriptions (FleetSubscriptions with
    `streams`), the samples of counted_key that reached the viewer's session: a second
    subscriber there, so they are in the ring too)."""
    center, viewer = peer_sessions()
    state = ViewState(0)
    fleet = FleetSubscriptions(viewer, "default", state, **streams)
    arrived: list = []
    counter = viewer.declare_subscriber(counted_key, lambda sample: arrived.append(1))
    try:
        yield center, state, fleet, arrived
    finally:
        counter.undeclare()
        fleet.close()
        viewer.close()
        center.close()


@pytest.mark.integration  # Zenoh sessions
def test_a_busy_tile_on_the_agents_keys_is_decoded_at_most_every_interval_its_newest_kept():
    with _viewer_beside_a_center(keys.tile_key("default", 0, 2, 3), agents_tiles=True) \
            as (center, state, fleet, arrived):
        pub = center.declare_publisher(keys.tile_key("default", 0, 2, 3))
        time.sleep(0.5)
        for version in (1, 2, 3):
            pub.put(_tile(version))
        assert until(lambda: len(arrived) == 3)
        time.sleep(0.2)
        assert fleet.drain_tiles(now=100.0) == 1
        assert state.tiles_since(0)[0].version == 3  # the newest of the three, decoded once
        pub.put(_tile(4))
        pub.put(_tile(5))
        assert until(lambda: len(arrived) == 5)
        time.sleep(0.2)
        # within the interval: taken from the channel, not decoded, waiting
        assert fleet.drain_tiles(now=100.0 + TILE_MIN_INTERVAL_S / 2) == 0
        assert fleet.tiles_waiting() == 1 and state.tiles_since(0)[0].version == 3
        assert fleet.drain_tiles(now=100.0 + TILE_MIN_INTERVAL_S) == 1
        assert state.tiles_since(0)[0].version == 5 and fleet.tiles_waiting() == 0
        pub.undeclare()


@pytest.mark.integration  # Zenoh sessions
def test_the_finest_tiles_come_as_the_centers_batches_each_installed_at_once():
    with _viewer_beside_a_center(keys.view_tiles_key("default", 0)) \
            as (center, state, fleet, arrived):
        pub = center.declare_publisher(keys.view_tiles_key("default", 0))
        time.sleep(0.5)
        pub.put(encode_tile_batch(0, [_tile(1), _tile(2, tx=4)]))
        pub.put(encode_tile_batch(0, [_tile(3)]))
        pub.put(encode_tile_batch(1, [_tile(9, level=1)]))  # another level's: refused
        assert until(lambda: len(arrived) == 3)
        time.sleep(0.2)
        # no decode interval: a batch holds each tile once a period
        assert fleet.drain_tiles(now=100.0) == 3 and fleet.tiles_waiting() == 0
        assert {(t.tx, t.version) for t in state.tiles_since(0)} == {(2, 3), (4, 2)}
        assert state.tile_samples_taken == 3
        pub.undeclare()


@pytest.mark.integration  # Zenoh sessions
def test_only_each_robots_newest_pose_is_decoded():
    with _viewer_beside_a_center(keys.robots_wildcard_key("default", keys.KeyKind.POSE),
                                 pose_stream=True) as (agents, state, fleet, arrived):
        pubs = {rid: agents.declare_publisher(keys.pose_key("default", rid))
                for rid in ("r0", "r1")}
        time.sleep(0.5)
        for k in range(10):
            for rid, pub in pubs.items():
                pub.put(encode(PoseStamped(rid, k * 0.025, (k * 0.1, 0.0, 0.0))))
        assert until(lambda: len(arrived) == 20)
        time.sleep(0.2)
        assert fleet.drain_poses() == 2  # one decode per robot, not one per pose
        assert {r.robot_id: r.pose for r in state.robots()} == {
            "r0": (0.9, 0.0, 0.0), "r1": (0.9, 0.0, 0.0)}
        assert fleet.drain_poses() == 0
        for pub in pubs.values():
            pub.undeclare()


def test_trail_poses_are_made_once_follow_the_trail_and_stay_bounded():
    poses = TrailPoses()  # foxglove Poses are opaque: checked by identity and count
    trail = [(0.1 * k, 0.0) for k in range(10)]
    made = list(poses.update(trail, 0))
    assert len(made) == 10
    trail += [(5.0, 1.0)]
    second = poses.update(trail, 0)
    assert len(second) == 11 and all(a is b for a, b in zip(second[:10], made, strict=True))
    # 3 points dropped from the trail's front: the poses follow
    third = poses.update(trail[3:], 3)
    assert len(third) == 8 and third[0] is made[3] and third[-1] is second[-1]
    # stamps started over: a new, shorter trail, new poses
    fresh = poses.update([(7.0, 0.0)], 0)
    assert len(fresh) == 1 and fresh[0] is not second[-1]
    long = [(0.01 * k, 0.0) for k in range(5 * TRAJECTORY_MAX_POSES)]
    sent = poses.update(long, 0)
    assert len(sent) <= TRAJECTORY_MAX_POSES and len(poses.poses) == len(long)
    assert sent[0] is poses.poses[0] and sent[-1] is poses.poses[-1]  # both ends kept


def test_lower_priority_nices_the_process_it_runs_in():
    code = ("import os; from mrmap.deploy.viewer.process import lower_priority; "
            "before = os.nice(0); after = lower_priority(3); print(before, after)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env={**os.environ})
    assert proc.returncode == 0, proc.stderr
    before, after = map(int, proc.stdout.split())
    assert after == min(before + 3, 19)  # the kernel caps niceness at 19 (tests run niced)


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE: Linux")
def test_the_idle_policy_covers_threads_started_before_and_after_it_but_the_kept():
    code = ("import os, threading\n"
            "from mrmap.deploy.viewer.idle_policy import threads_not_idle, use_idle_policy\n"
            "stop = threading.Event()\n"
            "kept = threading.Thread(target=stop.wait); kept.start()\n"
            "other = threading.Thread(target=stop.wait); other.start()\n"
            "n = use_idle_policy(keep=lambda tid: tid == kept.native_id)\n"
            "after = threading.Thread(target=stop.wait); after.start()\n"
            "print(n, threads_not_idle() == [kept.native_id], "
            "os.sched_getscheduler(after.native_id) == os.SCHED_IDLE)\n"
            "stop.set()\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    n, only_kept_left, after_idle = proc.stdout.split()
    # the caller and `other` set, `kept` left alone; a thread started later inherits it
    assert int(n) >= 2 and only_kept_left == "True" and after_idle == "True"


def test_zenoh_runtime_threads_are_told_apart_by_name():
    from mrmap.deploy.viewer.idle_policy import ZENOH_RUNTIME_THREADS, is_zenoh_runtime_thread

    assert {"rx", "tx", "net"} <= ZENOH_RUNTIME_THREADS
    assert not is_zenoh_runtime_thread(threading.get_native_id())  # "python" or pytest's


@pytest.mark.integration  # a process
def test_a_negative_nice_is_refused_in_one_line():
    from mrmap.deploy.distributed import cli_argv

    for command, extra in (("view", ["--no-http", "--no-foxglove"]),
                           ("record", ["--out", "x.mcap"])):
        proc = subprocess.run(cli_argv(command, "--nice", "-2", *extra, "--connect",
                                       f"tcp/127.0.0.1:{free_port()}"),
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.startswith(f"mrmap {command}: ")]
        assert len(lines) == 1 and "--nice" in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr


def test_the_kept_map_image_matches_one_drawn_from_scratch():
    from mrmap.deploy.viewer.map_image import MapImage, map_rgba

    rng = np.random.default_rng(1)
    state, kept = ViewState(0), MapImage()
    lo = (rng.standard_normal((64, 64)) * 5).astype(np.float32)
    lo[:5] = 0.0  # never observed: transparent
    for tx in range(3, 6):
        for ty in range(-2, 1):
            state.put_tile(tx, ty, 1, lo)
    map_rgba(state, kept)
    state.put_tile(9, -6, 2, np.full((64, 64), 3.0, np.float32))  # outside: the image grows
    state.put_tile(4, -1, 3, -lo)  # redrawn in place
    for _ in range(2):  # the second call draws nothing new and returns the same image
        rgba, origin, cell = map_rgba(state, kept)
        fresh, fresh_origin, _ = map_rgba(state)
        assert origin == fresh_origin and np.array_equal(rgba, fresh)
    assert kept.rgba.shape[0] > rgba.shape[0]  # grown with a margin, published cropped


def test_a_viewer_scan_keeps_every_kth_beam():
    from mrmap.protocol.messages import Scan
    from mrmap.robot_agent.scan_stream import decimated

    scan = Scan(1.0, -1.5, 3.0 / 540, 0.1, 30.0, np.arange(541, dtype=np.float32))
    half = decimated(scan, 360)
    assert len(half.ranges) == 271 and half.angle_increment == 2 * scan.angle_increment
    assert np.array_equal(half.ranges, scan.ranges[::2]) and half.angle_min == -1.5
    assert np.allclose(half.angles, scan.angles[::2])
    assert decimated(scan, 600) is scan
    from mrmap.protocol.codec import decode, encode
    from mrmap.protocol.messages import PoseScan

    sent = decode(encode(PoseScan("r0", (0.0, 0.0, 0.0), half)), expected_type=PoseScan)
    assert np.array_equal(sent.scan.ranges, scan.ranges[::2])  # a strided view encodes


@pytest.mark.integration  # Zenoh sessions
def test_the_recorder_logs_from_its_own_thread_every_sample_in_order(tmp_path):
    import threading

    from mcap.reader import make_reader

    from mrmap.protocol.codec import decode
    from mrmap.protocol.messages import Odometry

    path = tmp_path / "run.mcap"
    logging_threads = set()
    with recorder_on_peers(path) as (agent, _viewer, recorder):
        log = recorder._log
        recorder._log = lambda kind, sample: (
            logging_threads.add(threading.current_thread().name), log(kind, sample))
        pub = agent.declare_publisher(keys.raw_odom_key("default", "r0"))
        time.sleep(0.5)
        for k in range(200):  # a burst far above 40 Hz: the ring channel holds it
            pub.put(encode(Odometry("r0", k * 0.025, (k * 0.01, 0.0, 0.0))))
        assert until(lambda: recorder.counts.get("/mrmap/robot/r0/raw/odom") == 200)
        pub.undeclare()
    assert logging_threads == {"viewer-record"}  # never Zenoh's receiving thread
    with open(path, "rb") as f:
        stamps = [decode(m.data).stamp for _s, _c, m in make_reader(f).iter_messages()]
    assert stamps == [k * 0.025 for k in range(200)]


@pytest.mark.integration  # Zenoh sessions
def test_batched_raw_frames_are_recorded_frame_by_frame_as_a_drivers_are(tmp_path):
    from mcap.reader import make_reader

    from mrmap.deploy.mcap_replay import read_recording
    from mrmap.protocol.messages import RawFrames, Scan

    def scan(stamp: float) -> Scan:
        return Scan(stamp, -1.0, 0.01, 0.1, 30.0, np.linspace(1.0, 5.0, 201, dtype=np.float32))

    path = tmp_path / "run.mcap"
    with recorder_on_peers(path) as (agent, _viewer, recorder):
        pub = agent.declare_publisher(keys.raw_frames_key("default", "r0"))
        time.sleep(0.5)
        for b in range(5):  # 5 puts of 8 frames
            stamps = tuple((8 * b + k) * 0.025 for k in range(8))
            pub.put(encode(RawFrames("r0", stamps, tuple((t, 0.0, 0.0) for t in stamps),
                                     tuple(scan(t) for t in stamps))))
        # another robot's batch on r0's key is refused, not recorded as r0's
        pub.put(encode(RawFrames("r1", (9.0,), ((0.0, 0.0, 0.0),), (scan(9.0),))))
        assert until(lambda: recorder.counts.get("/mrmap/robot/r0/raw/scan") == 40
                     and recorder.skipped == 1)
        pub.undeclare()
    with open(path, "rb") as f:
        topics = {c.topic for _s, c, _m in make_reader(f).iter_messages()}
    assert topics == {"/mrmap/robot/r0/raw/scan", "/mrmap/robot/r0/raw/odom"}
    robot = read_recording(path)["r0"]  # what `mrmap replay FILE.mcap` reads
    assert robot.odom_stamps == [k * 0.025 for k in range(40)]
    assert [s.stamp for s in robot.scans] == [k * 0.025 for k in range(40)]
    assert np.allclose(robot.scans[7].ranges, np.linspace(1.0, 5.0, 201), atol=6e-4)


@pytest.mark.integration  # Zenoh sessions
def test_the_viewer_draws_each_robots_newest_registration_and_asks_agents_for_nothing():
    from mrmap.protocol.messages import Registration, Scan

    agents, viewer = peer_sessions()
    state = ViewState(0)
    fleet = FleetSubscriptions(viewer, "default", state)
    tokens = []
    watcher = agents.liveliness().declare_subscriber(
        keys.alive_viewers_wildcard_key("default"), lambda s: tokens.append(str(s.key_expr)),
        history=True)
    arrived = []  # a second subscriber in the viewer's session: samples are in the ring too
    counter = viewer.declare_subscriber(
        keys.robots_wildcard_key("default", keys.KeyKind.REGISTER),
        lambda sample: arrived.append(1))
    try:
        pubs = {rid: agents.declare_publisher(keys.register_key("default", rid))
                for rid in ("r0", "r1")}
        time.sleep(0.5)
        for k in range(5):
            for rid, pub in pubs.items():
                scan = Scan(k * 0.1, -1.0, 0.01, 0.1, 30.0, np.full(201, 1.0 + k, np.float32))
                pub.put(encode(Registration(rid, "boot1", k + 1, k * 0.1, (k * 0.5, 0.0, 0.0),
                                            (0.0, 0.0, 0.0), scan, sent_at=time.time())))
        assert until(lambda: len(arrived) == 10)
        time.sleep(0.2)
        assert fleet.drain_scans() == 2  # one decode per robot, not one per registration
        robots = {r.robot_id: r for r in state.robots()}
        assert {rid: r.scan_pose for rid, r in robots.items()} == {
            "r0": (2.0, 0.0, 0.0), "r1": (2.0, 0.0, 0.0)}
        assert float(robots["r0"].scan_raw.ranges[0]) == 5.0
        assert fleet.drain_scans() == 0
        assert tokens == []  # no alive/viewer token: the agents' scan streams stay off
        for pub in pubs.values():
            pub.undeclare()
    finally:
        counter.undeclare()
        watcher.undeclare()
        fleet.close()
        viewer.close()
        agents.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness: Linux")
def test_the_outputs_threads_run_niced_and_the_callers_thread_does_not():
    import threading

    from mrmap.deploy.viewer.process import on_lowered_thread

    me = threading.get_native_id()
    base = os.getpriority(os.PRIO_PROCESS, me)
    seen = {}

    def make():
        def worker():
            seen["worker"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        t = threading.Thread(target=worker)
        t.start()
        t.join()
        seen["maker"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        return "made"

    assert on_lowered_thread(3, make) == "made"
    assert seen == {"maker": min(19, base + 3), "worker": min(19, base + 3)}
    assert os.getpriority(os.PRIO_PROCESS, me) == base  # the page path's thread: as it was

    def fails():
        raise ValueError("no")
    with pytest.raises(ValueError):
        on_lowered_thread(3, fails)


@pytest.mark.integration  # Zenoh sessions
def test_poses_from_registrations_ask_the_agents_for_no_pose_stream():
    from mrmap.protocol.messages import Registration, Scan

    agents, viewer = peer_sessions()
    pose_pub = agents.declare_publisher(keys.pose_key("default", "r0"))
    reg_pub = agents.declare_publisher(keys.register_key("default", "r0"))
    state = ViewState(0)
    streaming = FleetSubscriptions(viewer, "default", ViewState(0), pose_stream=True)
    try:
        # a viewer on the pose stream is what the agent's pose publisher matches
        assert until(lambda: pose_pub.matching_status.matching)
        streaming.close()
        assert until(lambda: not pose_pub.matching_status.matching)
        fleet = FleetSubscriptions(viewer, "default", state)  # the default
        assert until(lambda: reg_pub.matching_status.matching)
        time.sleep(0.3)
        assert not pose_pub.matching_status.matching  # no pose goes anywhere
        arrived = []  # a second subscriber in the viewer's session: samples are in the ring too
        counter = viewer.declare_subscriber(keys.register_key("default", "r0"),
                                            lambda sample: arrived.append(1))
        time.sleep(0.3)
        scan = Scan(0.0, -1.0, 0.01, 0.1, 30.0, np.full(201, 2.0, np.float32))
        for k in range(3):
            reg_pub.put(encode(Registration("r0", "boot1", k + 1, 5.0 + k, (k * 0.5, 1.0, 0.25),
                                            (0.0, 0.0, 0.0), scan, sent_at=time.time())))
        assert until(lambda: len(arrived) == 3)
        time.sleep(0.2)
        counter.undeclare()
        assert fleet.drain_scans() == 1  # the newest registration: its scan and its pose
        assert fleet.drain_poses() == 0
        robot = {r.robot_id: r for r in state.robots()}["r0"]
        assert robot.pose == (1.0, 1.0, 0.25) and robot.stamp == 7.0
        assert robot.scan_pose == (1.0, 1.0, 0.25)
        fleet.close()
    finally:
        pose_pub.undeclare()
        reg_pub.undeclare()
        viewer.close()
        agents.close()
