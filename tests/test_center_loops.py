"""Loop closure in the center: the synthetic corridor loop driven through a real center over
real Zenoh on loopback (its own port, multicast off) by a robot whose estimate drifts; the
center closes the loop on its own thread, the robot's correction inbox receives and applies
the corrections (later registrations say their frame), the center writes the optimized and
the live trajectory; a restarted center rebuilds the same graph from its write-ahead log.
Plus the frame book and the writer-side install, without Zenoh."""

from __future__ import annotations

import json
import logging
import queue
import time

import numpy as np
import pytest
import zenoh
from center_thread import CenterThread
from loop_world import drifted, loop_path, loop_scans

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.center.corrections import CORRECTIONS_NAME, FrameBook
from mrmap.center.loop_closure_thread import SUMMARY_NAME, _with_late
from mrmap.deploy.distributed import free_port
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scans
from mrmap.mapping.rerender import RenderBatch
from mrmap.protocol import keys, se2
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.endpoints import zenoh_config_json
from mrmap.protocol.messages import Ack, Registration
from mrmap.protocol.tum import read_tum
from mrmap.robot_agent.corrections import CorrectionInbox

FLEET = "default"


class _Tracker:
    """What CorrectionInbox moves: a pose in the robot's current map frame."""

    def __init__(self):
        self.correction = (0.0, 0.0, 0.0)  # start frame -> current frame

    def reframe(self, t) -> None:
        self.correction = se2.compose(t, self.correction)


