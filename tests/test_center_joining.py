"""Robots with an unknown start in the center (center/joining.py), over a real center and
real Zenoh on loopback (its own port, multicast off): r0 (known start) maps the synthetic
corridor loop, r1 (no initial pose in the roster) registers in its own frame; the center
keeps r1's registrations out of the shared map, places it, installs its kept scans in the
shared frame and sends its correction; one that never overlaps stays unjoined and never
touches the shared map; a restarted center keeps the unplaced (and the joined) state."""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from center_thread import CenterThread
from loop_world import drifted, loop_path, loop_scans
from scipy.ndimage import binary_dilation
from synthetic_world import ROOM_SEGMENTS, raycast

from mrmap.center.config import CenterConfig, RobotEntry, center_config_from_dict
from mrmap.center.joining import JOINS_NAME, SUMMARY_NAME
from mrmap.center.mapfiles import SNAPSHOT_NAME, load_snapshot
from mrmap.deploy.distributed import free_port
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scans
from mrmap.protocol import keys, se2
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.endpoints import zenoh_config_json
from mrmap.protocol.messages import Ack, Registration
from mrmap.robot_agent.corrections import CorrectionInbox

FLEET = "default"
JOIN_AT = 50  # r1's scans start here on the loop: its own frame's origin is truth[JOIN_AT]


class _Tracker:
    """What CorrectionInbox moves: the transform from the robot's own frame to its current."""

    def __init__(self):
        self.correction = (0.0, 0.0, 0.0)

    def reframe(self, t) -> None:
        self.correction = se2.compose(t, self.correction)


class _Robot:
    """One robot's registrations over its own session: each sent once the previous one is
    acknowledged (30 s at most each), its corrections applied as they come."""

    def __init__(self, session, rid: str, boot: str = "boot1"):
        self.rid = rid
        self.boot = boot
        self._acks: queue.Queue = queue.Queue()
        self._sub = session.declare_subscriber(
            keys.ack_key(FLEET, rid),
            lambda s: self._acks.put(decode(s.payload.to_bytes(), expected_type=Ack)))
        self.inbox = CorrectionInbox(session, FLEET, rid)
        self._pub = session.declare_publisher(keys.register_key(FLEET, rid),
                                              reliability=zenoh.Reliability.RELIABLE)
        self.tracker = _Tracker()
        self.seq = 0

    def send(self, own_pose, scan) -> Registration:
        self.inbox.apply_due(self.tracker, 1 << 40, self.seq)
        pose = se2.compose(self.tracker.correction, tuple(own_pose))
        reg = Registration(self.rid, self.boot, self.seq, float(scan.stamp), pose, pose, scan,
                           frame=self.inbox.frame)
        self._pub.put(encode(reg))
        deadline = time.monotonic() + 30
        while True:
            ack = self._acks.get(timeout=max(0.01, deadline - time.monotonic()))
            if ack.durable and ack.seq >= self.seq:
                break
        self.seq += 1
        return reg

    def close(self) -> None:
        self.inbox.close()
        self._sub.undeclare()


def _session(port: int):
    conf = zenoh_config_json("peer", connect=[f"tcp/127.0.0.1:{port}"],
                             listen=["tcp/127.0.0.1:0"])
    return zenoh.open(zenoh.Config.from_json5(conf))


def _wait_for_center(session) -> None:
    alive = []
    sub = session.liveliness().declare_subscriber(
        keys.alive_center_key(FLEET), lambda s: alive.append(s.kind), history=True)
    deadline = time.monotonic() + 300  # cold: the center compiles its kernels
    while zenoh.SampleKind.PUT not in alive:
        assert time.monotonic() < deadline, "no center"
        time.sleep(0.05)
    sub.undeclare()
    time.sleep(0.5)  # the center's subscriber reaches this peer


def _config(out, r0_start) -> CenterConfig:
    return CenterConfig(robots=(RobotEntry("r0", tuple(r0_start)), RobotEntry("r1", None)),
                        out_dir=out, save_period_s=0.0, stats_period_s=0.2,
                        tile_max_rate_hz=0.0, coarse_tile_max_rate_hz=0.0)


