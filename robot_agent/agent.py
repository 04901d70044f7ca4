"""`run_agent`: one robot's process body.

Order of events: open the session; subscribe to tiles and acks (callbacks only decode and
enqueue); declare publishers and the liveliness token; wait for the center; query the whole
map into the replica; then per frame: install queued tiles, PositionUpdate + Optimization,
publish the pose (and truth in simulation), and when the gate says so a registration, kept
until acknowledged (resent on ack timeout). In fast mode the agent stays within
`max_unacked` registrations of the center, so it never outruns the shared map.
"""

from __future__ import annotations

import gc
import json
import logging
import queue
import threading
import time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import zenoh

from mrmap.mapping.grid import TileStore
from mrmap.mapping.se2 import between, compose
from mrmap.mapping.tracking import RobotTracker
from mrmap.protocol import keys
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Ack, MapMeta, PoseStamped, Registration, Scan, Tile
from mrmap.protocol.tum import TumAppender

from .collector_pauses import CollectorPauses
from .config import AgentConfig, SourceKind
from .errors import AgentError
from .outbox_store import CreatedRecords, DurableOutbox, created_path, outbox_path
from .replica import INSTALLS_PER_SCAN, MapReplica
from .sources import Frame, SimSource, ZenohRawSource
from .tile_subscriptions import INSTALL_PERIOD_S, TileSubscriptions

log = logging.getLogger("mrmap.agent")
# every-tile samples held for the matching thread until the robot's first look (then the
# tiles of its view, one channel each); beyond, the oldest go (a newer version of a tile
# supersedes them). <= 35 MB
TILE_CHANNEL_SAMPLES = 2048
# the robot's view (the tiles it subscribes to) is taken from every this many scans: it
# changes with tiles of 3.2 m, and taking it cost ~0.2 ms a scan with 12 agents on 2 cores
VIEW_EVERY_SCANS = 4


@dataclass
class AgentResult:
    robot_id: str
    boot_id: str
    scans: int = 0  # frames handled
    optimized: int = 0  # scans matched against the map
    registrations: int = 0  # registrations created
    acked: int = 0  # registrations acknowledged by the center
    resent: int = 0
    held_for_center: int = 0  # created while the center was away: not put, resent on return
    dropped: int = 0  # scans the paced source dropped because the agent was late
    source: dict = field(default_factory=dict)  # the sim source's SensorTiming summary
    outbox_dropped: int = 0  # registrations a full outbox dropped (oldest first)
    outbox_reloaded: int = 0  # earlier boots' unacknowledged registrations resent
    outbox_pending: int = 0  # still unacknowledged at exit (kept in the outbox file)
    resumed_from: list | None = None  # the center's last registered pose, when resumed
    latency_ms: list[float] = field(default_factory=list)  # capture -> ack (tiles back) [ms]
    ack_rtt_ms: list[float] = field(default_factory=list)  # registration sent -> its ack [ms]
    replica_at_first_match: dict = field(default_factory=dict)
    replica: dict = field(default_factory=dict)  # MapReplica.counts() at the end
    collector: dict = field(default_factory=dict)  # CollectorPauses.summary()
    center_tiles_at_start: int = 0  # tiles answered by the initial query
    wall_s: float = 0.0
    sim_s: float = 0.0
    stamps: list[float] = field(default_factory=list)
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    truth_stamps: list[float] = field(default_factory=list)
    truth: list[tuple[float, float, float]] = field(default_factory=list)

    def summary(self) -> dict:
        lat = np.asarray(self.latency_ms, dtype=np.float64)
        p50, p99 = (np.percentile(lat, [50, 99]).tolist() if lat.size else (0.0, 0.0))
        return {"robot_id": self.robot_id, "boot_id": self.boot_id, "scans": self.scans,
                "captured": self.source.get("captured", self.scans), "source": self.source,
                "optimized": self.optimized, "registrations": self.registrations,
                "acked": self.acked, "resent": self.resent, "dropped": self.dropped,
                "held_for_center": self.held_for_center,
                "outbox": {"dropped": self.outbox_dropped, "reloaded": self.outbox_reloaded,
                           "pending": self.outbox_pending},
                "resumed_from": self.resumed_from,
                "latency_ms": {"p50": p50, "p99": p99, "n": int(lat.size)},
                "latency_samples_ms": [round(v, 3) for v in self.latency_ms],
                "ack_rtt_ms": _percentiles(self.ack_rtt_ms),
                "replica_at_first_match": self.replica_at_first_match,
                "replica": self.replica, "collector": self.collector,
                "center_tiles_at_start": self.center_tiles_at_start,
                "wall_s": self.wall_s, "sim_s": self.sim_s,
                "stamps": self.stamps, "poses": [list(p) for p in self.poses],
                "truth_stamps": self.truth_stamps, "truth": [list(p) for p in self.truth]}


