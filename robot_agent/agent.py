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
import threading
import time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import zenoh

from mrmap.mapping.chain_information import match_quality
from mrmap.mapping.grid import TileStore
from mrmap.mapping.scan_points import within_usable_range
from mrmap.mapping.tracking import RobotTracker
from mrmap.mapping.warm_up import stand_in_scan, warm_kernels, writable
from mrmap.protocol import keys
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import MapMeta, PoseStamped, Registration, Tile
from mrmap.protocol.se2 import between, compose
from mrmap.protocol.session_wait import BackgroundOpen, connect_endpoints, open_waiting
from mrmap.protocol.startup_marks import mark
from mrmap.protocol.tum import TumAppender

from .collector_pauses import CollectorPauses
from .config import AgentConfig, SourceKind
from .corrections import CorrectionInbox
from .errors import AgentError
from .registration_sender import AckInbox, RegistrationLink, RegistrationSender, open_outbox
from .replica import MapReplica
from .scan_stream import RawFrameStream, ScanStream, ViewerStreams
from .slow_frames import SlowFrames
from .source import Source
from .sources import Frame, SimSource, ZenohRawSource
from .tile_subscriptions import TileSubscriptions
from .unplaced import OWN_FRAME_START, UnplacedStart

log = logging.getLogger("mrmap.agent")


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
    capture_to_put_ms: list[float] = field(default_factory=list)  # capture -> sent [ms]
    timeline: list[list] = field(default_factory=list)  # RegistrationSender.timeline
    replica_at_first_match: dict = field(default_factory=dict)
    replica: dict = field(default_factory=dict)  # MapReplica.counts() at the end
    collector: dict = field(default_factory=dict)  # CollectorPauses.summary()
    slow_frames: dict = field(default_factory=dict)  # SlowFrames.summary()
    center_tiles_at_start: int = 0  # tiles answered by the initial query
    wall_s: float = 0.0
    sim_s: float = 0.0
    stamps: list[float] = field(default_factory=list)
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    truth_stamps: list[float] = field(default_factory=list)
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    # [scan index, frame]: from that scan on, the live poses are in that map frame
    corrections: list[list[int]] = field(default_factory=list)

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
                "capture_to_put_ms": _percentiles(self.capture_to_put_ms),
                "registration_timeline": self.timeline,
                "replica_at_first_match": self.replica_at_first_match,
                "replica": self.replica, "collector": self.collector,
                "slow_frames": self.slow_frames,
                "center_tiles_at_start": self.center_tiles_at_start,
                "wall_s": self.wall_s, "sim_s": self.sim_s,
                "stamps": self.stamps, "poses": [list(p) for p in self.poses],
                "truth_stamps": self.truth_stamps, "truth": [list(p) for p in self.truth],
                "corrections": self.corrections}