def _tiles_equal(a: TileStore, b: TileStore) -> bool:
    if a.all_tiles() != b.all_tiles():
        return False
    return all(np.allclose(a.tile(*t)[0], b.tile(*t)[0], atol=1e-4) for t in a.all_tiles())


def test_a_roster_robot_without_an_initial_pose_is_an_unknown_start():
    config = center_config_from_dict({"robots": [{"id": "r0", "initial_pose": [1, 2, 0]},
                                                 {"id": "r1"}]})
    assert config.unknown_start_ids == {"r1"}
    assert "initial_pose" not in config.to_toml().split('id = "r1"')[1]


@pytest.mark.integration
def test_an_unknown_start_robot_is_placed_joins_and_survives_a_restart(tmp_path):
    rng = np.random.default_rng(11)
    truth = loop_path()
    scans = loop_scans(truth, rng)
    out = tmp_path / "center"
    config = _config(out, truth[0])
    origin = tuple(truth[JOIN_AT])
    center = CenterThread(config, port := free_port())
    try:
        with _session(port) as session:
            _wait_for_center(session)
            r0, r1 = _Robot(session, "r0"), _Robot(session, "r1")
            for k in range(0, 140):
                r0.send(truth[k], scans[k])
            r1_sent, last = [], len(truth) - 5
            for k in range(JOIN_AT, last):
                r1_sent.append(r1.send(se2.between(origin, tuple(truth[k])), scans[k]))
            # the search runs beside the writer (from a cold cache it compiles first): the
            # last scans go once the placement is in, so they are sent in the shared frame
            deadline = time.monotonic() + 300
            while not r1.inbox.applied and time.monotonic() < deadline:
                r1.inbox.apply_due(r1.tracker, 1 << 40, r1.seq)
                time.sleep(0.1)
            for k in range(last, len(truth)):
                r1_sent.append(r1.send(se2.between(origin, tuple(truth[k])), scans[k]))
            r0.close()
            r1.close()
            # r1's agent restarted afresh in its own frame (a simulator's body restarts at
            # its start): its first registration in frame 0 gets it its placement again
            again = _Robot(session, "r1", boot="boot2")
            again.send((0.0, 0.0, 0.0), scans[JOIN_AT])
            deadline = time.monotonic() + 10
            while not again.inbox.applied and time.monotonic() < deadline:
                again.inbox.apply_due(again.tracker, 1 << 40, again.seq)
                time.sleep(0.1)
            again.close()
            # told its robot's newest frame: the placement (1), or a loop closure after it
            assert again.inbox.frame >= 1, "the restarted agent was not told its placement"
    finally:
        center.close()
    # placed within 0.1 m / 2 degrees: the correction is shared <- own, i.e. truth[JOIN_AT]
    # (loop closure may move it on after: frame 1 is the placement, later ones closures)
    assert r1.inbox.frame >= 1 and r1.inbox.applied[0][1] == 1, "r1 got no correction"
    joined = json.loads((out / SUMMARY_NAME).read_text())["robots"]["r1"]
    assert joined["joined"] is True and joined["joined_after_s"] > 0
    d = se2.between(origin, tuple(joined["transform"]))
    assert math.hypot(d[0], d[1]) < 0.1 and math.degrees(abs(d[2])) < 2.0
    d = se2.between(origin, r1.tracker.correction)  # where its agent went on from
    assert math.hypot(d[0], d[1]) < 0.1 and math.degrees(abs(d[2])) < 2.0
    # it went on in the shared frame: 1, or a closure's frame when one came with the placement
    assert any(r.frame >= 1 for r in r1_sent)
    # the shared map: r0's scans and all of r1's, each where it truly was
    store = load_snapshot(out / SNAPSHOT_NAME)
    ref = TileStore()
    register_scans(ref, truth[:140], scans[:140], RegisterConfig())
    register_scans(ref, truth[JOIN_AT:], scans[JOIN_AT:], RegisterConfig())
    assert set(store.all_tiles()) == set(ref.all_tiles())
    occ_ref = ref.dense(0)[0] > 1.0
    occ = binary_dilation(store.dense(0)[0] > 1.0)  # within a cell (5 cm)
    assert occ.shape == occ_ref.shape and (occ & occ_ref).sum() > 0.95 * occ_ref.sum()

    # restarted: still joined (the joins file), nothing re-sent, the same map recovered
    center = CenterThread(config, free_port())
    time.sleep(1.0)
    center.close()
    again = json.loads((out / SUMMARY_NAME).read_text())["robots"]["r1"]
    assert again["joined"] is True and again["transform"] == joined["transform"]
    assert len((out / JOINS_NAME).read_text().splitlines()) == 1
    # (rebuilt from the log: r1's scans in the shared frame again; the graph re-rendered)
    occ = binary_dilation(load_snapshot(out / SNAPSHOT_NAME).dense(0)[0] > 1.0)
    assert occ.shape == occ_ref.shape and (occ & occ_ref).sum() > 0.95 * occ_ref.sum()


