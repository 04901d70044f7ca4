"""Robots with an unknown start in the center: kept apart until placed, then joined.

A roster robot without an initial pose (CenterConfig.unknown_start_ids) maps in its own
frame: its agent (`mrmap agent --unknown-start`) starts at (0, 0, 0) there. The rules:

- Kept apart. Its registrations are applied as any other's (write-ahead log, ledger, acks)
  but never registered into the shared map nor offered to the loop closer: the writer hands
  them to `keep`. Its agent maps against its replica, which then holds only its own
  registrations (it installs no center tile while unplaced): the private map. The center
  draws the same private map (`private_maps`, saved as private_<id>.pgm at shutdown).
- Searched for off the writer thread, on a thread of its own (center-joining): every
  `attempt_every` kept scans, the thread busy SEARCH_DUTY of the time at most (a pass of
  d seconds is followed by (1 / SEARCH_DUTY - 1) d idle; a count backoff stepped over the
  few seconds of stream that place office_maze's r1, docs/results.md), global_placement matches
  its newest kept scans against the shared map (branch and bound over the whole map and all
  headings; several probes must agree on one transform, none with a second hypothesis
  within 0.9x), on a copy of the shared map's finest tiles that the writer makes between
  its batches when asked (about a millisecond; the map is the writer's alone).
- Placed (transform T: shared <- own), the writer installs it between its batches: every
  kept registration at T (+) pose into the shared map as one RegisterScan batch (and to the
  loop closer), the join written down (joins.jsonl, fsynced; frame 1 = T in the frames
  file), then the correction out on robot/<id>/correction (generation 1, T, the map version
  holding the batch). Its registrations still estimated in frame 0 (in flight) are moved by
  T before they are applied (`to_shared`), and a new boot registering in frame 0 (an agent
  restarted afresh in its own frame) is sent the placement again. From there it is any robot.
- Through another unplaced robot. A robot the shared map does not place is searched for in
  the other unplaced robots' private maps too; found in one (transform M: its own frame ->
  the other's), the two are linked, and once either is placed the other is placed with it
  (T (+) M, or T (+) inverse(M)), its agent told as if the shared map had placed it (its
  agent stays in its own frame until then: a link changes nothing it maps against).
- Restart. While a robot is unknown-start the write-ahead log keeps every segment: the kept
  registrations of a robot not joined are read back from it (`restore`); a joined robot's
  frame-0 registrations go into the recovered shared map at T (+) pose (`shared_replay`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.global_placement import (
    PlacementConfig,
    occupied_points,
    place_robot,
    shared_map_grids,
)
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scans
from mrmap.mapping.scan_points import scan_endpoints, within_usable_range
from mrmap.protocol import se2
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Correction, Registration

from .corrections import FrameBook
from .errors import CenterError
from .mapfiles import save_map_files

log = logging.getLogger("mrmap.center")

JOINS_NAME = "joins.jsonl"
SUMMARY_NAME = "joining.json"
PLACED_FRAME = 1  # a placed robot's shared frame: the first correction it gets
# shared-map registrations applied before the search's grids are rebuilt from a new copy
# (a rebuild of office_maze's grids costs about what a search does)
REGRID_AFTER = 100
PRIVATE_REGRID_AFTER = 20  # the same for an unplaced robot's private map (its own kept scans)
SNAPSHOT_WAIT_S = 5.0  # [s] the longest the search waits for the writer's copy of the map
SEARCH_DUTY = 0.5  # the search thread's share of wall time at most (half a core)


@dataclass(frozen=True)
class JoinRecord:
    """How a robot joined: transform shared <- its own frame (x [m], y [m], theta [rad]),
    after how many seconds of its own stream (its first kept stamp to the newest searched),
    after how many searches, with how many kept registrations, at which map version the
    shared map held them, and the placement's figures (Placement.as_dict)."""

    robot_id: str
    transform: tuple[float, float, float]
    after_s: float
    attempts: int
    kept: int
    map_version: int
    placement: dict = field(default_factory=dict)
    via: str | None = None  # the unplaced robot in whose map it was found first, if any


@dataclass
class _Unplaced:
    """An unknown-start robot not placed yet: its kept registrations (the writer appends),
    their hit endpoints (the search thread computes them), its search schedule."""

    kept: list = field(default_factory=list)
    points: list = field(default_factory=list)
    attempts: int = 0
    next_attempt: int = 0  # kept registrations at which the next search runs
    placing: bool = False  # a placement is waiting for the writer
    last: dict | None = None  # the last search's Placement.as_dict()
    private: TileStore | None = None  # search thread: its kept scans drawn in its own frame
    drawn: int = 0  # kept registrations drawn into `private`
    grids: object = None  # the likelihood grids of `private` (global_placement)
    grids_at: int = -PRIVATE_REGRID_AFTER  # `drawn` when they were built
    via: str | None = None  # the unplaced robot in whose map it was found, if any