def _percentiles(values: list[float]) -> dict:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"p50": 0.0, "p99": 0.0, "n": 0}
    p50, p99 = np.percentile(a, [50, 99]).tolist()
    return {"p50": p50, "p99": p99, "n": int(a.size)}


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
              stop: threading.Event | None = None, records=None) -> AgentResult:
    """Run one robot until its source is finished or `stop` is set; returns its figures and
    writes them (plus TUM trajectories) into config.out_dir if given. records: an observer
    told of every registration created (`record(reg)`, `ensure(reg)`; the fault harness's
    ledger, protocol.registration_records), or None."""
    stop = stop or threading.Event()
    rid, fleet = config.robot_id, config.fleet
    keys.check_id(rid)
    boot_id = uuid.uuid4().hex
    result = AgentResult(rid, boot_id)
    where = ", ".join(connect_endpoints(conf_json5)) or "its connect endpoints"
    zconf = zenoh.Config.from_json5(conf_json5)
    # the session opens while the source and the kernels load (it joins nothing yet: the
    # token and the subscriptions are declared below)
    opening = BackgroundOpen(lambda: open_waiting(lambda: zenoh.open(zconf), where, stop))
    try:
        source = _make_source(config)
        mark("source_ready")
        initial_pose = OWN_FRAME_START if config.unknown_start else \
            (config.initial_pose or source.start_pose)
        if initial_pose is None:
            raise AgentError(f"robot {rid}: --initial-pose is needed with the zenoh source")
        # compile (or load) the kernels before joining, so the first scans are not late; a
        # source with no scan yet is warmed on a stand-in (kernels depend on dtypes, not
        # sizes)
        first_scan = source.warm_up_scan()
        warm_up(config, first_scan if first_scan is not None else stand_in_scan())
        mark("kernels_loaded")
    except BaseException:
        opening.close_unused()
        raise
    gc.freeze()  # start-up objects out of the collector's way: full collections paused 36-94 ms
    pauses = CollectorPauses()
    g = config.mapping.grid
    t_start = time.monotonic()
    with opening.result() as session:
        mark("session_open")
        acks = AckInbox(rid)
        # tiles wait in a Zenoh ring channel (no GIL on Zenoh's threads), drained by the
        # matching thread (MapReplica.apply_pending); those before the query are in its reply
        # fast mode: no wall-clock hold on a tile (one wall second is many sim ones)
        tuning = config.tuning
        tile_subs = TileSubscriptions(session, fleet, tuning.tile_channel_samples,
                                      install_period_s=0.0 if config.fast
                                      else tuning.install_period_s)
        subs = [
                session.liveliness().declare_subscriber(
                    keys.alive_center_key(fleet),
                    lambda s: (acks.on_center_token(s), tile_subs.on_center_token(s)))]
        subs += source.subscribe(session, fleet, rid)
        pose_pub = session.declare_publisher(keys.pose_key(fleet, rid))
        # for viewers and recorders, sending only while one is up; a driver's stream (zenoh
        # source) has its raw frames published by the driver itself
        streams = ViewerStreams(ScanStream(session, fleet, rid),
                                None if isinstance(source, ZenohRawSource)
                                else RawFrameStream(session, fleet, rid))
        truth_pub = session.declare_publisher(keys.truth_key(fleet, rid)) \
            if source.publishes_truth else None
        reg_link = RegistrationLink(session, keys.register_key(fleet, rid),
                                   keys.ack_key(fleet, rid), acks.on_sample)
        token = session.liveliness().declare_token(keys.alive_robot_key(fleet, rid))
        corrections = CorrectionInbox(session, fleet, rid)
        try:
            deadline = time.monotonic() + config.center_wait_s
            said_waiting = False
            # the token subscriber (center_back) ends the wait when the token comes; the
            # query finds a token declared before that subscriber was
            while not stop.is_set() and not (acks.center_back.is_set() and
                                             acks.center_present) \
                    and not _center_alive(session, fleet):
                if not said_waiting:  # once, with where it looks
                    log.warning("robot %s: waiting for the center (fleet %s, via %s)", rid,
                                fleet, where)
                    said_waiting = True
                if time.monotonic() > deadline:
                    log.warning("robot %s: no center after %.0f s; starting anyway", rid,
                                config.center_wait_s)
                    acks.center_present = False  # its registrations wait for it (or an ack)
                    break
                acks.center_back.wait(0.2)
            mark("center_token")
            pending_query: list = []
            meta, result.center_tiles_at_start = _query_map(
                session, fleet, lambda k, p: pending_query.append((k, p)),
                config.query_timeout_s)
            mark("map_query")
            geometry = TileGeometry(meta.resolution, meta.levels, meta.tile_size) if meta \
                else TileGeometry(g.resolution, g.levels, g.tile_size)
            if (geometry.resolution, geometry.levels, geometry.tile_size) != \
                    (g.resolution, g.levels, g.tile_size):
                log.warning("robot %s: the center's map geometry %s differs from ours; "
                            "using the center's", rid, geometry)
            replica = MapReplica(TileStore(geometry), tile_subs, on_view=tile_subs.follow)
            tile_subs.on_reply = replica.on_tile_sample
            for key, payload in pending_query if not config.unknown_start else ():
                replica.on_tile_sample(key, payload)
            replica.apply_pending()
            unplaced = None
            if config.unknown_start:  # no center tile until placed: see robot_agent/unplaced

                def requery() -> None:
                    _query_map(session, fleet, replica.on_tile_sample, config.query_timeout_s)
                    replica.apply_pending()

                unplaced = UnplacedStart(requery)
            if unplaced is not None:
                config = unplaced.resume_rule(config, source.odometry_survives_restart)
            resume_from = _query_last(session, config) if config.resume else None
            if unplaced is not None and unplaced.placed_before(resume_from):
                requery()  # resumed in the shared frame: it is any robot, with the map
                unplaced = None
            if first_scan is not None:
                # the view's subscriptions declared before the sensor starts: with 12 agents
                # starting together, each first scan's work was 20-110 ms
                replica.look_at(initial_pose, first_scan)
                replica.prepare()
            elif not config.unknown_start:  # a driver's robot: no scan yet; where it starts
                replica.look_around(resume_from.pose if resume_from is not None
                                    else initial_pose)
                replica.prepare()
            log.info("robot %s (boot %s): map replica has %d tiles from the query", rid,
                     boot_id, len(replica.store.all_tiles()))
            _track(config, source, initial_pose, resume_from, replica, acks, pose_pub,
                   truth_pub, reg_link, result, stop, records, streams=streams,
                   corrections=corrections, unplaced=unplaced)
        finally:
            corrections.close()
            result.corrections = corrections.applied
            token.undeclare()
            streams.close()
            reg_link.undeclare()
            result.replica["subscriptions"] = tile_subs.counts()
            tile_subs.close()
            for s in subs:
                s.undeclare()
            source.close()
            pauses.close()
        # written before the session closes: a close that stalls (a router gone) or a kill
        # after the stop timeout must not cost the run its summary
        result.collector = pauses.summary()
        result.dropped = source.dropped
        result.source = source.stats()
        result.wall_s = time.monotonic() - t_start
        if config.out_dir is not None:
            _write_outputs(config.out_dir, result)
    return result