@pytest.mark.integration
def test_an_unknown_start_robot_that_never_overlaps_stays_apart_across_a_restart(tmp_path):
    """r0 maps the synthetic room; r1 drives the corridor loop, nowhere in it: r1 is never
    placed, the shared map is exactly r0's, and a restarted center has r1's kept scans back
    (and still keeps them out)."""
    rng = np.random.default_rng(5)
    room = [(x, y, th) for x, y, th in ((-3.0, -2.0, 0.0), (-1.0, 1.5, 0.5), (1.0, -2.0, 1.0),
                                        (4.5, -1.5, 2.0), (4.5, 4.0, 3.0), (0.0, 4.2, -2.5),
                                        (-3.0, 4.0, -1.5), (2.5, 0.5, 0.2))]
    room_scans = [raycast(p, ROOM_SEGMENTS, rng=rng, stamp=0.1 * k)
                  for k, p in enumerate(room)]
    truth = loop_path()[:60]
    scans = loop_scans(truth, rng)
    out = tmp_path / "center"
    config = _config(out, room[0])
    center = CenterThread(config, port := free_port())
    try:
        with _session(port) as session:
            _wait_for_center(session)
            r0, r1 = _Robot(session, "r0"), _Robot(session, "r1")
            for p, s in zip(room, room_scans, strict=True):
                r0.send(p, s)
            for k in range(len(truth)):
                r1.send(se2.between(tuple(truth[0]), tuple(truth[k])), scans[k])
            time.sleep(2.0)  # the searches run
            assert r1.inbox.frame == 0
            r0.close()
            r1.close()
    finally:
        center.close()
    summary = json.loads((out / SUMMARY_NAME).read_text())["robots"]["r1"]
    assert summary["joined"] is False and summary["joined_after_s"] is None
    assert summary["kept_scans"] == len(truth) and summary["attempts"] >= 1
    assert summary["why"] == "never_overlapped"
    ref = TileStore()
    register_scans(ref, room, room_scans, RegisterConfig())
    assert _tiles_equal(load_snapshot(out / SNAPSHOT_NAME), ref)
    assert (out / "private_r1.pgm").exists()  # its own map, in its own frame

    center = CenterThread(config, free_port())
    time.sleep(1.0)
    center.close()
    again = json.loads((out / SUMMARY_NAME).read_text())["robots"]["r1"]
    assert again["joined"] is False and again["kept_scans"] == len(truth)
    assert _tiles_equal(load_snapshot(out / SNAPSHOT_NAME), ref)