def _percentiles(values: list[float]) -> dict:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"p50": 0.0, "p99": 0.0, "n": 0}
    p50, p99 = np.percentile(a, [50, 99]).tolist()
    return {"p50": p50, "p99": p99, "n": int(a.size)}


class RegistrationLink:
    """The registration publisher (reliable, congestion control block) and the ack
    subscriber, both re-declared by `renew` before a timed-out resend. Measured
    (partition-10s, Zenoh 1.10.2, a robot router with an uplink): after the uplink was
    reopened, the agent's liveliness token reached the center again, but in one run not one
    of its 2,309 resent registrations did, and in another the registrations did but no ack
    came back, for the rest of the run, while tiles flowed: a declared publisher or
    subscriber can keep stale routes; declared anew, it asks its router afresh."""

    def __init__(self, session: zenoh.Session, register_key: str, ack_key: str, on_ack):
        self._session = session
        self._register_key = register_key
        self._ack_key = ack_key
        self._on_ack = on_ack
        self._pub, self._sub = self._declare()
        self.renewed = 0

    def _declare(self):
        pub = self._session.declare_publisher(
            self._register_key, reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK)
        return pub, self._session.declare_subscriber(self._ack_key, self._on_ack)

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)

    def renew(self) -> None:
        old = (self._pub, self._sub)
        self._pub, self._sub = self._declare()  # the new ones first: no gap for acks
        for entity in old:
            entity.undeclare()
        self.renewed += 1

    def undeclare(self) -> None:
        self._pub.undeclare()
        self._sub.undeclare()


class _AckInbox:
    """Ack callback: decode + enqueue; the matching thread drains it (or waits on it)."""

    def __init__(self, robot_id: str):
        self._robot_id = robot_id
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.center_back = threading.Event()  # set when the center's token (re)appears
        # False from the center's token leaving until it (or an ack) is back: a registration
        # put then would reach a restarted center before the resend of the older ones, and
        # be refused as a gap (seen in CI: the new center's subscriber is up before its token)
        self.center_present = True

    def on_center_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.center_back.set()
        self.center_present = sample.kind == zenoh.SampleKind.PUT

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            ack = decode(sample.payload.to_bytes(), expected_type=Ack)
        except DecodeError as e:
            log.warning("refused ack: %s", e)
            return
        if ack.robot_id == self._robot_id:
            self.center_present = True  # whatever its token's routes say
            self.queue.put((ack, time.time()))


def _center_alive(session: zenoh.Session, fleet: str) -> bool:
    replies = session.liveliness().get(keys.alive_center_key(fleet), timeout=1.0)
    return any(r.ok is not None for r in replies)


def _query_map(session: zenoh.Session, fleet: str, replica_inbox, timeout_s: float):
    """Every current tile (queued into the replica) and the meta (returned, or None)."""
    meta, tiles = None, 0
    replies = session.get(keys.map_query_key(fleet), consolidation=zenoh.ConsolidationMode.NONE,
                          timeout=timeout_s)
    for reply in replies:
        sample = reply.ok
        if sample is None:
            continue
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if key == keys.map_meta_key(fleet):
            try:
                meta = decode(payload, expected_type=MapMeta)
            except DecodeError as e:
                log.warning("refused map meta: %s", e)
        else:
            replica_inbox(key, payload)
            tiles += 1
    return meta, tiles