def warm_up(config: AgentConfig, scan) -> None:
    """Compile (or load from numba's cache) the matcher's and RegisterScan's kernels
    (mapping.warm_up) and run the replica's paths once, so the first scans of the run are
    not delayed by it."""
    warm_kernels(config.mapping, scan, config.matcher, config.use_odometry,
                 batch=False)  # the replica registers one scan at a time
    _warm_replica(config, scan)


def _warm_replica(config: AgentConfig, scan) -> None:
    """The replica's paths once: a tile installed from the center, an own registration
    written back over an older center tile (prob refresh, tile copies, a scratch map), the
    view."""
    g = config.mapping.grid
    replica = MapReplica(TileStore(TileGeometry(g.resolution, g.levels, g.tile_size)))
    replica.register((0.0, 0.0, 0.0), writable(scan), config.mapping.register, seq=0)
    data, version = replica.store.tile(0, 0, 0) or (np.zeros((g.tile_size,) * 2, np.float32),
                                                    0)
    replica.on_tile_sample(keys.tile_key(config.fleet, 0, 0, 0),
                           encode(Tile(0, 0, 0, version + 1, data, map_version=0)))
    replica.apply_pending()
    replica.look_at((0.0, 0.0, 0.0), scan)


def _make_source(config: AgentConfig) -> Source:
    if config.source is SourceKind.SIM:
        return SimSource(config.world, config.robot_id, config.fleet_size, config.seed,
                         config.duration_s, config.fast, drop_late_s=config.drop_late_s,
                         fleet_bodies=config.fleet_bodies, start_at=config.start_at,
                         stop_at=config.stop_at)
    if config.source is SourceKind.LOG:
        from mrmap.protocol.rosbag import RobotTopics

        from .log_source import LogSource

        if config.log_path is None:
            raise AgentError(f"robot {config.robot_id}: the log source needs a log path")
        return LogSource(config.log_path, config.log_first, config.log_stop,
                         usable_range=config.mapping.sensor.usable_range,
                         pace=0.0 if config.fast else 1.0,
                         topics=RobotTopics(config.robot_id, config.ros.scan_topic,
                                            config.ros.odom_topic),
                         laser_offset=config.ros.laser_offset)
    if config.source is SourceKind.ROS2:
        from .ros2_source import Ros2Source

        return Ros2Source(config.ros, config.robot_id, idle_timeout_s=config.idle_exit_s,
                          drop_late_s=config.drop_late_s)
    return ZenohRawSource(config.robot_id, idle_timeout_s=config.idle_exit_s,
                          drop_late_s=config.drop_late_s)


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


