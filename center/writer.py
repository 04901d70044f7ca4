"""The one writer thread: it owns the TileStore. It pops registrations (FIFO, with a timeout),
applies RegisterScan, marks them applied in the ledger, publishes the changed tiles
(coalesced) while the write-ahead log's fsync of the batch runs on a helper thread, then the
acks (after that fsync), then the stats; saves the map periodically; on shutdown it drains
the queue and saves the final map.

Measured (bench/latency.py, 3 robots at 40 Hz, shared 2-core machine, per-stage timestamps):
registration applied -> its acks published p50 6.5-10.8 ms with the fsync after the tiles,
3.8-6.4 ms with it overlapping them (and the WAL's two fsyncs concurrent, center/wal.py)."""

from __future__ import annotations

import logging
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Protocol

from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import RegisterError, register_scans
from mrmap.protocol.codec import encode, encode_tile
from mrmap.protocol.errors import shown
from mrmap.protocol.messages import Ack, MapMeta, Registration, Stats

from .coalesce import TileCoalescer, TileId
from .intake import QueuedRegistration
from .ledger import RegistrationLedger
from .mapfiles import SNAPSHOT_NAME, save_map_files, save_snapshot
from .rerender_spread import RerenderSpread
from .shutdown import DRAIN_SHARE
from .stats import CenterCounters, RateLimitedLog
from .thread_priority import lower_this_thread

log = logging.getLogger("mrmap.center")

_MAX_BATCH = 64  # registrations applied before tiles and acks go out, when backlogged


class CenterLink(Protocol):
    """Where the writer's output goes (Zenoh in the server; a recorder in tests)."""

    def publish_tile(self, tile: TileId, payload: bytes) -> None: ...
    def publish_ack(self, robot_id: str, payload: bytes) -> None: ...
    def publish_stats(self, payload: bytes) -> None: ...
    def publish_meta(self, payload: bytes) -> None: ...


class TileCache:
    """The encoded bytes of every tile as last published (what map queries are answered
    with); written by the writer, read by the query responder."""

    def __init__(self):
        self._lock = threading.Lock()
        self._tiles: dict[TileId, bytes] = {}
        self.meta: bytes = b""

    def put(self, tile: TileId, payload: bytes) -> None:
        with self._lock:
            self._tiles[tile] = payload

    def items(self) -> list[tuple[TileId, bytes]]:
        with self._lock:
            return sorted(self._tiles.items())

    def get(self, tile: TileId) -> bytes | None:
        with self._lock:
            return self._tiles.get(tile)