def run_agent(conf_json5: str, config: AgentConfig,
              stop: threading.Event | None = None) -> AgentResult:
    """Run one robot until its source is finished or `stop` is set; returns its figures and
    writes them (plus TUM trajectories) into config.out_dir if given."""
    stop = stop or threading.Event()
    rid, fleet = config.robot_id, config.fleet
    keys.check_id(rid)
    boot_id = uuid.uuid4().hex
    result = AgentResult(rid, boot_id)
    source = _make_source(config)
    initial_pose = config.initial_pose
    if initial_pose is None:
        if not hasattr(source, "start_pose"):
            raise AgentError(f"robot {rid}: --initial-pose is needed with the zenoh source")
        initial_pose = source.start_pose
    # compile (or load) the kernels before joining, so the first scans are not late; a
    # source with no scan yet is warmed on a stand-in (kernels depend on dtypes, not sizes)
    warm_up(config, source.peek_scan() if isinstance(source, SimSource) else _stand_in_scan())
    gc.freeze()  # start-up objects out of the collector's way: full collections paused 36-94 ms
    pauses = CollectorPauses()
    g = config.mapping.grid
    t_start = time.monotonic()
    with zenoh.open(zenoh.Config.from_json5(conf_json5)) as session:
        acks = _AckInbox(rid)
        # tiles wait in a Zenoh ring channel (no GIL on Zenoh's threads), drained by the
        # matching thread (MapReplica.apply_pending); those before the query are in its reply
        # fast mode: no wall-clock hold on a tile (one wall second is many sim ones)
        tile_subs = TileSubscriptions(session, fleet, TILE_CHANNEL_SAMPLES,
                                      install_period_s=0.0 if config.fast else INSTALL_PERIOD_S)
        subs = [
                session.liveliness().declare_subscriber(
                    keys.alive_center_key(fleet),
                    lambda s: (acks.on_center_token(s), tile_subs.on_center_token(s)))]
        if isinstance(source, ZenohRawSource):
            subs += [
                session.declare_subscriber(keys.raw_scan_key(fleet, rid),
                                           lambda s: source.on_scan(s.payload.to_bytes())),
                session.declare_subscriber(keys.raw_odom_key(fleet, rid),
                                           lambda s: source.on_odom(s.payload.to_bytes())),
                session.declare_subscriber(keys.truth_key(fleet, rid),
                                           lambda s: source.on_truth(s.payload.to_bytes()))]
        pose_pub = session.declare_publisher(keys.pose_key(fleet, rid))
        truth_pub = session.declare_publisher(keys.truth_key(fleet, rid)) \
            if isinstance(source, SimSource) else None
        reg_link = RegistrationLink(session, keys.register_key(fleet, rid),
                                   keys.ack_key(fleet, rid), acks.on_sample)
        token = session.liveliness().declare_token(keys.alive_robot_key(fleet, rid))
        try:
            deadline = time.monotonic() + config.center_wait_s
            while not stop.is_set() and not _center_alive(session, fleet):
                if time.monotonic() > deadline:
                    log.warning("robot %s: no center after %.0f s; starting anyway", rid,
                                config.center_wait_s)
                    acks.center_present = False  # its registrations wait for it (or an ack)
                    break
                stop.wait(0.2)
            pending_query: list = []
            meta, result.center_tiles_at_start = _query_map(
                session, fleet, lambda k, p: pending_query.append((k, p)),
                config.query_timeout_s)
            geometry = TileGeometry(meta.resolution, meta.levels, meta.tile_size) if meta \
                else TileGeometry(g.resolution, g.levels, g.tile_size)
            if (geometry.resolution, geometry.levels, geometry.tile_size) != \
                    (g.resolution, g.levels, g.tile_size):
                log.warning("robot %s: the center's map geometry %s differs from ours; "
                            "using the center's", rid, geometry)
            replica = MapReplica(TileStore(geometry), tile_subs, on_view=tile_subs.follow)
            tile_subs.on_reply = replica.on_tile_sample
            for key, payload in pending_query:
                replica.on_tile_sample(key, payload)
            replica.apply_pending()
            resume_from = _query_last(session, config) if config.resume else None
            if isinstance(source, SimSource):
                # the view's subscriptions declared before the sensor starts: with 12 agents
                # starting together, each first scan's work was 20-110 ms
                replica.look_at(initial_pose, source.peek_scan())
                replica.prepare()
            log.info("robot %s (boot %s): map replica has %d tiles from the query", rid,
                     boot_id, len(replica.store.all_tiles()))
            _track(config, source, initial_pose, resume_from, replica, acks, pose_pub,
                   truth_pub, reg_link, result, stop)
        finally:
            token.undeclare()
            reg_link.undeclare()
            result.replica["subscriptions"] = tile_subs.counts()
            tile_subs.close()
            for s in subs:
                s.undeclare()
            source.close()
            pauses.close()
    result.collector = pauses.summary()
    result.dropped = getattr(source, "dropped", 0)
    result.source = source.stats() if hasattr(source, "stats") else {}
    result.wall_s = time.monotonic() - t_start
    if config.out_dir is not None:
        _write_outputs(config.out_dir, result)
    return result