def _wait(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def corridor():
    rng = np.random.default_rng(7)
    truth = loop_path()
    return truth, drifted(truth, 0.004, rng), loop_scans(truth, rng)


def _drive(port: int, truth, estimate, scans) -> tuple[CorrectionInbox, list]:
    """The robot: each scan registered at its drifting estimate in its current frame, the
    next one only once the previous one is acked; corrections applied as they come."""
    conf = zenoh_config_json("peer", connect=[f"tcp/127.0.0.1:{port}"],
                             listen=["tcp/127.0.0.1:0"])
    acks: queue.Queue = queue.Queue()
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        alive = []
        token_sub = session.liveliness().declare_subscriber(
            keys.alive_center_key(FLEET), lambda s: alive.append(s.kind), history=True)
        ack_sub = session.declare_subscriber(
            keys.ack_key(FLEET, "r0"),
            lambda s: acks.put(decode(s.payload.to_bytes(), expected_type=Ack)))
        inbox = CorrectionInbox(session, FLEET, "r0")
        pub = session.declare_publisher(keys.register_key(FLEET, "r0"),
                                        reliability=zenoh.Reliability.RELIABLE)
        _wait(lambda: zenoh.SampleKind.PUT in alive, 300, "the center")  # cold: compiles
        time.sleep(0.5)  # the center's subscriber reaches this peer
        tracker, sent = _Tracker(), []
        for k, (est, scan) in enumerate(zip(estimate, scans, strict=True)):
            inbox.apply_due(tracker, 1 << 40, k)  # the tiles do not matter here
            if k == len(scans) - 1:  # the loop thread may lag the acks: the last scan waits
                _wait(lambda k=k: inbox.apply_due(tracker, 1 << 40, k) or inbox.frame >= 1,
                      30, "a correction before the last scan")
            pose = se2.compose(tracker.correction, tuple(est))
            reg = Registration("r0", "boot1", k, float(scan.stamp), pose, tuple(est), scan,
                               frame=inbox.frame)
            pub.put(encode(reg))
            sent.append(reg)
            deadline = time.monotonic() + 30
            while True:  # bounded: 30 s per registration
                ack = acks.get(timeout=max(0.01, deadline - time.monotonic()))
                if ack.durable and ack.seq >= k:
                    break
        deadline = time.monotonic() + 10.0  # a correction sent with the last batch
        while True:  # bounded: 10 s (the loop thread may lag the last acks under load)
            inbox.apply_due(tracker, 1 << 40, len(scans))
            if inbox.applied or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        inbox.close()
        for s in (token_sub, ack_sub):
            s.undeclare()
    return inbox, sent


@pytest.mark.integration
def test_the_center_closes_the_corridor_loop_and_rebuilds_it_after_a_restart(tmp_path,
                                                                             corridor, caplog):
    truth, estimate, scans = corridor
    out = tmp_path / "center"
    config = CenterConfig(robots=(RobotEntry("r0", tuple(truth[0])),), out_dir=out,
                          save_period_s=0.0, stats_period_s=0.2, tile_max_rate_hz=0.0,
                          coarse_tile_max_rate_hz=0.0)
    port = free_port()
    center = CenterThread(config, port)
    try:
        inbox, sent = _drive(port, truth, estimate, scans)
    finally:
        center.close()
    first = json.loads((out / SUMMARY_NAME).read_text())
    assert first["summary"]["accepted"] >= 3
    assert first["summary"]["corrections_sent"] >= 1
    assert first["summary"]["nodes"] == len(scans)
    # at shutdown: the end-of-run search (every 2nd node, within its 8 s budget) and batch
    assert first["summary"]["final_searched"] >= 1
    # the corrections reached the robot, and its registrations said which frame they were in
    assert len(inbox.applied) >= 1 and inbox.frame >= 1
    assert max(r.frame for r in sent) >= 1
    assert (out / CORRECTIONS_NAME).exists()
    # optimized: back on the truth; live: drifted (the drift the loop had to remove)
    _, best = read_tum(out / "robot_r0.tum")
    opt_err = np.hypot(*(best[:, :2] - truth[:, :2]).T)
    open_err = np.hypot(*(estimate[:, :2] - truth[:, :2]).T)
    assert open_err.max() > 1.5
    assert opt_err[-1] < 0.1 and opt_err.max() < 0.2 * open_err.max()
    _, online = read_tum(out / "robot_r0.online.tum")
    np.testing.assert_allclose(online, np.array([r.pose for r in sent]), atol=1e-9)

    # a restarted center: the same graph from the write-ahead log, nothing new to send
    caplog.set_level(logging.INFO, logger="mrmap.center")
    center = CenterThread(config, free_port())
    _wait(lambda: "loop closure: rebuilt" in caplog.text, 120, "the rebuild")
    center.close()
    again = json.loads((out / SUMMARY_NAME).read_text())
    assert again["summary"]["rebuilt"] == len(scans)
    assert again["summary"]["accepted"] >= 3
    a = np.array([n[4] for n in first["nodes"]])
    b = np.array([n[4] for n in again["nodes"]])
    assert np.percentile(np.hypot(*(a[:, :2] - b[:, :2]).T), 95) < 0.05


def test_the_frame_book_moves_stale_poses_into_the_newest_frame_and_survives_a_restart(
        tmp_path):
    path = tmp_path / CORRECTIONS_NAME
    book = FrameBook(path)
    t1, t2 = (0.5, -0.2, 0.1), (-0.1, 0.3, -0.05)
    assert book.add("r0", t1)[0] == 1
    g, since = book.add("r0", t2)
    assert g == 2 and since == pytest.approx(se2.compose(t2, t1))
    p = (3.0, 1.0, 0.4)
    assert book.to_newest("r0", p, 2) == p
    assert book.to_newest("r0", p, 1) == pytest.approx(se2.compose(t2, p))
    assert book.to_newest("r0", p, 0) == pytest.approx(se2.compose(t2, se2.compose(t1, p)))
    assert book.to_newest("r1", p, 0) == p
    assert book.to_start("r0", book.to_newest("r0", p, 1), 2) == pytest.approx(
        book.to_start("r0", p, 1))
    with open(path, "a") as f:
        f.write('{"robot": "r0", "gener')  # a torn last line
    again = FrameBook(path)
    assert again.generation("r0") == 2
    assert again.to_newest("r0", p, 0) == pytest.approx(book.to_newest("r0", p, 0))


def test_registrations_applied_after_a_render_are_kept_when_it_is_installed():
    rng = np.random.default_rng(5)
    truth = loop_path(0.5)[:20]
    scans = loop_scans(truth, rng)
    params = RegisterConfig()
    early = TileStore()
    register_scans(early, truth[:10], scans[:10], params)
    tiles = {key: early.tile(*key)[0].copy() for key in early.all_tiles()}
    # the batch the loop thread rendered from the first 10; the writer applied 10 more since
    late = [Registration("r0", "b", k, 0.0, tuple(truth[k]), (0.0, 0.0, 0.0), scans[k])
            for k in range(10, 20)]
    merged = _with_late(early.geometry, RenderBatch(tiles, np.arange(10)), late, params)
    full = TileStore()
    register_scans(full, truth, scans, params)
    for key, data in merged.tiles.items():
        np.testing.assert_allclose(data, full.tile(*key)[0], atol=1e-5)


def test_live_poses_in_two_frames_are_put_on_the_optimized_graph():
    from mrmap.deploy.loop_outputs import live_frames, optimized_trajectory

    rng = np.random.default_rng(3)
    truth = loop_path(0.5)[:12]
    t1 = (0.3, -0.1, 0.05)  # correction 1, from scan 6 on the robot is in frame 1
    frames = live_frames(len(truth), [[6, 1]])
    assert frames.tolist() == [0] * 6 + [1] * 6
    drift = (0.2, 0.1, 0.02)  # the live estimate: the truth seen through a drifted frame
    live0 = np.asarray(se2.compose(drift, truth))
    live = np.where(frames[:, None] == 1, np.asarray(se2.compose(t1, live0)), live0)
    nodes = [["r0", float(k), int(frames[k]), live[k].tolist(), truth[k].tolist()]
             for k in range(0, 12, 3)]  # every third scan registered; optimized = the truth
    graph = {"nodes": nodes, "frames": {"r0": [[0.0, 0.0, 0.0], list(t1)]}}
    stamps = np.arange(12, dtype=float) + rng.uniform(0, 0.5)
    got = optimized_trajectory(graph, "r0", stamps, live, frames)
    np.testing.assert_allclose(got, truth, atol=1e-9)


@pytest.mark.integration
def test_the_agent_waits_for_the_new_tiles_and_skips_a_lost_correction():
    from mrmap.protocol.messages import Correction

    conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{free_port()}"])
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        inbox = CorrectionInbox(session, FLEET, "r0")
        pub = session.declare_publisher(keys.correction_key(FLEET, "r0"))
        tracker = _Tracker()
        t1, t2, t3 = (0.2, 0.0, 0.01), (0.0, -0.1, 0.0), (0.05, 0.05, -0.02)
        since = se2.compose(t1, (0.0, 0.0, 0.0))
        pub.put(encode(Correction("r0", 1, t1, since, map_version=10)))
        _wait(lambda: not inbox._queue.empty(), 10, "the correction")
        assert not inbox.apply_due(tracker, 9, 0, now=100.0)  # its tiles are not here yet
        assert inbox.apply_due(tracker, 10, 1, now=100.1)
        assert inbox.frame == 1 and tracker.correction == pytest.approx(t1)
        since3 = se2.compose(t3, se2.compose(t2, since))  # correction 2 never arrives
        pub.put(encode(Correction("r0", 3, t3, since3, map_version=20)))
        pub.put(encode(Correction("r0", 1, t1, since, map_version=10)))  # a stale repeat
        _wait(lambda: inbox._queue.qsize() >= 2, 10, "the corrections")
        assert inbox.apply_due(tracker, 0, 2, now=200.0 + 0.0) is False
        assert inbox.apply_due(tracker, 0, 3, now=200.0 + 2.0)  # held at most HOLD_S
        assert inbox.frame == 3 and tracker.correction == pytest.approx(since3)
        assert inbox.applied == [[1, 1], [3, 3]]
        inbox.close()
