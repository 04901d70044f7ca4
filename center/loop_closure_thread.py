"""Loop closure in the center: a pose graph of the registrations the writer applied, searched
and optimized on a thread of its own; the writer only installs the re-rendered tiles.

The writer hands every applied registration to `offer` (a queue put: the writer never
waits). The loop thread moves its pose into the robot's newest frame (center.corrections),
adds it as a node of a `LoopCloser` (mapping.loop_closure: correlative closure search,
gtsam iSAM2) and keeps the scan. After an optimization it renders, off the map, the tiles
under the scans that moved (mapping.rerender.render_moved, from the kept scans at their
optimized poses) into a `RenderJob` with the robots' corrections, written to the frames file
first. Registrations the writer applied while the job was rendered are drawn into its
tiles by the loop thread once it is rendered (`_caught_up`), so the writer, which installs
a job between its batches (`install_due`), re-registers only the few it applied after that
(they would be erased otherwise), then the tiles replace the map's, and each correction goes out
on robot/<id>/correction with the map version that holds the new tiles. RegisterScan stays
the map's single writer.

A registration estimated in an older frame than the newest (in flight when a correction went
out) is drawn by the writer where its pose says; its node is put into the newest frame and
re-rendered with the next job, or when the loop thread finds no registration waiting (a
re-render registers every kept scan near the moved ones: measured on intel, flushing them
every 20 nodes kept the loop thread minutes behind a fast replay).

The loop thread runs at a higher nice value than the rest of the center and the agents
(center.thread_priority): its work may come later, theirs is paced (an agent drops a scan it
comes for more than a scan period late), and it is the fleet's largest CPU user (half a core
in a 12-robot run), so it takes a core only when they leave one.

Restart: `rebuild` re-adds the write-ahead log's registrations (center.wal keeps its segments
when loop closure is on), each pose moved into its robot's frame 0 by the frames file (so
consecutive poses differ by the motion the robot estimated, across corrections too), then
optimizes once, sends each robot the correction from the frame it is in to the optimized
graph and re-renders what the optimized graph moved.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mrmap.mapping.chain_information import body_covariance
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.loop_closure import LoopCloser, LoopClosureConfig
from mrmap.mapping.register import register_scans
from mrmap.mapping.rerender import RenderBatch, install, render_moved, scan_box
from mrmap.mapping.scan_points import scan_endpoints, within_usable_range
from mrmap.protocol import keys, se2
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Correction, Registration
from mrmap.protocol.tum import write_tum

from .corrections import CORRECTIONS_NAME, FrameBook
from .loop_closure_warm import warm_loop_kernels
from .shutdown import LOOPS_SHARE, LOOPS_TAKE_SHARE, ShutdownDeadline
from .thread_priority import BACKGROUND_NICE, lower_this_thread

log = logging.getLogger("mrmap.center")

# a correction smaller than this is not sent (nor applied to the graph's chain): the agent's
# live pose stays within it of the optimized one, and every edge is relative
CORRECTION_MIN_XY = 0.01  # [m]
CORRECTION_MIN_THETA = 0.005  # [rad]
# a re-render registers every kept scan near the moved ones (on intel nearly all: 0.5 s for
# 7,000 scans), so jobs are at least this far apart and take at most 1 / (1 + RENDER_DUTY)
# of the loop thread; what moved in between goes with the next one (corrections too)
RENDER_MIN_PERIOD_S = 1.0
# at shutdown (center/shutdown.py's shares) the end-of-run closure search may take this
# long [s] at most (LoopCloser.finish), and is skipped with less than FINISH_MIN_S for it
FINISH_BUDGET_S = 8.0
FINISH_MIN_S = 0.2
# [s] a re-render's cost per node before one was measured (on intel: 0.5 s for 7,000)
RENDER_S_PER_NODE = 1e-4
RENDER_DUTY = 2.0
LOOP_THREAD_NICE = BACKGROUND_NICE  # added to the loop thread's nice value (see above)
SUMMARY_NAME = "loop_closure.json"


@dataclass(frozen=True)
class RenderJob:
    """Tiles to install (RenderBatch), the count of offered registrations drawn into them
    (rendered as graph nodes, or caught up after the render), and the corrections to send
    once they are in the map (map_version filled in by the writer)."""

    batch: RenderBatch
    taken: int
    corrections: tuple[Correction, ...] = ()


class CenterLoopCloser:
    """The center's loop closer (see the module docstring). `offer` and `install_due` are
    the writer thread's; `run` is the loop thread's body."""

    def __init__(self, config: LoopClosureConfig, register: RegisterConfig, geometry,
                 usable_range: float, frames: FrameBook,
                 publish_correction: Callable[[str, bytes], None] | None = None):
        self.closer = LoopCloser(config)
        self.frames = frames
        self._register = register
        self._geometry = geometry
        self._usable_range = float(usable_range)
        self._publish = publish_correction
        self._inbox: queue.Queue = queue.Queue()
        self._jobs: queue.Queue = queue.Queue()
        # (offer index, registration): the writer appends and prunes, the loop thread reads
        # what it must catch up with (_caught_up); both under _recent_lock
        self._recent: deque = deque()
        self._recent_lock = threading.Lock()
        self._offered = 0  # writer writes (under _recent_lock)
        self._taken = 0  # loop thread writes, writer reads: offered registrations processed
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._abandon = False  # set at shutdown when the thread is too far behind
        self._scans: list = []
        self._boxes = np.zeros((64, 4))  # per node: its scan's footprint, own frame
        self._rendered = np.zeros((64, 3))  # per node: where the map holds it drawn
        self._raw: list[tuple] = []  # per node: the pose as registered (its own frame)
        self._meta: list[tuple[str, float, int]] = []  # per node: robot, stamp, frame
        self._misdrawn: list[int] = []
        self._corrections: list[Correction] = []  # sent with the next job
        self.thread_cpu_live_s = 0.0  # [s] the loop thread's CPU until the end-of-run work
        self.thread_cpu_s = 0.0  # [s] all of it
        self.scans_drawn = 0  # kept scans registered into re-render jobs
        self._next_render = 0.0  # [s, monotonic] no job before
        self.rerenders = 0
        self.tiles_rerendered = 0
        self.rerender_s = 0.0  # [s] loop thread, rendering
        self.install_s = 0.0  # [s] writer thread, installing
        self.installs = 0  # jobs installed by the writer
        self.caught_up = 0  # registrations the loop thread drew into its jobs after a render
        self.late_on_writer = 0  # registrations the writer drew into jobs at install
        self.corrections_sent = 0
        self.stale_frame = 0  # registrations estimated in an older frame than the newest
        self.rebuilt = 0  # nodes re-added from the write-ahead log at start
        self.thread_niced = False  # the loop thread's nice value was raised (run)
        # per robot placed by center/joining.py: the frame its chain is rebuilt in (frame 0
        # -> the shared frame; its frame 0 is its own, unrelated to the graph's)
        self.rebuild_base: dict[str, tuple] = {}
        self._shutdown: ShutdownDeadline | None = None  # set by close
        # [s] a re-render's cost per graph node, the highest seen (a re-render registers
        # nearly every kept scan); before the first: RENDER_S_PER_NODE
        self._render_s_per_node = RENDER_S_PER_NODE
        self.final_render = "none"  # at shutdown: done, skipped, abandoned (or none)

    # -- the writer's side ----------------------------------------------------------------
    def offer(self, reg: Registration) -> None:
        """An applied registration (writer thread; never blocks)."""
        with self._recent_lock:
            self._recent.append((self._offered, reg))
            self._offered += 1
            taken = self._taken
            while self._recent and self._recent[0][0] < taken - 1024:
                self._recent.popleft()
        self._inbox.put(reg)

    def install_due(self, store: TileStore) -> int:
        """Install every rendered job into the map (writer thread) and send its corrections;
        returns the tiles written."""
        written = 0
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return written
            t0 = time.perf_counter()
            late = [reg for i, reg in self._recent if i >= job.taken]
            self.late_on_writer += len(late)
            written += install(store, _with_late(store.geometry, job.batch, late,
                                                 self._register))
            store.map_version += 1  # a Tile at this version holds the new frame's tiles
            self.install_s += time.perf_counter() - t0
            self.installs += 1
            newest: dict[str, int] = {}
            for c in job.corrections:
                newest[c.robot_id] = max(newest.get(c.robot_id, 0), c.generation)
            self.frames.mark_sent(newest)  # a restart keeps them (one fsync for all)
            for c in job.corrections:
                if self._publish is not None:
                    self._publish(c.robot_id, encode(replace(
                        c, map_version=store.map_version, stamp=time.time())))
                self.corrections_sent += 1

    # -- the loop thread ------------------------------------------------------------------
    def start(self, rebuild_from=None) -> None:
        """Start the loop thread (center-loops); rebuild_from: the write-ahead log's
        registrations to rebuild the graph from first (a restart)."""
        self._thread = threading.Thread(target=self.run, args=(self._stop, rebuild_from),
                                        name="center-loops", daemon=True)
        self._thread.start()

    def close(self, store: TileStore, shutdown: ShutdownDeadline | None = None) -> None:
        """Writer thread, at shutdown (no more offers): let the loop thread take what is
        queued, optimize once more and stop; install its last jobs. Bounded by `shutdown`
        (None: a deadline of SHUTDOWN_BUDGET_S from now): a loop thread still taking when
        its share is spent gives up on the rest (what it has is kept; the write-ahead log
        holds them all for a restart's rebuild), and one still busy when loop closure's
        share is spent is left behind (a job it renders after that is not installed)."""
        self._shutdown = shutdown if shutdown is not None else ShutdownDeadline()
        if self._thread is not None:
            self._stop.set()
            self._thread.join(self._shutdown.left(LOOPS_TAKE_SHARE))
            if self._thread.is_alive():
                log.warning("loop closure: %d registrations not taken after %.1f s at "
                            "shutdown; giving up on them", self._offered - self._taken,
                            LOOPS_TAKE_SHARE * self._shutdown.budget_s)
                self._abandon = True
                self._thread.join(self._shutdown.left(LOOPS_SHARE))
            if self._thread.is_alive():
                log.warning("loop closure: still busy when its %.1f s of the shutdown were "
                            "spent; the map is saved without its last re-render",
                            LOOPS_SHARE * self._shutdown.budget_s)
                self.final_render = "abandoned"
        self.install_due(store)  # the jobs rendered so far (a job is the map's as a whole)

    def run(self, stop: threading.Event, rebuild_from=None) -> None:
        """Take registrations until `stop` is set and none is waiting, then optimize once
        more; rebuild_from: registrations to rebuild the graph from first. The search's
        kernels are loaded here before the first registration is added, not before the
        center's token: a cold start's first registration does not wait for their compile,
        which runs in a child process (center.loop_closure_warm), not on this thread, where
        it held the GIL the writer's acks need."""
        self.thread_niced = lower_this_thread(LOOP_THREAD_NICE)
        warmed = False
        if rebuild_from:
            warm_loop_kernels(self.closer.config)
            warmed = True
            self.rebuild(rebuild_from)
        while not self._abandon:
            try:
                reg = self._inbox.get(timeout=0.05)
            except queue.Empty:
                if stop.is_set():
                    break
                if self._misdrawn or self._corrections:
                    self._render_when_due()
                continue
            if not warmed:
                if warm_loop_kernels(self.closer.config, stop=stop) == "stopped":
                    log.warning("loop closure: stopped before its kernels were compiled; "
                                "the registrations waiting are not searched")
                    self._abandon = True
                    break
                warmed = True
            self._taken += 1  # this one is in the graph (and in any render) from here on
            try:
                self._add(reg, live=True)
            except Exception:  # noqa: BLE001 - the map server must outlive a loop closer bug
                log.exception("loop closure: robot %s seq %d", reg.robot_id, reg.seq)
        self.thread_cpu_live_s = time.thread_time()
        if len(self.closer) and self._abandon:  # given up at shutdown: nothing re-rendered
            self.final_render = "skipped"
        elif len(self.closer):  # the last search and batch, all drawn
            self._finish()
        self.thread_cpu_s = time.thread_time()

    def _finish(self) -> None:
        """The end-of-run search and batch optimization, then the forced re-render, each
        only when the shutdown's loop-closure share has time left for it (the re-render's
        cost estimated from the ones before, per node): otherwise skipped with one log line,
        and the saved map is the last one rendered (robot_<id>.tum then say where it holds
        each scan drawn: see write_outputs)."""
        shutdown = self._shutdown if self._shutdown is not None else ShutdownDeadline()
        render_s = self._render_s_per_node * len(self.closer)
        search_s = min(FINISH_BUDGET_S, (shutdown.left(LOOPS_SHARE) - 2.0 * render_s) / 3.0)
        if search_s >= FINISH_MIN_S:
            # the batch's mixture within what the re-render leaves (closer.finish)
            update = self.closer.finish(budget_s=search_s, batch_deadline=time.perf_counter()
                                        + shutdown.left(LOOPS_SHARE) - 2.0 * render_s)
            if update is not None:
                self._optimized(update, live=True)
        else:
            log.warning("loop closure: no time for the end-of-run search at shutdown "
                        "(%.1f s left, re-render ~%.1f s); skipped",
                        shutdown.left(LOOPS_SHARE), render_s)
        if shutdown.left(LOOPS_SHARE) < render_s:
            log.warning("loop closure: no time for the last re-render at shutdown (%.1f s "
                        "left, ~%.1f s needed); the map saved is the last one rendered",
                        shutdown.left(LOOPS_SHARE), render_s)
            self.final_render = "skipped"
            return
        self._render_when_due(force=True)
        self.final_render = "done"

    def rebuild(self, regs) -> None:
        """The graph from registrations applied before a restart (see the module docstring)."""
        for reg in regs:
            if self._abandon:
                return
            self._add(reg, live=False)
        self.rebuilt = len(self._raw)
        if not self.rebuilt:
            return
        for rid in self.closer.chains:  # the chains were built in frame 0: into the newest
            base = self.rebuild_base.get(rid, (0.0, 0.0, 0.0))
            self.closer.corrected(rid, se2.compose(self.frames.since_start(rid),
                                                   se2.inverse(base)))
        self._optimized(self.closer.optimize(), live=True, guesses_drawn=True)
        log.info("loop closure: rebuilt %d nodes (%d closures) from the write-ahead log",
                 self.rebuilt, len(self.closer.closures))

    def _add(self, reg: Registration, live: bool) -> None:
        rid = reg.robot_id
        # live, the chain is kept in the robot's newest frame (moved with each correction);
        # rebuilt, in its frame 0, where its first node is anchored
        pose = self.frames.to_newest(rid, reg.pose, reg.frame) if live else \
            se2.compose(self.rebuild_base.get(rid, (0.0, 0.0, 0.0)),
                        self.frames.to_start(rid, reg.pose, reg.frame))
        scan = within_usable_range(reg.scan, self._usable_range)
        node, update = self.closer.add_node(rid, pose, scan_endpoints(scan),
                                            match_cov=body_covariance(reg.pose[2],
                                                                      reg.match_cov),
                                            odom=reg.odom)
        if node >= len(self._boxes):
            self._boxes = np.concatenate([self._boxes, np.zeros_like(self._boxes)])
            self._rendered = np.concatenate([self._rendered, np.zeros_like(self._rendered)])
        self._scans.append(scan)
        self._boxes[node] = scan_box(scan, self._usable_range, self._register.max_range_clear)
        self._raw.append(tuple(float(v) for v in reg.pose))
        self._meta.append((rid, float(reg.stamp), int(reg.frame)))
        # live, the writer drew it at its pose as sent; rebuilt, taken as drawn in the newest
        # frame (the re-render after the rebuild moves what the optimization moved)
        self._rendered[node] = reg.pose if live else pose
        if live and reg.frame < self.frames.generation(rid):
            self.stale_frame += 1
            self._misdrawn.append(node)
        if update is not None and live:
            self._optimized(update, live=True)

    def _optimized(self, update, live: bool, guesses_drawn: bool = False) -> None:
        """After an optimization: corrections for the robots whose newest node moved, and a
        job re-rendering every node drawn too far from its optimized pose. guesses_drawn
        (after a rebuild): a robot's correction is from its newest node's guess (the pose
        its agent is in) to the optimized pose, not from the last optimization's."""
        poses = self.closer.graph.poses()
        corrections = []
        for rid, chain in self.closer.chains.items():
            k = chain[-1]
            if guesses_drawn:
                guess = self.frames.to_newest(rid, self._raw[k], self._meta[k][2])
                t = se2.compose(tuple(poses[k]), se2.inverse(guess))
            else:
                t = update.corrections.get(rid)
            if t is None or (abs(t[0]) < CORRECTION_MIN_XY and abs(t[1]) < CORRECTION_MIN_XY
                             and abs(t[2]) < CORRECTION_MIN_THETA):
                continue
            self.closer.corrected(rid, t)
            # sent with the job that re-renders it (a shutdown may skip that: then a
            # restart drops it, center.corrections)
            generation, since = self.frames.add(rid, t, sent=False)
            corrections.append(Correction(rid, generation, tuple(t), tuple(since)))
        self._corrections += corrections
        if live:
            self._render_when_due()

    def _render_when_due(self, force: bool = False) -> None:
        """A job for what the graph moved since the last one, with the corrections waiting,
        unless the last job was too recent (RENDER_MIN_PERIOD_S, RENDER_DUTY) or the center
        is shutting down (then only the last, forced one)."""
        now = time.monotonic()
        if not force and (now < self._next_render or self._stop.is_set()):
            return
        t0 = time.perf_counter()
        self._render(self.closer.graph.poses(), tuple(self._corrections))
        self._corrections.clear()
        self._next_render = now + max(RENDER_MIN_PERIOD_S,
                                      RENDER_DUTY * (time.perf_counter() - t0))

    def _render(self, poses: np.ndarray, corrections: tuple) -> None:
        n = len(poses)
        lc = self.closer.config
        drawn = self._rendered[:n]
        d = se2.between(drawn, poses)
        moved = np.flatnonzero((np.hypot(d[:, 0], d[:, 1]) > lc.moved_xy)
                               | (np.abs(d[:, 2]) > lc.moved_theta))
        self._misdrawn.clear()
        if not moved.size and not corrections:
            return
        t0 = time.perf_counter()
        batch = render_moved(self._geometry, self._scans, self._boxes[:n], poses, moved,
                             drawn[moved].copy(), self._register)
        self._rendered[moved] = poses[moved]
        self.rerender_s += time.perf_counter() - t0
        self.rerenders += 1
        self._render_s_per_node = max(self._render_s_per_node,
                                      (time.perf_counter() - t0) / max(1, n))
        self.tiles_rerendered += len(batch.tiles)
        self.scans_drawn += len(batch.drawn)
        batch, drawn_upto = self._caught_up(batch)
        self._jobs.put(RenderJob(batch, drawn_upto, corrections))

    def _caught_up(self, batch: RenderBatch) -> tuple[RenderBatch, int]:
        """The batch with the registrations the writer applied since this thread took its
        newest (the render took that long) drawn in, and the offered count it then holds:
        that RegisterScan work is done here, not on the writer thread at install, where it
        made the writer's slowest batches at 12 robots (docs/results.md)."""
        with self._recent_lock:
            upto = self._offered
            late = [reg for i, reg in self._recent if i >= self._taken]
        self.caught_up += len(late)
        return _with_late(self._geometry, batch, late, self._register), upto

    # -- outputs --------------------------------------------------------------------------
    def summary(self) -> dict:
        """Counters for center_stats / report.json."""
        return {**self.closer.counters.as_dict(), "nodes": len(self.closer),
                "closures": len(self.closer.closures),
                "closures_by_pair": self.closer.closures_by_pair(), "rerenders": self.rerenders,
                "tiles_rerendered": self.tiles_rerendered, "rerender_s": self.rerender_s,
                "install_s": self.install_s, "installs": self.installs,
                "scans_drawn": self.scans_drawn,
                "thread_cpu_live_s": self.thread_cpu_live_s,
                "thread_cpu_s": self.thread_cpu_s,
                "caught_up": self.caught_up, "late_on_writer": self.late_on_writer,
                "corrections_sent": self.corrections_sent,
                "stale_frame": self.stale_frame, "rebuilt": self.rebuilt,
                "thread_niced": self.thread_niced,
                "final_render": self.final_render,
                "not_taken": self._offered - self._taken}

    def write_outputs(self, out_dir: Path) -> None:
        """robot_<id>.tum (optimized) and robot_<id>.online.tum (as registered live) per robot
        at its registrations' stamps, and loop_closure.json: the summary, every node (robot,
        stamp, frame, pose as registered, optimized pose) and every robot's frames. When the
        shutdown had no time for the last re-render, robot_<id>.tum holds the poses the saved
        map has the scans drawn at (consistent with it; the optimized ones stay in
        loop_closure.json)."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        poses = self.closer.graph.poses().copy()
        n = len(poses)
        drawn = self._rendered[:n].copy() if self.final_render in ("skipped", "abandoned") \
            else poses
        m = min(n, len(self._meta), len(self._raw))  # a loop thread left behind may be adding
        nodes = [[rid, stamp, frame, list(raw), poses[k].tolist()]
                 for k, ((rid, stamp, frame), raw) in enumerate(zip(self._meta[:m],
                                                                    self._raw[:m],
                                                                    strict=True))]
        for rid, chain in list(self.closer.chains.items()):
            chain = [k for k in chain if k < m]
            ids = np.asarray(chain, dtype=np.int64)
            stamps = np.array([self._meta[k][1] for k in chain])
            write_tum(out_dir / f"robot_{rid}.tum", stamps, drawn[ids],
                      header=f"mrmap center: robot {rid}'s registrations, "
                             + ("optimized" if drawn is poses else "as the map holds them"))
            write_tum(out_dir / f"robot_{rid}.online.tum", stamps,
                      np.asarray([self._raw[k] for k in chain]),
                      header=f"mrmap center: robot {rid}'s registrations as estimated live")
        (out_dir / SUMMARY_NAME).write_text(json.dumps(
            {"summary": self.summary(), "frames": self.frames.as_dict(), "nodes": nodes}))


def _with_late(geometry, batch: RenderBatch, late: list[Registration],
               params: RegisterConfig) -> RenderBatch:
    """The batch with the registrations the writer applied after it was rendered drawn into
    its tiles (where they are in the map now: at their poses as sent)."""
    if not late or not batch.tiles:
        return batch
    fresh = TileStore(geometry)
    for (lv, tx, ty), data in batch.tiles.items():
        if data is not None:
            fresh.put_tile(lv, tx, ty, data, 1)
    register_scans(fresh, [r.pose for r in late], [r.scan for r in late], params)
    tiles = {}
    for key in batch.tiles:
        found = fresh.tile(*key)
        tiles[key] = None if found is None else found[0].copy()
    return RenderBatch(tiles, batch.drawn)


class CorrectionLink:
    """robot/<id>/correction publishers on the center's session (reliable, blocking: a
    correction must not be dropped), one per robot, made at its first correction."""

    def __init__(self, session, fleet: str):
        self._session = session
        self._fleet = fleet
        self._pubs: dict = {}

    def __call__(self, robot_id: str, payload: bytes) -> None:
        import zenoh

        pub = self._pubs.get(robot_id)
        if pub is None:
            pub = self._session.declare_publisher(
                keys.correction_key(self._fleet, robot_id),
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK)
            self._pubs[robot_id] = pub
        pub.put(payload)


def frame_book(config) -> FrameBook:
    """The robots' frames, kept in <out_dir>/corrections.jsonl (in memory without one)."""
    return FrameBook(None if config.out_dir is None
                     else Path(config.out_dir) / CORRECTIONS_NAME)


def start_center_loops(config, geometry, session, writer,
                       rebuild_from=None, frames: FrameBook | None = None,
                       rebuild_base: dict | None = None) -> CenterLoopCloser | None:
    """The center's loop closer (config.loop_closure; None when off), hooked into the
    writer and started; corrections go out on `session`; rebuild_from: the write-ahead
    log's registrations (a restart); frames: the robots' frames (None: frame_book(config));
    rebuild_base: per placed robot the frame its chain is rebuilt in (CenterLoopCloser)."""
    if not config.loop_closure:
        return None
    frames = frames if frames is not None else frame_book(config)
    loops = CenterLoopCloser(LoopClosureConfig(), config.register, geometry, math.inf, frames,
                             CorrectionLink(session, config.fleet))
    loops.rebuild_base = dict(rebuild_base or {})
    writer.loops = loops
    loops.start(rebuild_from)
    return loops