def warm_up(config: AgentConfig, scan) -> None:
    """Compile (or load from numba's cache) the matcher's kernels on a scratch map with a
    real scan, so the first scans of the run are not delayed by it."""
    from mrmap.mapping.register import register_scan

    g = config.mapping.grid
    c = config.mapping
    # read-only decoded arrays (zenoh, log sources) are a type of their own to numba, and a
    # sim body's scans are writable: both, or the first real scan pays a compile or a cache
    # load (~15-30 ms measured, twice: first registration, first match)
    for variant in (decode(encode(scan)), _writable(scan)):
        store = TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))
        tracker = RobotTracker((0.0, 0.0, 0.0), config.matcher, config.use_odometry, c.hector,
                               c.gmapping, c.gating)
        register_scan(store, (0.0, 0.0, 0.0), variant, c.register)
        for odom in ((0.0, 0.0, 0.0), (0.01, 0.0, 0.0)):
            tracker.step(store, variant, odom)
    _warm_replica(config, scan)


def _warm_replica(config: AgentConfig, scan) -> None:
    """The replica's paths once: a tile installed from the center, an own registration
    written back over an older center tile (prob refresh, tile copies, a scratch map), the
    view."""
    g = config.mapping.grid
    replica = MapReplica(TileStore(TileGeometry(g.resolution, g.levels, g.tile_size)))
    replica.register((0.0, 0.0, 0.0), _writable(scan), config.mapping.register, seq=0)
    data, version = replica.store.tile(0, 0, 0) or (np.zeros((g.tile_size,) * 2, np.float32),
                                                    0)
    replica.on_tile_sample(keys.tile_key(config.fleet, 0, 0, 0),
                           encode(Tile(0, 0, 0, version + 1, data, map_version=0)))
    replica.apply_pending()
    replica.look_at((0.0, 0.0, 0.0), scan)


def _writable(scan: Scan) -> Scan:
    return replace(scan, ranges=np.array(scan.ranges))  # a writable copy, same dtype


def _stand_in_scan() -> Scan:
    """A 541-beam, 270 deg scan of a 4 m circle: enough to run every kernel once."""
    n = 541
    return Scan(0.0, -0.75 * np.pi, 1.5 * np.pi / (n - 1), 0.1, 30.0,
                np.full(n, 4.0, dtype=np.float32))


def _make_source(config: AgentConfig):
    if config.source is SourceKind.SIM:
        return SimSource(config.world, config.robot_id, config.fleet_size, config.seed,
                         config.duration_s, config.fast, drop_late_s=config.drop_late_s,
                         fleet_bodies=config.fleet_bodies, start_at=config.start_at)
    if config.source is SourceKind.LOG:
        from .log_source import LogSource

        if config.log_path is None:
            raise AgentError(f"robot {config.robot_id}: the log source needs a log path")
        return LogSource(config.log_path, config.log_first, config.log_stop,
                         usable_range=config.mapping.register.usable_range,
                         pace=0.0 if config.fast else 1.0)
    return ZenohRawSource(config.robot_id, idle_timeout_s=config.idle_exit_s)


def _query_last(session: zenoh.Session, config: AgentConfig) -> Registration | None:
    """The Registration the center last applied for this robot (None: it has none, or no
    answer): where a restarted agent resumes."""
    replies = session.get(keys.last_key(config.fleet, config.robot_id),
                          timeout=config.query_timeout_s)
    last = None
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            reg = decode(reply.ok.payload.to_bytes(), expected_type=Registration)
        except DecodeError as e:
            log.warning("robot %s: refused the center's last registration: %s",
                        config.robot_id, e)
            continue
        if reg.robot_id == config.robot_id:
            last = reg
    return last


def _newest(center_last: Registration | None, pending: list[Registration]):
    """Where a restarted agent resumes: the newest (by sensor stamp) of the center's last
    applied registration and the earlier boots' unacknowledged ones in its outbox. Measured
    in the all-faults run: an agent killed 5 s after a center restart had 56 registrations
    (~10 s of driving) not yet applied; resumed from the center's last one plus 15 s of
    odometry it started 2 m off and stayed there."""
    newest = center_last
    for reg in pending:
        if newest is None or reg.stamp > newest.stamp:
            newest = reg
    return newest