@dataclass(frozen=True)
class _PlacementJob:
    robot_id: str
    transform: tuple[float, float, float]
    searched: int  # kept registrations the search used
    attempts: int
    placement: dict
    via: str | None = None  # placed through this robot's map (a link), if any


class CenterJoining:
    """See the module docstring. `holds`, `keep`, `to_shared`, `service` are the writer
    thread's; `run` is the search thread's; `restore` and `shared_replay` run before both
    start."""

    def __init__(self, unknown_ids, geometry, register: RegisterConfig, frames: FrameBook,
                 out_dir: Path | None = None,
                 publish_correction: Callable[[str, bytes], None] | None = None,
                 placement: PlacementConfig | None = None, attempt_every: int = 10,
                 link_unplaced: bool = True):
        if attempt_every < 1:
            raise CenterError(f"unknown start: attempt_every must be >= 1, got {attempt_every}")
        self._geometry = geometry
        self._register = register
        self.frames = frames
        self._out_dir = Path(out_dir) if out_dir is not None else None
        self.publish_correction = publish_correction
        self.placement_config = placement or PlacementConfig()
        self.attempt_every = int(attempt_every)
        self.unknown_ids = frozenset(unknown_ids)
        self.link_unplaced = bool(link_unplaced)
        # search thread: links[a][b] = M, a's own frame -> b's (both unplaced when found)
        self._links: dict[str, dict[str, tuple]] = {}
        self.links_found: list[dict] = []
        self.joins: dict[str, JoinRecord] = self._load_joins()
        for rid, rec in self.joins.items():  # a crash between the two files: frame 1 = T
            if self.frames.generation(rid) == 0:
                self.frames.add(rid, rec.transform)
        self._unplaced = {rid: _Unplaced() for rid in sorted(self.unknown_ids)
                          if rid not in self.joins}
        self._jobs: queue.Queue = queue.Queue()
        self._told: set[tuple[str, str]] = set()  # writer: (robot, boot) sent its placement
        self._want_copy = threading.Event()
        self._copies: queue.Queue = queue.Queue(maxsize=1)
        self._wake = threading.Event()
        self._shared_applied = 0  # writer: registrations applied into the shared map
        self._grids = None
        self._grids_at = -REGRID_AFTER
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.search_s = 0.0  # [s] search thread: grids and searches
        self.copies = 0

    # -- before the threads ---------------------------------------------------------------
    def restore(self, regs) -> int:
        """The kept registrations of the robots not joined, from the write-ahead log's
        (in log order); returns how many."""
        n = 0
        for reg in regs:
            u = self._unplaced.get(reg.robot_id)
            if u is not None:
                u.kept.append(reg)
                n += 1
        if n:
            log.info("unknown start: %d kept registrations restored (%s)", n,
                     {rid: len(u.kept) for rid, u in self._unplaced.items()})
        return n

    def shared_replay(self, tail, everything, checkpoint_version: int) -> list[Registration]:
        """What a restarted center registers into its recovered shared map: the log tail
        without the unplaced robots' registrations, a joined robot's frame-0 ones moved into
        the shared frame, and, for a join the checkpoint (at map version checkpoint_version)
        does not hold yet, that robot's frame-0 registrations from before the tail too."""
        in_tail = {(r.robot_id, r.boot_id, r.seq) for r in tail}
        out = []
        for rid, rec in sorted(self.joins.items()):
            if rec.map_version > checkpoint_version:
                out += [self.to_shared(r) for r in everything if r.robot_id == rid
                        and r.frame == 0 and (r.robot_id, r.boot_id, r.seq) not in in_tail]
        out += [self.to_shared(r) for r in tail if r.robot_id not in self._unplaced]
        return out

    def in_shared(self, reg: Registration) -> bool:
        """Whether a registration of the log is in the shared map (not an unplaced robot's)."""
        return reg.robot_id not in self._unplaced

    def rebuild_base(self) -> dict:
        """Per joined robot the frame its loop-closure chain is rebuilt in (its placement)."""
        return {rid: rec.transform for rid, rec in self.joins.items()}

    # -- the writer's side ----------------------------------------------------------------
    def holds(self, robot_id: str) -> bool:
        """The robot is unplaced: its registrations stay out of the shared map."""
        return robot_id in self._unplaced

    def keep(self, reg: Registration) -> bool:
        """An applied registration (writer thread): kept apart when its robot is unplaced
        (True), else counted as one more in the shared map (False)."""
        u = self._unplaced.get(reg.robot_id)
        if u is None:
            self._shared_applied += 1
            return False
        u.kept.append(reg)
        self._wake.set()
        return True

    def to_shared(self, reg: Registration) -> Registration:
        """A joined robot's registration estimated in its own frame (frame 0: in flight
        when it was placed) moved into the shared frame; any other as it is."""
        rec = self.joins.get(reg.robot_id)
        if rec is None or reg.frame != 0:
            return reg
        if (reg.robot_id, reg.boot_id) not in self._told:  # a boot that was not told (an
            self._told.add((reg.robot_id, reg.boot_id))    # agent restarted afresh): told
            self._send_correction(rec)
        return replace(reg, pose=se2.compose(rec.transform, reg.pose), frame=PLACED_FRAME)

    def _send_correction(self, rec: JoinRecord) -> None:
        if self.publish_correction is not None:
            self.publish_correction(rec.robot_id, encode(Correction(
                rec.robot_id, PLACED_FRAME, rec.transform,
                self.frames.since_start(rec.robot_id, PLACED_FRAME), rec.map_version,
                time.time())))

    def service(self, store: TileStore, loops=None) -> bool:
        """Between the writer's batches: a copy of the shared map's finest tiles when the
        search asked for one, and every placement found installed (see the module
        docstring); True when the shared map changed."""
        if self._want_copy.is_set():
            self._want_copy.clear()
            tiles = [(t, store.tile(*t)[0]) for t in store.all_tiles() if t[0] == 0]
            try:
                self._copies.put_nowait(tiles)
            except queue.Full:
                pass
        changed = False
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return changed
            self._install(store, job, loops)
            changed = True

    def _install(self, store: TileStore, job: _PlacementJob, loops) -> None:
        rid, t = job.robot_id, job.transform
        u = self._unplaced[rid]
        first = u.kept[0].stamp if u.kept else 0.0
        newest = u.kept[min(job.searched, len(u.kept)) - 1].stamp if u.kept else 0.0
        rec = JoinRecord(rid, t, float(newest - first), job.attempts, len(u.kept), 0,
                         job.placement, job.via)
        self.joins[rid] = rec  # to_shared moves its frame-0 registrations from here on
        self._told.update((rid, r.boot_id) for r in u.kept)  # told below, once
        moved = [self.to_shared(r) for r in u.kept]
        if moved:
            try:
                register_scans(store, [r.pose for r in moved], [r.scan for r in moved],
                               self._register)
            except Exception as e:  # noqa: BLE001 - the writer must outlive one bad scan
                log.error("unknown start: robot %s: RegisterScan refused its kept scans: %s",
                          rid, e)
        store.map_version += 1  # a Tile at this version holds them
        rec = replace(rec, map_version=store.map_version)
        self.joins[rid] = rec
        self._write_join(rec)
        if self.frames.generation(rid) == 0:
            self.frames.add(rid, t)
        del self._unplaced[rid]
        if loops is not None:
            for r in moved:
                loops.offer(r)
        self._send_correction(rec)
        log.info("unknown start: robot %s joined at (%.3f m, %.3f m, %.4f rad) after %d "
                 "searches, %d kept registrations", rid, *t, job.attempts, len(moved))

    # -- the search thread ----------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, args=(self._stop,),
                                        name="center-joining", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def run(self, stop: threading.Event) -> None:
        """Search for every unplaced robot that is due, until `stop` is set."""
        while not stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            t0 = time.perf_counter()
            self.search_pass(stop)
            busy = time.perf_counter() - t0
            stop.wait(busy * (1.0 / SEARCH_DUTY - 1.0))  # the duty cycle (see the docstring)

    def search_pass(self, stop: threading.Event) -> None:
        """One pass: a search for every unplaced robot that is due (the search thread's)."""
        for rid, u in sorted(list(self._unplaced.items())):
            if stop.is_set():
                return
            try:
                self._search_if_due(rid, u, stop)
            except Exception:  # noqa: BLE001 - the map server must outlive a search bug
                log.exception("unknown start: searching for robot %s", rid)
                u.next_attempt = len(u.kept) + 4 * self.attempt_every

    def _search_if_due(self, rid: str, u: _Unplaced, stop: threading.Event) -> None:
        c = self.placement_config
        n = len(u.kept)
        if u.placing or n < max(u.next_attempt, c.min_scans()):
            return
        t0 = time.perf_counter()
        while len(u.points) < n:
            scan = within_usable_range(u.kept[len(u.points)].scan, math.inf)
            u.points.append(scan_endpoints(scan))
        grids = self._shared_grids(stop)
        poses = np.asarray([r.pose for r in u.kept[:n]], dtype=np.float64)
        placement = place_robot(grids, poses, u.points[:n], c)
        self.search_s += time.perf_counter() - t0
        u.attempts += 1
        u.last = placement.as_dict()
        u.next_attempt = n + self.attempt_every
        log.info("unknown start: robot %s search %d on %d kept scans: %s", rid, u.attempts,
                 n, placement.why)
        if placement.placed:
            self._place_group(rid, tuple(float(v) for v in placement.transform),
                              placement.as_dict())
        elif self.link_unplaced:
            self._link_if_found(rid, u, poses, stop)

    def _place_group(self, rid: str, transform: tuple, placement: dict) -> None:
        """Jobs placing rid at transform and every unplaced robot linked to it (through
        the links' transforms)."""
        for member, to_rid in self._group(rid).items():
            m = self._unplaced.get(member)
            if m is None or m.placing:
                continue
            m.placing = True
            self._jobs.put(_PlacementJob(member, se2.compose(transform, to_rid), len(m.kept),
                                         m.attempts, placement,
                                         None if member == rid else (m.via or rid)))

    def _group(self, rid: str) -> dict[str, tuple]:
        """rid and every robot linked to it (transitively), each with the transform from
        its own frame to rid's."""
        group = {rid: (0.0, 0.0, 0.0)}
        todo = [rid]
        while todo:
            z = todo.pop()
            for y, m_zy in self._links.get(z, {}).items():  # z's frame -> y's
                if y not in group:
                    group[y] = se2.compose(group[z], se2.inverse(m_zy))
                    todo.append(y)
        return group

    def _link_if_found(self, rid: str, u: _Unplaced, poses, stop: threading.Event) -> None:
        """rid searched for in the private map of each unplaced robot not linked to it yet;
        the first that places it is linked (see the module docstring)."""
        c = self.placement_config
        linked = self._group(rid)
        for other, o in sorted(list(self._unplaced.items())):
            if other in linked or o.placing or stop.is_set():
                continue
            grids = self._private_grids(o)
            if grids is None:
                continue
            t0 = time.perf_counter()
            found = place_robot(grids, poses, u.points[:len(poses)], c)
            self.search_s += time.perf_counter() - t0
            if found.placed:
                m = tuple(float(v) for v in found.transform)  # rid's frame -> other's
                self._links.setdefault(rid, {})[other] = m
                self._links.setdefault(other, {})[rid] = se2.inverse(m)
                u.via = u.via or other
                self.links_found.append({"robot": rid, "in_map_of": other,
                                         "transform": list(m)})
                log.info("unknown start: robot %s found in robot %s's map at (%.3f m, "
                         "%.3f m, %.4f rad)", rid, other, *m)
                return

    def _private_grids(self, o: _Unplaced):
        """The likelihood grids of an unplaced robot's private map (rebuilt once it has
        PRIVATE_REGRID_AFTER more kept scans; None while it has too few wall points)."""
        kept = list(o.kept)
        if o.private is None:
            o.private = TileStore(self._geometry)
        if o.drawn < len(kept):
            new = kept[o.drawn:]
            register_scans(o.private, [r.pose for r in new], [r.scan for r in new],
                           self._register)
            o.drawn = len(kept)
        if o.grids is None or o.drawn - o.grids_at >= PRIVATE_REGRID_AFTER:
            c = self.placement_config
            o.grids = shared_map_grids(occupied_points(o.private, 0, c.occupied_logodds), c)
            o.grids_at = o.drawn
        return o.grids

    def _shared_grids(self, stop: threading.Event):
        """The shared map's likelihood grids, from a new copy once REGRID_AFTER registrations
        (fewer while it is small) went into it since the last (None: the map is nearly empty,
        or no copy came)."""
        # a small map is rebuilt sooner: once it has grown by half (10 registrations at least)
        due = min(REGRID_AFTER, max(10, self._grids_at // 2))
        if self._grids is not None and self._shared_applied - self._grids_at < due:
            return self._grids
        at = self._shared_applied
        self._want_copy.set()
        try:
            tiles = self._copies.get(timeout=SNAPSHOT_WAIT_S)
        except queue.Empty:
            log.warning("unknown start: no copy of the shared map from the writer within "
                        "%.0f s", SNAPSHOT_WAIT_S)
            return self._grids
        self.copies += 1
        store = TileStore(self._geometry)
        for (lv, tx, ty), data in tiles:
            store.put_tile(lv, tx, ty, data, 1)
        c = self.placement_config
        self._grids = shared_map_grids(occupied_points(store, 0, c.occupied_logodds), c)
        self._grids_at = at
        return self._grids

    # -- outputs --------------------------------------------------------------------------
    def summary(self) -> dict:
        """Per unknown-start robot: joined, joined_after_s, searches, kept registrations and
        the transform (joined) or the last search's verdict (not joined)."""
        out = {}
        for rid in sorted(self.unknown_ids):
            rec = self.joins.get(rid)
            if rec is not None:
                out[rid] = {"start": "unknown", "joined": True, "joined_after_s": rec.after_s,
                            "attempts": rec.attempts, "kept_scans": rec.kept,
                            "transform": list(rec.transform), "map_version": rec.map_version,
                            "placement": rec.placement, "found_in_map_of": rec.via}
                continue
            u = self._unplaced.get(rid, _Unplaced())
            why = (u.last or {}).get("why", "too_few_scans")
            out[rid] = {"start": "unknown", "joined": False, "joined_after_s": None,
                        "attempts": u.attempts, "kept_scans": len(u.kept),
                        "found_in_map_of": u.via,
                        "why": "never_overlapped" if why in ("no_good_match", "inconsistent")
                        else why, "last_search": u.last}
        return out

    def private_maps(self) -> dict[str, TileStore]:
        """Each unplaced robot's private map: its kept scans in its own frame."""
        maps = {}
        for rid, u in sorted(list(self._unplaced.items())):
            store = TileStore(self._geometry)
            if u.kept:
                register_scans(store, [r.pose for r in u.kept], [r.scan for r in u.kept],
                               self._register)
            maps[rid] = store
        return maps

    def write_outputs(self, out_dir: Path) -> None:
        """joining.json (the summary, the search's seconds) and private_<id>.pgm/.yaml of
        every robot still unplaced."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / SUMMARY_NAME).write_text(json.dumps(
            {"robots": self.summary(), "search_s": self.search_s, "copies": self.copies,
             "links": self.links_found},
            indent=2))
        for rid, store in self.private_maps().items():
            if store.all_tiles():
                save_map_files(store, out_dir, stem=f"private_{rid}")

    # -- the joins file -------------------------------------------------------------------
    def _load_joins(self) -> dict[str, JoinRecord]:
        if self._out_dir is None or not (self._out_dir / JOINS_NAME).exists():
            return {}
        joins = {}
        path = self._out_dir / JOINS_NAME
        for k, line in enumerate(path.read_text().splitlines()):
            try:
                d = json.loads(line)
                rec = JoinRecord(str(d["robot_id"]), tuple(float(v) for v in d["transform"]),
                                 float(d["after_s"]), int(d["attempts"]), int(d["kept"]),
                                 int(d["map_version"]), dict(d.get("placement", {})),
                                 d.get("via"))
            except (ValueError, KeyError, TypeError):
                log.warning("joins file %s line %d: unreadable, ignored (a torn last write)",
                            path, k + 1)
                continue
            if rec.robot_id in self.unknown_ids and len(rec.transform) == 3:
                joins[rec.robot_id] = rec
        return joins

    def _write_join(self, rec: JoinRecord) -> None:
        if self._out_dir is None:
            return
        line = json.dumps({"robot_id": rec.robot_id, "transform": list(rec.transform),
                           "after_s": rec.after_s, "attempts": rec.attempts, "kept": rec.kept,
                           "map_version": rec.map_version, "placement": rec.placement,
                           "via": rec.via})
        path = self._out_dir / JOINS_NAME
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "a") as f:
                f.write(line + "\n")
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:
            raise CenterError(f"joins file {path}: {e}") from e


def unknown_start_joining(config, geometry, frames: FrameBook) -> CenterJoining | None:
    """The center's CenterJoining for config.unknown_start_ids (None: every start known)."""
    if not config.unknown_start_ids:
        return None
    return CenterJoining(config.unknown_start_ids, geometry, config.register, frames,
                         config.out_dir)