def _start_pose(source: Source, initial_pose, resume_from: Registration | None, first_odom):
    """Where tracking starts. Resuming (the center registered this robot before): the
    center's last registered pose composed with the odometry since that registration —
    a driver's odometry runs on across an agent restart (zenoh and log sources). The
    in-process sim restarts its body at the spec's start pose with fresh odometry, so there
    the known start pose is where the robot is (the center's last pose is only logged)."""
    if resume_from is None or not source.odometry_survives_restart or first_odom is None:
        return initial_pose
    return compose(resume_from.pose, between(resume_from.odom, first_odom))


def _track(config: AgentConfig, source: Source, initial_pose, resume_from,
           replica: MapReplica, acks: AckInbox, pose_pub, truth_pub, reg_link,
           result: AgentResult, stop: threading.Event, records=None,
           streams: ViewerStreams | None = None,
           corrections: CorrectionInbox | None = None,
           unplaced: UnplacedStart | None = None) -> None:
    """The matching loop (this thread is the only reader and writer of the replica)."""
    c = config.mapping
    outbox = open_outbox(config.robot_id, result.boot_id, config.state_dir, config.out_dir,
                         config.outbox_max_pending, records)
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
        if resumed and corrections is not None:  # its pose is in that registration's frame
            corrections.resume_in(resume_from.frame)
        return RobotTracker(pose, config.matcher, config.use_odometry, c.hector, c.gmapping,
                            c.gating, initial_pose_known=not resumed)

    sender = RegistrationSender(reg_link, acks, outbox, records, result.boot_id,
                                config.ack_timeout_s, replica.on_ack)
    # a resumed robot continues its run: its trajectory files too
    trajectory = None if config.out_dir is None else \
        _Trajectory(config.out_dir, config.robot_id, append=resume_from is not None)
    publish = _Publish(config.robot_id, pose_pub, truth_pub, trajectory, result, streams)
    try:
        # the tracker is built at the first frame: its odometry is needed to resume
        _track_loop(config, source, tracker_at, replica, sender, publish, result, stop,
                    corrections, unplaced)
    finally:
        if trajectory is not None:
            trajectory.close()
        result.replica = replica.counts()
        result.registrations = sender.created_count
        result.acked = sender.acked
        result.held_for_center = sender.held_for_center
        result.latency_ms = sender.latency_ms
        result.ack_rtt_ms = sender.ack_rtt_ms
        result.capture_to_put_ms = sender.capture_to_put_ms
        result.timeline = sender.timeline
        result.resent = outbox.resent
        result.outbox_dropped = outbox.dropped
        result.outbox_pending = len(outbox)
        sender.close()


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


class _Publish:
    """Where a tracked frame goes: the pose (and truth) keys, the trajectory files and the
    result's trajectory lists."""

    def __init__(self, robot_id: str, pose_pub, truth_pub, trajectory, result: AgentResult,
                 streams: ViewerStreams | None = None):
        self._streams = streams
        self._robot_id = robot_id
        self._pose_pub = pose_pub
        self._truth_pub = truth_pub
        self._trajectory = trajectory
        self._result = result

    def __call__(self, frame: Frame, pose) -> None:
        rid, result = self._robot_id, self._result
        result.stamps.append(frame.stamp)
        result.poses.append(pose)
        result.sim_s = frame.stamp
        self._pose_pub.put(encode(PoseStamped(rid, frame.stamp, pose)))
        if self._trajectory is not None:
            self._trajectory.add(frame.stamp, pose, frame.true_pose)
        if frame.true_pose is not None:
            result.truth_stamps.append(frame.stamp)
            result.truth.append(frame.true_pose)
            if self._truth_pub is not None:
                self._truth_pub.put(encode(PoseStamped(rid, frame.stamp, frame.true_pose)))

    def to_viewers(self, frame: Frame, pose) -> None:
        """The frame's viewer scan and recorder frame; called after the registration is
        sent, so that a viewer adds nothing to the capture -> registration path."""
        if self._streams is not None:
            self._streams.offer(frame, pose)