def _start_pose(source, initial_pose, resume_from: Registration | None, first_odom):
    """Where tracking starts. Resuming (the center registered this robot before): the
    center's last registered pose composed with the odometry since that registration —
    a driver's odometry runs on across an agent restart (zenoh and log sources). The
    in-process sim restarts its body at the spec's start pose with fresh odometry, so there
    the known start pose is where the robot is (the center's last pose is only logged)."""
    if resume_from is None or isinstance(source, SimSource) or first_odom is None:
        return initial_pose
    return compose(resume_from.pose, between(resume_from.odom, first_odom))


def _track(config: AgentConfig, source, initial_pose, resume_from, replica: MapReplica,
           acks: _AckInbox, pose_pub, truth_pub, reg_link, result: AgentResult,
           stop: threading.Event) -> None:
    """The matching loop (this thread is the only reader and writer of the replica)."""
    c = config.mapping
    outbox, created = _open_outbox(config, result.boot_id)
    result.outbox_reloaded = outbox.reloaded
    if config.resume:
        resume_from = _newest(resume_from, outbox.pending())
        if resume_from is not None:
            result.resumed_from = [*resume_from.pose, *resume_from.odom]

    def tracker_at(first_odom) -> RobotTracker:
        pose = _start_pose(source, initial_pose, resume_from, first_odom)
        if resume_from is not None:
            log.info("robot %s: last registration created at %s (boot %s seq %d); "
                     "starting at %s", config.robot_id, resume_from.pose,
                     resume_from.boot_id, resume_from.seq, pose)
        # a resumed pose carries the odometry drift since the last registration: matched,
        # not trusted (trusted, a 0.6 m error stuck: the first scan went into the map there)
        resumed = resume_from is not None and pose != tuple(initial_pose)
        return RobotTracker(pose, config.matcher, config.use_odometry, c.hector, c.gmapping,
                            c.gating, initial_pose_known=not resumed)

    sent_at: dict[int, tuple[float, float]] = {}  # seq -> (capture, publish) wall times
    # a resumed robot continues its run: its trajectory files too
    trajectory = None if config.out_dir is None else \
        _Trajectory(config.out_dir, config.robot_id, append=resume_from is not None)
    try:
        # the tracker is built at the first frame: its odometry is needed to resume
        _track_loop(config, source, tracker_at, replica, acks, pose_pub, truth_pub, reg_link,
                    result, stop, outbox, created, sent_at, trajectory)
    finally:
        if trajectory is not None:
            trajectory.close()
        result.replica = replica.counts()
        result.resent = outbox.resent
        result.outbox_dropped = outbox.dropped
        result.outbox_pending = len(outbox)
        outbox.close()
        if created is not None:
            created.close()


class _Trajectory:
    """robot_<id>.tum (the optimized poses) and, with ground truth, robot_<id>.truth.tum,
    written as the run goes (a killed agent leaves them up to its last second)."""

    def __init__(self, out_dir: Path, robot_id: str, append: bool):
        self._estimate = TumAppender(out_dir / f"robot_{robot_id}.tum", append)
        self._truth_path = out_dir / f"robot_{robot_id}.truth.tum"
        self._append = append
        self._truth: TumAppender | None = None

    def add(self, stamp: float, pose, true_pose) -> None:
        self._estimate.add(stamp, pose)
        if true_pose is not None:
            if self._truth is None:
                self._truth = TumAppender(self._truth_path, self._append)
            self._truth.add(stamp, true_pose)

    def close(self) -> None:
        self._estimate.close()
        if self._truth is not None:
            self._truth.close()


def _open_outbox(config: AgentConfig, boot_id: str):
    """(outbox, created-records file or None). Durable when there is a state folder; the
    earlier boots' pending registrations get their created record if a kill lost it."""
    state_dir = config.state_dir
    if state_dir is None and config.out_dir is not None:
        state_dir = config.out_dir / "state"
    if state_dir is None:
        return DurableOutbox(None, boot_id, config.outbox_max_pending), None
    outbox = DurableOutbox(outbox_path(state_dir, config.robot_id), boot_id,
                           config.outbox_max_pending)
    created = None
    if config.out_dir is not None:
        created = CreatedRecords(created_path(config.out_dir, config.robot_id))
        for reg in outbox.pending():
            created.ensure(reg)
    return outbox, created