class MapWriter:
    def __init__(self, store: TileStore, register_params: RegisterConfig, inbox: queue.Queue,
                 ledger: RegistrationLedger, counters: CenterCounters, link: CenterLink,
                 cache: TileCache, tile_max_rate_hz: float, stats_period_s: float,
                 out_dir: Path | None, save_period_s: float, wal=None, last=None,
                 coarse_tile_max_rate_hz: float | None = None):
        """tile_max_rate_hz, coarse_tile_max_rate_hz: publications of one finest / coarse
        tile per second at most (0: no limit; coarse None: as the finest)."""
        self.store = store
        self._params = register_params
        self._inbox = inbox
        self._ledger = ledger
        self._counters = counters
        self._link = link
        self._cache = cache
        coarse = tile_max_rate_hz if coarse_tile_max_rate_hz is None else coarse_tile_max_rate_hz
        self._coalescer = TileCoalescer(_interval_s(tile_max_rate_hz),
                                        coarse_interval_s=_interval_s(coarse))
        self._stats_period_s = stats_period_s
        self._out_dir = out_dir
        self._save_period_s = save_period_s
        self.applied = 0
        self.tiles_published = [0, 0]  # tile puts to the agents' keys: finest, coarse
        self._refusals = RateLimitedLog()
        self.clean_exit = False  # set when run() returns after its final save
        self.error: BaseException | None = None  # what ended run() otherwise
        self._saver: threading.Thread | None = None
        self._wal = wal  # center.wal.CenterWal or None: applied registrations logged, acked after
        self._last = last  # center.wal.LastRegistrations or None
        # center.loop_closure_thread.CenterLoopCloser or None: told of every applied
        # registration; its re-rendered tiles are installed here, between batches
        self.loops = None
        # a re-render's tiles released to the coalescer a few at a time (center/rerender_spread)
        self.rerender_spread = RerenderSpread()
        # center.joining.CenterJoining or None: the unknown-start robots' registrations are
        # kept apart (not registered); their placements are installed here, between batches
        self.joining = None
        # center.stage_clock.StageClock or None: each batch's instants through this loop
        self.stage_clock = None
        # center.shutdown.ShutdownDeadline, set at the stop request (None: no deadline)
        self.shutdown = None
        # center.observer_tiles.ObserverTiles or None: the finest tiles again for viewers
        self.observer_tiles = None

    # -- the thread -----------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        # the WAL's fsync of a batch runs here while the batch's tiles go out (os.fsync
        # releases the GIL); the acks wait for both
        syncer = ThreadPoolExecutor(1, thread_name_prefix="center-wal-sync") \
            if self._wal is not None else None
        try:
            self._run(stop, syncer)
        except Exception as e:  # noqa: BLE001 - recorded: run_center exits non-zero on it
            self.error = e
            log.exception("the writer thread failed")
        finally:
            if syncer is not None:
                syncer.shutdown()

    def _run(self, stop: threading.Event, syncer: ThreadPoolExecutor | None) -> None:
        now = time.monotonic()
        next_stats = now
        next_save = now + self._save_period_s if self._save_period_s > 0 else float("inf")
        self._publish_meta()
        self._coalescer.mark(self.store.all_tiles())  # a recovered map is published anew
        while True:
            wait = _earliest(self._coalescer.next_due_in(now),
                             self.rerender_spread.next_due_in(now))
            wait = 0.05 if wait is None else min(0.05, wait)
            try:
                item = self._inbox.get(timeout=wait) if wait > 0 else self._inbox.get_nowait()
            except queue.Empty:
                item = None
            batch = []
            if item is not None:
                taken = self.stage_clock.batch_taken() if self.stage_clock is not None \
                    else time.time()
                batch = [item]
                while len(batch) < _MAX_BATCH:
                    try:
                        batch.append(self._inbox.get_nowait())
                    except queue.Empty:
                        break
                self._apply(batch)
                applied = time.time()
            if self.loops is not None:
                self._install_rerenders()
            if self.joining is not None and self.joining.service(self.store, self.loops):
                self._coalescer.mark(self.store.pop_dirty())
            syncing = syncer.submit(self._wal.sync) if syncer and item is not None else None
            now = time.monotonic()
            self._coalescer.mark(self.rerender_spread.take(now))
            due = self._coalescer.take_due(now)
            self._publish_tiles(due)
            tiles_out = time.time()
            if syncing is not None:
                syncing.result()  # durable before any ack (a WalError is raised here)
            synced = time.time()
            self._publish_acks()
            if batch and self.stage_clock is not None:
                self.stage_clock.record_batch(batch, taken, applied, tiles_out, synced,
                                              time.time())
            if self.observer_tiles is not None:  # the viewers' copies: never before an ack
                self.observer_tiles.after_agents(due, now)
            if now >= next_stats:
                self._publish_stats()
                self._publish_meta()
                next_stats = now + self._stats_period_s
            if now >= next_save:
                self.save(background=True)
                next_save = now + self._save_period_s
            if stop.is_set() and (self._inbox.empty() or self._drain_spent()):
                break
        if self.loops is not None:  # its last optimization's tiles go into the final map
            self.loops.close(self.store, self.shutdown)
            self._coalescer.mark(self.store.pop_dirty())
        self._coalescer.mark(self.rerender_spread.take_all())
        self._publish_tiles(self._coalescer.take_due(float("inf")))
        self._publish_acks()
        self._publish_stats()
        self.save()
        self.clean_exit = True

    def _install_rerenders(self) -> None:
        """The loop closer's rendered jobs into the map; their tiles go out spread
        (center/rerender_spread); the stage clock keeps the window of each that wrote tiles."""
        started = time.time()
        if self.loops.install_due(self.store):
            self.rerender_spread.add(self.store.pop_dirty(), time.monotonic())
            if self.stage_clock is not None:
                self.stage_clock.record_install(started, time.time())

    def _drain_spent(self) -> bool:
        """At shutdown: the drain's share of the budget is spent (center/shutdown.py); what
        is still queued is not applied (nor acknowledged: its robots resend it)."""
        if self.shutdown is None or not self.shutdown.spent(DRAIN_SHARE):
            return False
        log.warning("shutdown: %d queued registrations not applied (the drain's %.1f s "
                    "are spent; not acknowledged, their robots resend them)",
                    self._inbox.qsize(), DRAIN_SHARE * self.shutdown.budget_s)
        return True

    # -- steps ----------------------------------------------------------------------------
    def _apply(self, batch: list[QueuedRegistration]) -> None:
        """RegisterScan for a batch in FIFO order (one numba call per run of scans of one
        layout); the ones the intake marked implausible are refused in their place."""
        run: list[Registration] = []
        for item in batch:
            if item.refusal is None:
                reg = item.registration
                if self.joining is not None:  # an unplaced robot's: applied, not drawn
                    if self.joining.holds(reg.robot_id):
                        self._register_run(run)
                        run = []
                        self._applied(reg)
                        continue
                    reg = self.joining.to_shared(reg)
                run.append(reg)
                continue
            self._register_run(run)
            run = []
            self._refuse(item.registration, *item.refusal)
        self._register_run(run)
        changed = self.store.pop_dirty()
        self.rerender_spread.discard(changed)  # they go out now, the re-render in them
        self._coalescer.mark(changed)
        self._publish_applied([item.registration for item in batch])

    def _register_run(self, regs: list[Registration]) -> None:
        """Register `regs` in order; one RegisterScan fails is refused, the rest applied (a
        failure never escapes: it would end the writer, and the center with it)."""
        while regs:
            try:
                register_scans(self.store, [r.pose for r in regs], [r.scan for r in regs],
                               self._params)
            except RegisterError as e:  # regs[:e.index] are in the map
                for reg in regs[: e.index]:
                    self._applied(reg)
                self._refuse(regs[e.index], "register_error", str(e))
                regs = regs[e.index + 1:]
                continue
            except Exception:  # noqa: BLE001 - raised before any scan was written
                for reg in regs:  # find the one RegisterScan refuses; apply the others
                    self._apply_one(reg)
                return
            for reg in regs:
                self._applied(reg)
            return

    def _publish_applied(self, regs) -> None:
        """Applied notices (Ack durable=False), before the batch's tiles go out: an agent
        learns by which map version its registration is in the tiles it receives next."""
        for robot_id, boot_id in sorted({(r.robot_id, r.boot_id) for r in regs}):
            seq = self._ledger.applied_seq(robot_id, boot_id)
            if seq >= 0:
                self._link.publish_ack(robot_id, encode(Ack(
                    robot_id, boot_id, seq, self.store.map_version, durable=False)))

    def _apply_one(self, reg) -> None:
        try:  # the batch kernel with one scan: the one warm_up compiled
            register_scans(self.store, [reg.pose], [reg.scan], self._params)
        except Exception as e:  # noqa: BLE001 - one registration must not end the writer
            self._refuse(reg, "register_error", f"{type(e).__name__}: {shown(str(e), 200)}")
            return
        self._applied(reg)

    def _refuse(self, reg: Registration, reason: str, text: str) -> None:
        """Count and log a registration refused here, and consume its seq (logged as refused
        in the WAL) so that the stream moves on: later ones are not blocked behind it, and
        the sender's resends of it are duplicates."""
        self._refusals.warn(reason, f"robot {reg.robot_id!r} seq {reg.seq}: {text}")
        self._counters.count_rejected(reason)
        if self._wal is not None:
            self._wal.append(reg, refused=True)
        self._ledger.applied(reg.robot_id, reg.boot_id, reg.seq)

    def _applied(self, reg) -> None:
        payload = self._wal.append(reg) if self._wal is not None else None
        if self._last is not None:
            self._last.update(reg, payload)
        self._ledger.applied(reg.robot_id, reg.boot_id, reg.seq)
        latency = time.time() - reg.sent_at if reg.sent_at > 0 else None
        self._counters.count_registered(reg.robot_id, latency)
        self.applied += 1
        if self.joining is not None and self.joining.keep(reg):
            return  # kept apart: not in the shared map, nor in the pose graph
        if self.loops is not None:
            self.loops.offer(reg)

    def _publish_tiles(self, tiles: list[TileId]) -> None:
        """Each tile encoded once per publication, from a view of the map (this thread is
        its only writer, and the bytes are made before the next write)."""
        map_version = self.store.map_version
        for lv, tx, ty in tiles:
            found = self.store.tile_view(lv, tx, ty)
            if found is None:
                continue
            data, version = found
            payload = encode_tile(lv, tx, ty, version, data, map_version)
            self._cache.put((lv, tx, ty), payload)
            self._link.publish_tile((lv, tx, ty), payload)
            self.tiles_published[lv >= 1] += 1

    def _publish_acks(self) -> None:
        if self._wal is not None:
            self._wal.sync()  # an ack means "in the log": one fsync per batch
        for robot_id, boot_id, seq in self._ledger.pop_acks():
            self._link.publish_ack(robot_id, encode(Ack(robot_id, boot_id, seq,
                                                        self.store.map_version)))

    def _publish_stats(self) -> None:
        registered, rejected, p50, p99 = self._counters.snapshot()
        self._link.publish_stats(encode(Stats(time.time(), self._inbox.qsize(), registered,
                                              rejected, p50, p99,
                                              self._counters.latency_excluded)))

    def _publish_meta(self) -> None:
        g, p = self.store.geometry, self._params
        payload = encode(MapMeta(g.resolution, g.levels, g.tile_size, self.store.map_version,
                                 p.logodds_min, p.logodds_max))
        self._cache.meta = payload
        self._link.publish_meta(payload)

    def save(self, background: bool = False) -> None:
        """Map files + tile snapshot into out_dir (if any). The tiles are copied here (about
        a millisecond); the files are written by a saver thread when `background`, so the
        registrations do not wait for the disk. A failure is logged, not fatal."""
        if self._out_dir is None:
            return
        if self._saver is not None and self._saver.is_alive():
            if background:
                return  # the previous save is still being written: skip this one
            self._saver.join()
        started = time.time()
        tiles = [(t, *self.store.tile(*t)) for t in self.store.all_tiles()]
        checkpoint = None
        if self._wal is not None:  # the copied tiles hold every segment up to the closed one
            checkpoint = (self._wal, self._wal.rotate(), self._ledger.streams(),
                          self._last.copy() if self._last is not None else {})
        clock = self.stage_clock
        done = (lambda: clock.record_save(started, time.time())) if clock is not None else None
        args = (self.store.geometry, tiles, self.store.map_version, self._out_dir, checkpoint,
                done)
        if background:
            self._saver = threading.Thread(target=_write_in_background, args=args,
                                           name="center-saver", daemon=True)
            self._saver.start()
        else:
            _write_files(*args)


def _earliest(a: float | None, b: float | None) -> float | None:
    return a if b is None else b if a is None else min(a, b)


def _interval_s(rate_hz: float) -> float:
    return 1.0 / rate_hz if rate_hz > 0 else 0.0


def _write_in_background(*args) -> None:
    """The saver thread: _write_files below the registration path (center.thread_priority)."""
    lower_this_thread()
    _write_files(*args)


def _write_files(geometry, tiles, map_version: int, out_dir: Path, checkpoint=None,
                 done=None) -> None:
    """done(): called once the files are written (or failed to be)."""
    try:
        store = TileStore(geometry)
        for (lv, tx, ty), data, version in tiles:
            store.put_tile(lv, tx, ty, data, version)
        store.map_version = map_version
        save_map_files(store, out_dir)
        save_snapshot(store, out_dir / SNAPSHOT_NAME)
        if checkpoint is not None:
            wal, segment, streams, last = checkpoint
            wal.checkpoint(segment, store, streams, last)
    except Exception as e:  # noqa: BLE001 - a full disk must not stop the map server
        log.error("saving the map into %s failed: %s", out_dir, e)
    if done is not None:
        done()
