"""`run_center`: the map server process body (one Zenoh session, callbacks that only decode
and enqueue, one writer thread owning the map, one responder thread answering map queries)."""

from __future__ import annotations

import gc
import json
import logging
import queue
import threading
from dataclasses import asdict, dataclass

import zenoh

from mrmap.mapping.config import MappingConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scans
from mrmap.mapping.warm_up import stand_in_scan, warm_kernels, warm_loop_closure
from mrmap.protocol import keys
from mrmap.protocol.errors import KeyExprError, MrmapError, shown
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.session_wait import BackgroundOpen, connect_endpoints, open_waiting
from mrmap.protocol.startup_marks import mark

from .admission import admission_of
from .config import CenterConfig
from .errors import CenterError
from .first_tiles import first_tiles
from .intake import RegistrationIntake
from .joining import unknown_start_joining
from .ledger import RegistrationLedger
from .loop_closure_thread import CorrectionLink, frame_book, start_center_loops
from .observer_tiles import zenoh_observer_tiles
from .plausibility import PlausibilityCheck
from .shutdown import DRAIN_SHARE, ShutdownDeadline
from .stage_clock import StageClock
from .stats import CenterCounters
from .stats_query import declare_stats_queryable
from .wal import CenterWal, LastRegistrations
from .warm_thread import warm_up_unless_stopped
from .writer import MapWriter, TileCache

log = logging.getLogger("mrmap.center")

# register samples Zenoh may hold before the intake thread takes them; when full, Zenoh
# blocks (reliable senders with congestion control BLOCK then wait: backpressure)
_INTAKE_CHANNEL_CAPACITY = 8192
STATS_NAME = "center_stats.json"  # the final counts, written at shutdown beside the map
STAGES_NAME = "center_stages.json"  # per-stage times of the registrations (stage_clock)


@dataclass(frozen=True)
class CenterResult:
    registered: dict[str, int]
    rejected: dict[str, int]
    latency_p50_ms: float
    latency_p99_ms: float
    tiles: int
    # tile puts on the agents' keys over the center's life: finest (level 0), coarse
    tiles_published: tuple[int, int] = (0, 0)


class _ZenohLink:
    """The writer's outputs over one session. Tiles may be dropped under congestion (a newer
    version follows whenever the tile changes again, and queries answer the latest); acks and
    stats are reliable and block. One declared publisher per tile key (made on its first
    publication): a put through it skips the key parsing and route lookup of `session.put`
    (measured, 16 KB tiles to 3 subscriber processes: ~31 vs ~36 us of the writer's CPU)."""

    def __init__(self, session: zenoh.Session, fleet: str):
        self._session = session
        self._fleet = fleet
        self._acks: dict[str, zenoh.Publisher] = {}
        self._tiles: dict[tuple[int, int, int], zenoh.Publisher] = {}
        self._stats = session.declare_publisher(keys.center_stats_key(fleet))
        self._meta = session.declare_publisher(keys.map_meta_key(fleet))

    def declare_tiles(self, tiles) -> None:
        """Declare the publishers of these tiles now, before their first publication
        (center.first_tiles)."""
        for tile in tiles:
            self._tile_publisher(tile)

    def _tile_publisher(self, tile) -> zenoh.Publisher:
        pub = self._tiles.get(tile)
        if pub is None:
            pub = self._session.declare_publisher(
                keys.tile_key(self._fleet, *tile), congestion_control=zenoh.CongestionControl.DROP)
            self._tiles[tile] = pub
        return pub

    def publish_tile(self, tile, payload: bytes) -> None:
        self._tile_publisher(tile).put(payload)

    def publish_ack(self, robot_id: str, payload: bytes) -> None:
        pub = self._acks.get(robot_id)
        if pub is None:
            pub = self._session.declare_publisher(
                keys.ack_key(self._fleet, robot_id), reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK)
            self._acks[robot_id] = pub
        pub.put(payload)

    def publish_stats(self, payload: bytes) -> None:
        self._stats.put(payload)

    def publish_meta(self, payload: bytes) -> None:
        self._meta.put(payload)