def _track_loop(config, source, make_tracker, replica, acks, pose_pub, truth_pub, reg_link, result,
                stop, outbox, created, sent_at, trajectory) -> None:
    rid = config.robot_id
    tracker = None

    def handle_acks(block_s: float = 0.0) -> None:
        try:
            ack, at = acks.queue.get(timeout=block_s) if block_s > 0 else \
                acks.queue.get_nowait()
        except queue.Empty:
            return
        while True:
            if ack.boot_id == result.boot_id:
                replica.on_ack(ack.seq, ack.map_version)
            done = outbox.on_ack(ack.boot_id, ack.seq) if ack.durable else ()
            for reg in done:
                if reg.boot_id != result.boot_id:
                    continue  # an earlier boot's, resent
                result.acked += 1
                t = sent_at.pop(reg.seq, None)
                if t is not None:
                    result.latency_ms.append((at - t[0]) * 1e3)
                    result.ack_rtt_ms.append((at - t[1]) * 1e3)
            try:
                ack, at = acks.queue.get_nowait()
            except queue.Empty:
                return

    def resend_due() -> None:
        now = time.monotonic()
        regs = outbox.due_for_resend(now, config.ack_timeout_s)
        if acks.center_back.is_set():
            acks.center_back.clear()  # the center (re)appeared: resend without waiting
            regs = outbox.resend_all(now)
        if regs and not acks.queue.qsize():
            reg_link.renew()  # unanswered: its routes may be stale (RegistrationLink)
        for reg in regs:
            if reg.boot_id == result.boot_id:
                sent_at.pop(reg.seq, None)  # a resent one's latency would measure the timeout
            reg_link.put(encode(reg))

    install_budget = None if config.fast else INSTALLS_PER_SCAN
    resend_due()  # an earlier boot's pending registrations go out first
    ready = result.center_tiles_at_start > 0  # the query gave a map to match against

    while not stop.is_set():
        frame: Frame | None = source.next_frame(0.1)
        handle_acks()
        resend_due()
        if frame is None:
            if source.finished:
                break
            continue
        if result.scans == 0 and not isinstance(source, SimSource):
            warm_up(config, frame.scan)
            frame = replace(frame, captured_at=time.time())  # warm-up is not latency
        handle_acks()  # the applied notices that came with the tiles go first
        replica.apply_pending(install_budget)
        if result.scans == 0:
            result.replica_at_first_match = replica.summary()
        if tracker is None:
            tracker = make_tracker(frame.odom_pose)
        # a fleet starting on an empty map: until this robot's first registration is back
        # in its replica, the map holds only other robots' first scans (or nothing), and
        # matching against that threw robots 0.6 m off at their second scan
        ready = ready or result.acked > 0
        step = tracker.step(replica.store, frame.scan, frame.odom_pose, match=ready)
        pose = tuple(float(v) for v in step.pose)
        if result.scans % VIEW_EVERY_SCANS == 1:
            replica.look_at(pose, frame.scan)
        result.scans += 1
        result.optimized += step.match is not None
        result.stamps.append(frame.stamp)
        result.poses.append(pose)
        result.sim_s = frame.stamp
        pose_pub.put(encode(PoseStamped(rid, frame.stamp, pose)))
        if trajectory is not None:
            trajectory.add(frame.stamp, pose, frame.true_pose)
        if frame.true_pose is not None:
            result.truth_stamps.append(frame.stamp)
            result.truth.append(frame.true_pose)
            if truth_pub is not None:
                truth_pub.put(encode(PoseStamped(rid, frame.stamp, frame.true_pose)))
        if step.register:
            reg = Registration(rid, result.boot_id, outbox.next_seq, frame.stamp, pose,
                               frame.odom_pose, frame.scan, sent_at=frame.captured_at)
            reg = outbox.add(reg, time.monotonic()) or reg
            if created is not None:
                created.write(reg)
            payload = encode(reg)
            sent_at[reg.seq] = (frame.captured_at, time.time())
            result.registrations += 1
            if acks.center_present and not acks.center_back.is_set():
                reg_link.put(payload)
            else:  # the outbox holds it; the resend on the center's return sends it in order
                result.held_for_center += 1
            outbox.sync_if_due()
            replica.register(pose, frame.scan, config.mapping.register, seq=reg.seq)
        if config.waits_for_acks:
            while len(outbox) >= config.max_unacked and not stop.is_set():
                handle_acks(0.05)
                resend_due()
    deadline = time.monotonic() + config.drain_timeout_s
    while len(outbox) and time.monotonic() < deadline and not stop.is_set():
        handle_acks(0.05)
        resend_due()
    if len(outbox):
        log.warning("robot %s: %d registrations still unacknowledged at exit", rid, len(outbox))


def _write_outputs(out_dir: Path, result: AgentResult) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    rid = result.robot_id
    (out_dir / f"agent_{rid}.json").write_text(json.dumps(result.summary()))