def _track_loop(config: AgentConfig, source: Source, make_tracker, replica: MapReplica,
                sender: RegistrationSender, publish: _Publish, result: AgentResult,
                stop: threading.Event, corrections: CorrectionInbox | None = None,
                unplaced: UnplacedStart | None = None) -> None:
    """Per frame: acks and resends, tile installs, PositionUpdate + Optimization, publish,
    and a registration when the gate says so; at the end, wait for the last acks."""
    install_budget = None if config.fast else config.tuning.installs_per_scan
    usable_range = config.mapping.sensor.usable_range
    warm_on_first_frame = source.warm_up_scan() is None
    sender.resend_due()  # an earlier boot's pending registrations go out first
    # the query gave a map to match against (not to an unplaced robot: it has its own)
    ready = result.center_tiles_at_start > 0 and unplaced is None
    tracker = None
    first_ack_marked = False
    clock = SlowFrames()  # the frames longer than a scan period, for the summary
    while not stop.is_set():
        frame = source.next_frame(0.1)
        clock.start()
        sender.service()
        if frame is None:
            if source.finished:
                break
            continue
        scan = within_usable_range(frame.scan, usable_range)  # the sensor's range, once
        if scan is not frame.scan:
            frame = replace(frame, scan=scan)
        if result.scans == 0 and warm_on_first_frame:
            warm_up(config, frame.scan)
            frame = replace(frame, captured_at=time.time())  # warm-up is not latency
        written_back, acked = replica.written_back, sender.acked
        sender.handle_acks()  # the applied notices that came with the tiles go first
        clock.mark("acks")
        installed = replica.apply_pending(install_budget) \
            if unplaced is None or unplaced.installs_tiles() else 0
        clock.mark("installs")
        corrected = looked = False
        if result.scans == 0:
            result.replica_at_first_match = replica.summary()
        if tracker is None:
            tracker = make_tracker(frame.odom_pose)
        # a fleet starting on an empty map: until this robot's first registration is back
        # in its replica, the map holds only other robots' first scans (or nothing), and
        # matching against that threw robots 0.6 m off at their second scan
        ready = ready or sender.acked > 0
        if corrections is not None:  # a loop closure moved the map: into its new frame
            version = replica.newest_map_version
            corrected = corrections.apply_due(tracker, version if unplaced is None
                                              else unplaced.due_version(version),
                                              result.scans)
            if corrected and unplaced is not None:
                unplaced.placed_by(corrections.frame, replica, corrections.since_start,
                                   result.scans)
        clock.mark("correction")
        step = tracker.step(replica.store, frame.scan, frame.odom_pose, match=ready)
        clock.mark("match")
        pose = (float(step.pose[0]), float(step.pose[1]), float(step.pose[2]))
        if result.scans % config.tuning.view_every_scans == 1 and \
                (unplaced is None or unplaced.installs_tiles()):
            replica.look_at(pose, frame.scan)
            looked = True
        clock.mark("view")
        result.scans += 1
        if result.scans == 1:
            mark("first_scan")
        result.optimized += step.match is not None
        publish(frame, pose)
        if step.register:
            reg = sender.send(config.robot_id, frame.stamp, pose, frame.odom_pose, frame.scan,
                              frame.captured_at,
                              corrections.frame if corrections is not None else 0,
                              *match_quality(step.match))
            replica.register(pose, frame.scan, config.mapping.register, seq=reg.seq)
        clock.mark("publish_register")
        publish.to_viewers(frame, pose)
        if config.waits_for_acks:
            sender.wait_below(config.max_unacked, stop)
        if sender.acked and not first_ack_marked:  # within a frame (25 ms) of its arrival
            mark("first_ack")
            first_ack_marked = True
        clock.end(scan=result.scans - 1, installed=installed, corrected=corrected,
                  looked=looked, registered=bool(step.register), matched=step.match is not None,
                  written_back=replica.written_back - written_back,
                  acked=sender.acked - acked)
    result.slow_frames = clock.summary()
    clock.close()
    sender.drain(config.drain_timeout_s, stop)
    if len(sender):
        log.warning("robot %s: %d registrations still unacknowledged at exit",
                    config.robot_id, len(sender))


def _write_outputs(out_dir: Path, result: AgentResult) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    rid = result.robot_id
    (out_dir / f"agent_{rid}.json").write_text(json.dumps(result.summary()))