class _Roster:
    """Robots present, from their liveliness tokens (logged as they come and go)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._alive: set[str] = set()

    def on_token(self, sample: zenoh.Sample) -> None:
        try:
            parsed = keys.parse_key(str(sample.key_expr))
        except KeyExprError:
            return
        robot_id = parsed.fields.get("robot_id")
        if robot_id is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(robot_id)
            else:
                self._alive.discard(robot_id)
        log.info("robot %s %s", robot_id,
                 "joined" if sample.kind == zenoh.SampleKind.PUT else "left")

    def alive(self) -> list[str]:
        with self._lock:
            return sorted(self._alive)


def _responder(requests: queue.Queue, cache: TileCache, fleet: str) -> None:
    """Answer each queued map query with the meta and every current tile it asks for."""
    while True:
        query = requests.get()
        if query is None:
            return
        try:
            asked = query.key_expr
            tile = keys.tile_of(str(asked))
            if tile is not None:  # an agent asking for a tile coming into its view
                payload = cache.get(tile)
                if payload is not None:
                    query.reply(asked, payload)
                continue
            for (lv, tx, ty), payload in cache.items():
                key = zenoh.KeyExpr(keys.tile_key(fleet, lv, tx, ty))
                if asked.intersects(key):
                    query.reply(key, payload)
            meta_key = zenoh.KeyExpr(keys.map_meta_key(fleet))
            if cache.meta and asked.intersects(meta_key):
                query.reply(meta_key, cache.meta)
        except Exception as e:  # noqa: BLE001 - one bad query must not stop answering
            log.warning("map query %s: %s", query.key_expr, e)
        finally:
            query.drop()  # finalizes the query: the querier's get() completes


def warm_up(config: CenterConfig, loop_closure: bool = True) -> None:
    """Compile (or load from cache) RegisterScan's kernels (mapping.warm_up; the batch one is
    what the writer and the recovery call) and, with loop closure (config's and the
    argument's), the search's, so the first registrations and closures are not delayed."""
    warm_kernels(MappingConfig(grid=config.grid, register=config.register), stand_in_scan(),
                 single=False)  # the writer and the recovery register in batches only
    if config.loop_closure and loop_closure:
        warm_loop_closure()


def _recover(wal: CenterWal, store: TileStore, ledger: RegistrationLedger,
             config: CenterConfig, last: LastRegistrations | None = None,
             joining=None) -> TileStore:
    """A restarted center's map and ledger: the checkpoint's, plus the log tail re-registered
    (a fresh center: the empty store, nothing to restore); joining: the unknown-start
    robots' rules for what of the log is in the shared map (center.joining)."""
    rec = wal.recover()
    if last is not None:
        last.restore(rec.last)
    if rec.store is not None:
        store = rec.store
    tail = rec.tail if joining is None else \
        joining.shared_replay(rec.tail, wal.registrations(), store.map_version)
    for reg in tail:
        try:
            register_scans(store, [reg.pose], [reg.scan], config.register)
        except MrmapError as e:
            log.error("replaying robot %s seq %d: RegisterScan refused it: %s", reg.robot_id,
                      reg.seq, e)
    ledger.restore(rec.streams)
    if rec.streams:
        log.info("center recovered: %d tiles, streams %s", len(store.all_tiles()),
                 {f"{r}/{b[:8]}": s for (r, b), s in sorted(rec.streams.items())})
    return store


def run_center(conf_json5: str, config: CenterConfig,
               stop: threading.Event | None = None, applied_records=None,
               on_session=None) -> CenterResult:
    """Serve the map until `stop` is set; then drain the queue, save the map, close.
    applied_records: an observer told of every registration applied (the fault harness's
    ledger, protocol.registration_records; needs config.out_dir), or None.
    on_session(session) -> close(): an extra component on the center's session (the ROS 2
    bridge), started once the center is up and closed first."""
    stop = stop or threading.Event()
    zconf = zenoh.Config.from_json5(conf_json5)
    where = ", ".join(connect_endpoints(conf_json5)) or "its connect endpoints"
    # the session opens (and listens) while the kernels load; nothing is declared on it
    # before the writer is ready, and the agents wait for the token
    opening = BackgroundOpen(lambda: open_waiting(lambda: zenoh.open(zconf), where, stop))
    try:
        # the loop thread warms its own (not before the token); on a thread of its own, so
        # this one keeps answering signals through a cold compile (center.warm_thread)
        if not warm_up_unless_stopped(lambda: warm_up(config, loop_closure=False), stop):
            log.info("center: stopped while its kernels compiled")
            opening.close_unused()
            return CenterResult({}, {}, 0.0, 0.0, 0)
        mark("kernels_loaded")
        geometry = TileGeometry(config.grid.resolution, config.grid.levels,
                                config.grid.tile_size)
        store = TileStore(geometry)
        inbox: queue.Queue = queue.Queue()
        ledger = RegistrationLedger()
        wal = None
        last = LastRegistrations()
        rebuild_from = None
        frames = frame_book(config)
        joining = unknown_start_joining(config, geometry, frames)
        if config.out_dir is not None:
            wal = CenterWal(config.out_dir, records=applied_records,  # joining: kept regs too
                            keep_segments=config.loop_closure or joining is not None)
            store = _recover(wal, store, ledger, config, last, joining)
            rebuild_from = wal.registrations() if config.loop_closure or joining else None
            if joining is not None:
                joining.restore(rebuild_from)
                rebuild_from = [r for r in rebuild_from if joining.in_shared(r)] \
                    if config.loop_closure else None
    except BaseException:
        opening.close_unused()
        raise
    # Everything alive now (modules, numba's kernels, the recovered map) lives as long as
    # the process: out of the collector's sight, a full collection no longer walks those
    # ~120k objects (17-42 ms pauses of the writer measured mid-run without this). No
    # gc.collect() first: it found 7 unreachable objects here and took 60 ms of CPU.
    gc.freeze()
    counters = CenterCounters()
    cache = TileCache()
    intake = RegistrationIntake(config.robot_ids, ledger, inbox, counters,
                                config.queue_capacity,
                                plausibility=PlausibilityCheck(config.limits),
                                admission=admission_of(config))
    fleet = config.fleet
    roster = _Roster()

    def on_register(sample: zenoh.Sample) -> None:
        try:
            parsed = keys.parse_key(str(sample.key_expr))
            robot_id = parsed.fields.get("robot_id")
        except KeyExprError:
            robot_id = None
        intake.on_register(robot_id, sample.payload.to_bytes())

    def intake_loop(channel) -> None:
        """Zenoh queues register samples in a FIFO channel (no Python per sample on its
        threads); this thread only decodes, validates and enqueues them, draining every
        sample that is there per wake-up (one GIL hand-off for a burst, not one each)."""
        while True:
            try:
                sample = channel.recv()
                while sample is not None:
                    on_register(sample)
                    sample = channel.try_recv()
            except zenoh.ZError:
                return  # the subscriber was undeclared: the channel is closed

    with opening.result() as session:  # a client: waits for its router
        mark("session_open")
        link = _ZenohLink(session, fleet)
        link.declare_tiles(first_tiles(geometry, config.robots))
        writer = MapWriter(store, config.register, inbox, ledger, counters, link, cache,
                           config.tile_max_rate_hz, config.stats_period_s, config.out_dir,
                           config.save_period_s, wal=wal, last=last,
                           coarse_tile_max_rate_hz=config.coarse_tile_max_rate_hz)
        writer.stage_clock = StageClock()
        writer.observer_tiles = zenoh_observer_tiles(session, fleet, cache.get)
        loops = start_center_loops(config, geometry, session, writer, rebuild_from, frames,
                                   joining.rebuild_base() if joining is not None else None)
        if joining is not None:
            joining.publish_correction = CorrectionLink(session, fleet)
            writer.joining = joining
            joining.start()
        writer_stop = threading.Event()
        writer_thread = threading.Thread(target=writer.run, args=(writer_stop,),
                                         name="center-writer", daemon=True)
        requests: queue.Queue = queue.Queue()
        responder = threading.Thread(target=_responder, args=(requests, cache, fleet),
                                     name="center-queries", daemon=True)
        writer_thread.start()
        responder.start()
        subscriber = session.declare_subscriber(
            keys.robots_wildcard_key(fleet, keys.KeyKind.REGISTER),
            zenoh.handlers.FifoChannel(_INTAKE_CHANNEL_CAPACITY))
        intake_thread = threading.Thread(target=intake_loop, args=(subscriber.handler,),
                                         name="center-intake", daemon=True)
        intake_thread.start()
        queryable = session.declare_queryable(keys.map_query_key(fleet), requests.put)

        def on_last_query(query: zenoh.Query) -> None:
            """robot/<id>/last: the robot's last applied Registration (none: no reply)."""
            try:
                robot_id = keys.parse_key(str(query.key_expr)).fields.get("robot_id")
                payload = last.get(robot_id) if robot_id else None
                if payload is not None:
                    query.reply(keys.last_key(fleet, robot_id), payload)
            except Exception as e:  # noqa: BLE001 - a bad query must not reach Zenoh
                log.warning("last-pose query %s: %s", query.key_expr, e)
            finally:
                query.drop()

        last_queryable = session.declare_queryable(
            keys.robots_wildcard_key(fleet, keys.KeyKind.LAST), on_last_query)
        stats_queryable = declare_stats_queryable(session, fleet, counters, inbox)
        roster_sub = session.liveliness().declare_subscriber(
            keys.alive_robots_wildcard_key(fleet), roster.on_token, history=True)
        token = session.liveliness().declare_token(keys.alive_center_key(fleet))
        mark("center_token")
        log.info("center up: fleet %s, roster %s, out %s", fleet, sorted(config.robot_ids),
                 config.out_dir)
        close_extra = on_session(session) if on_session is not None else None
        try:
            while not stop.wait(0.2):
                if not writer_thread.is_alive():
                    log.error("the writer thread died; shutting down")
                    break
        finally:
            # the whole shutdown within config.shutdown_budget_s (center/shutdown.py); a
            # second signal makes it urgent (protocol.stop_request)
            writer.shutdown = ShutdownDeadline(config.shutdown_budget_s,
                                               getattr(stop, "urgent", None))
            if close_extra is not None:
                close_extra()
            subscriber.undeclare()  # no new registrations; the writer drains what is queued
            intake_thread.join(timeout=max(0.1, writer.shutdown.left(DRAIN_SHARE)))
            writer_stop.set()
            writer_thread.join()
            if joining is not None:
                joining.close()
            token.undeclare()
            roster_sub.undeclare()
            queryable.undeclare()
            last_queryable.undeclare()
            stats_queryable.undeclare()
            requests.put(None)
            responder.join(timeout=5)
            if wal is not None:
                wal.close()
    if not writer.clean_exit:  # a supervisor must see the failure: exit non-zero
        raise CenterError(f"the writer thread died ({type(writer.error).__name__}: "
                          f"{shown(str(writer.error))}); the map was not saved at exit")
    registered, rejected, p50, p99 = counters.snapshot()
    log.info("center down: registered %s, rejected %s", registered, rejected)
    result = CenterResult(registered, rejected, p50, p99, len(store.all_tiles()),
                          tuple(writer.tiles_published))
    if config.out_dir is not None and loops is not None:
        loops.write_outputs(config.out_dir)
    if config.out_dir is not None and joining is not None:
        joining.write_outputs(config.out_dir)
    if config.out_dir is not None:
        config.out_dir.mkdir(parents=True, exist_ok=True)
        (config.out_dir / STATS_NAME).write_text(json.dumps(asdict(result), indent=2))
        (config.out_dir / STAGES_NAME).write_text(json.dumps(writer.stage_clock.summary()))
    return result