def test_unplaced_robots_found_in_each_others_maps_are_placed_together():
    """Without Zenoh: a thread plays the writer (the map copies, the installs), this one
    sends the registrations and runs the search passes. r1 starts unknown on the loop's
    far side; r2, unknown too, drives only where r1 has been; r0 (the shared map) maps the
    loop's first 14 m late: r2 is linked to r1 (found in its private map) and both are
    placed once r1 reaches r0's part, each within 0.1 m / 2 degrees."""
    from mrmap.center.corrections import FrameBook
    from mrmap.center.joining import CenterJoining

    rng = np.random.default_rng(3)  # the scans of test_unknown_start's serial case
    truth = loop_path()
    drifted(truth, 0.002, rng)
    scans = loop_scans(truth, rng)
    store = TileStore()
    version0 = store.map_version
    sent = []
    joining = CenterJoining({"r1", "r2"}, store.geometry, RegisterConfig(), FrameBook(None),
                            publish_correction=lambda rid, payload: sent.append(rid))
    starts = {"r1": 100, "r2": 118}

    def reg(rid, seq, k):
        own = se2.between(tuple(truth[starts[rid]]), tuple(truth[k]))
        return Registration(rid, "b", seq, float(scans[k].stamp), own, own, scans[k])

    stop = threading.Event()
    inbox: queue.Queue = queue.Queue()

    def writer():  # as MapWriter: kept apart, or moved into the shared frame and drawn
        deadline = time.monotonic() + 600
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                r = inbox.get(timeout=0.005)
            except queue.Empty:
                r = None
            if r is not None:
                if not joining.holds(r.robot_id):
                    r = joining.to_shared(r)
                    register_scans(store, [r.pose], [r.scan], RegisterConfig())
                joining.keep(r)
                inbox.task_done()
            joining.service(store)

    thread = threading.Thread(target=writer, daemon=True)
    thread.start()
    try:
        for i, k in enumerate(range(100, len(truth))):
            inbox.put(reg("r1", i, k))
            if 0 <= i - 70 < 57:
                inbox.put(reg("r2", i - 70, 118 + i - 70))
            if k >= 200:  # r0 (known start) maps the first 14 m only now
                inbox.put(Registration("r0", "b", k - 200, 0.0, tuple(truth[k - 200]),
                                       tuple(truth[k - 200]), scans[k - 200]))
            inbox.join()  # applied (bounded: the writer ends within 600 s)
            joining.search_pass(stop)
        deadline = time.monotonic() + 30  # the writer installs the placements
        while len(joining.joins) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stop.set()
        thread.join(30)
    assert set(joining.joins) == {"r1", "r2"}, joining.summary()
    assert joining.joins["r2"].via == "r1"
    for rid, rec in joining.joins.items():
        d = se2.between(tuple(truth[starts[rid]]), rec.transform)
        assert math.hypot(d[0], d[1]) < 0.1 and math.degrees(abs(d[2])) < 2.0, (rid, d)
        assert joining.frames.generation(rid) == 1
    assert sorted(sent) == ["r1", "r2"] and store.map_version > version0
    assert not joining.holds("r1") and not joining.holds("r2")


def test_without_the_pose_graph_live_poses_before_the_placement_are_moved_by_it():
    from mrmap.deploy.unknown_start import distributed_joining, placed_trajectories

    t = (5.0, -2.0, 0.7)  # shared <- own
    own = np.array([[0.0, 0.0, 0.0], [0.5, 0.1, 0.05], [1.0, 0.2, 0.1]])
    live = own.copy()
    live[2] = se2.compose(t, tuple(own[2]))  # from scan 2 on the agent is in frame 1
    joining = {"r1": {"start": "unknown", "joined": True, "transform": list(t)},
               "r0": {"start": "known", "joined": True}}
    summaries = {"r1": {"corrections": [[2, 1]]}, "r0": {"corrections": []}}
    r0 = (np.arange(3.0), own.copy())
    got = placed_trajectories({"r1": (np.arange(3.0), live), "r0": r0}, summaries, joining)
    np.testing.assert_allclose(got["r1"][1], np.asarray(se2.compose(t, own)), atol=1e-12)
    np.testing.assert_allclose(got["r0"][1], own)  # a known start is left as it is
    assert distributed_joining(Path("/nonexistent"), ["r0"]) == {
        "r0": {"start": "known", "joined": True, "joined_after_s": 0.0}}


def test_an_agent_with_an_unknown_start_and_an_initial_pose_is_refused_in_one_line(capsys):
    from mrmap.deploy.cli import main

    assert main(["agent", "--robot", "r1", "--unknown-start", "--initial-pose=1,2,0"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("mrmap agent: --unknown-start")
