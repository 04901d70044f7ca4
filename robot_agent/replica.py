"""The agent's local replica of the shared map: a TileStore fed by the initial map query and
the tile subscription. The subscription's samples wait in a Zenoh channel (Rust side: Zenoh's
threads never take the GIL for them) until the matching thread drains it between scans
(`apply_pending`): the newest sample of each tile is decoded and installed, older ones are
skipped. Query replies go through `on_tile_sample` (decode + enqueue).

The view. The agent subscribes only to the tiles of the robot's view (`look_at`: the tiles
around its last scan's endpoints within VIEW_RANGE_M, on every level; `on_view` tells
robot_agent.tile_subscriptions). A sample of a tile that has left the view but is still
subscribed (its linger) waits undecoded, the newest one only, until the tile comes back into
view: the matcher reads the map only around the endpoints (every tile to every agent
dropped 885 of 4,000 scans per robot with 12 robots: docs/decisions/0003-tiles-by-view.md).

Own registrations. The agent writes its own registrations into the replica at once
(`register`). A center tile replaces the tile, so a tile the center sent before it had
applied the robot's newest registrations would erase them here (after a partition a robot
jumped 1 m so; docs/decisions/0003-tiles-by-view.md). So every tile and every ack carry the
center's map version (Tile.map_version: the registrations it holds; Ack.map_version: by when
the acked seq was applied), and after installing a tile the replica writes back into that
tile, and only that one, its own registrations the tile does not hold yet (the newest
OWN_KEPT, oldest first), once they are WRITE_BACK_AFTER_S old (the first EARLY_OWN of a boot
at once).
"""

from __future__ import annotations

import bisect
import logging
import math
import queue
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from mrmap.mapping.errors import MappingError
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scan
from mrmap.mapping.register.reach import TileReach, reached_tiles
from mrmap.mapping.scan_points import scan_endpoints
from mrmap.protocol.codec import decode_tile
from mrmap.protocol.errors import DecodeError, KeyExprError
from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.keys import KeyKind, parse_key, tile_of
from mrmap.protocol.messages import Scan, Tile
from mrmap.protocol.se2 import compose

log = logging.getLogger("mrmap.agent")

TileId = tuple[int, int, int]  # (level, tx, ty)


# the view reaches this many tiles beyond the tiles holding the last scan's endpoints: the
# matcher's bilinear reads cross tile borders, and the robot moves between looks
VIEW_MARGIN_TILES = 1
# endpoints farther than this [m] do not widen the view: in office_maze a 30 m lidar sees
# down corridors into most of the building, and the view (the tiles an agent subscribes to)
# held up to the whole map. A far tile keeps the version it had when it was last near (or
# from the map query); only other robots' changes there wait until the robot comes closer
VIEW_RANGE_M = 10.0
OWN_KEPT = 64  # own registrations kept for writing back over older center tiles (~10 s)
# a tile lacking only registrations younger than this is installed as it is (0: every
# lacking tile gets them back), except for the boot's first EARLY_OWN registrations. Measured:
# written back every time, 12 robots at 40 Hz wrote back 10,000-14,000 registration x tile
# per robot in 100 s (every coarse tile others changed lacked the newest own scan for the
# few ms before the center applied it): agents' CPU 4.9 -> 12 %, 680 of 4,000 scans dropped.
# Normally the tile's next version holds the scan within ~50 ms. But with 0.3 s for all,
# a robot jumped 8 cm / 3 deg at its sixth scan: a coarse tile sent before its first
# registration was applied erased that scan while the map held little else.
WRITE_BACK_AFTER_S = 0.3
EARLY_OWN = 16
# at most this many (the newest) are written back per batch: with a backlog (a partition
# just healed, nothing acked for 25 s) every tile lacked all 64 and one run re-registered
# 300,000 scans; the newest ~1.5 s of driving is what localization leans on
WRITE_BACK_MAX = 8
# a paced agent decodes and installs at most this many channel tiles per scan; the rest wait
# in their channels (the newest sample each) for the next scans. Measured with 12 robots
# starting together: 10-48 tiles arrived at each agent ~75 ms in, all agents installed them
# in the same scan, and on 2 cores that scan's work took 12-23 ms of wall time (the
# start's dropped scans); in steady state an agent installs 1.5-3 tiles per scan
INSTALLS_PER_SCAN = 8
_SCRATCH_MAX_TILES = 4096  # the write-back's scratch map is started afresh beyond this
# tile keys parsed once, then looked up (a key was parsed twice per tile sample: its view
# check and its decode); started afresh beyond this many keys
_TILE_KEYS_MAX = 65536


@dataclass
class _Own:
    """One of this robot's registrations (this boot), as it was written into the replica."""

    seq: int
    pose: tuple
    scan: Scan
    at: float  # when it was written here [s, monotonic]
    applied_at: int | None = None  # the center's map version by which it was applied
    # the tiles (level, tx, ty) it can write (mapping.register.reach), whatever they hold;
    # None: not known (every tile lacking it gets it replayed)
    reaches: TileReach | None = None


class MapReplica:
    def __init__(self, store: TileStore, channel=None, on_view=None):
        """channel: a Zenoh subscriber on the tile keys with a channel handler, or anything
        with its `try_recv` (robot_agent.tile_subscriptions), or None (tiles only through
        on_tile_sample). on_view(view): told every view `look_at` takes (the agent's tile
        subscriptions follow it), or None."""
        self.store = store
        self._on_view = on_view
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._channel = channel
        self._view: frozenset | None = None  # tiles in view (None: all, before a first look)
        self._far: dict[TileId, tuple[str, object]] = {}  # out of view: newest (key, sample)
        self._came_into_view: list[tuple[str, object]] = []
        # per tile, the newest version the center sent: what "newer" means for a received
        # tile (the store's own versions also move with local registrations, see register)
        self._center_versions: dict[tuple[int, int, int], int] = {}
        self.received = 0
        self.newest_map_version = 0  # the highest Tile.map_version installed
        self.refused = 0
        self.superseded = 0  # channel samples skipped: a newer one of the tile came after
        self.deferred = 0  # channel samples that waited out of view (installed later or never)
        self.postponed = 0  # drains that stopped at their install budget (more may wait)
        self._own: deque[_Own] = deque(maxlen=OWN_KEPT)
        self._register_params = None
        self._scratch: TileStore | None = None
        self.written_back = 0  # own registrations written back over center tiles (tile x reg)
        # (tile x reg) a tile lacked but was not replayed into: the registration cannot reach it
        self.write_back_skipped = 0
        # every applied_at set so far came in order (none below an earlier one): what
        # _lacks_old's shortcut needs; the highest one set
        self._applied_in_order = True
        self._applied_high = 0
        self._tile_keys: dict[str, TileId] = {}  # tile key -> (level, tx, ty), see _tile_of

    def on_tile_sample(self, key: str, payload: bytes) -> None:
        """Zenoh thread: decode a tile sample and queue it (anything else is ignored)."""
        try:
            if key not in self._tile_keys:
                parsed = parse_key(key)
                if parsed.kind is not KeyKind.TILE:
                    return
                self._remember(key, parsed.fields)
            tile = decode_tile(payload)
        except (DecodeError, KeyExprError) as e:
            self.refused += 1
            log.warning("refused tile on %s: %s", key, e)
            return
        self._inbox.put(tile)

    def _remember(self, key: str, fields: dict) -> TileId:
        """Keep a parsed tile key's (level, tx, ty) for the next samples on it."""
        if len(self._tile_keys) >= _TILE_KEYS_MAX:
            self._tile_keys = {}
        tile = self._tile_keys[key] = (fields["level"], fields["tx"], fields["ty"])
        return tile

    def _tile_of(self, key: str) -> TileId | None:
        """protocol.keys.tile_of, each key parsed once."""
        tile = self._tile_keys.get(key)
        if tile is None:
            tile = tile_of(key)
            if tile is not None:
                self._remember(key, {"level": tile[0], "tx": tile[1], "ty": tile[2]})
        return tile

    def drain_channel(self, budget: int | None = None) -> None:
        """Move the channel's samples to the inbox, decoding only each tile's newest (one
        publisher, the center, so the last sample of a key is its newest version) and only
        in view; the newest of a tile out of view waits for `look_at`. budget: at most this
        many tiles are decoded (None: all); the channel keeps the rest."""
        if self._channel is None:
            return
        near: dict[str, object] = dict(self._came_into_view)
        self._came_into_view = []
        far, view = self._far, self._view
        while True:
            if budget is not None and len(near) >= budget:
                self.postponed += 1
                break
            sample = self._channel.try_recv()
            if sample is None:
                break
            key = str(sample.key_expr)
            tile = self._tile_of(key)
            if view is None or tile is None or tile in view:
                self.superseded += key in near
                near[key] = sample
            else:
                self.deferred += 1
                self.superseded += tile in far
                far[tile] = (key, sample)
        for key, sample in near.items():
            self.on_tile_sample(key, sample.payload.to_bytes())

    def look_at(self, pose, scan: Scan) -> None:
        """The robot's view from now on: the tiles within VIEW_MARGIN_TILES of the endpoints
        (up to VIEW_RANGE_M) of `scan` taken at `pose` (x [m], y [m], theta [rad]), on every
        level. Waiting
        samples of tiles that came into view are installed by the next apply_pending."""
        endpoints = scan_endpoints(scan, VIEW_RANGE_M)
        self._take_view(view_tiles(self.store.geometry, pose, endpoints, VIEW_MARGIN_TILES))

    def look_around(self, pose) -> None:
        """The view before a first scan: every tile within VIEW_RANGE_M (and
        VIEW_MARGIN_TILES) of the pose (x [m], y [m], theta [rad]), on every level. Why: a
        driver's robot has no scan before its stream starts, and its first look then
        subscribed ~50-100 tiles at the instant the fleet's first registrations were
        published; a first scan's view lies within this disc."""
        x, y = float(pose[0]), float(pose[1])
        self._take_view(frozenset(self.store.geometry.tiles_within(x, y, VIEW_RANGE_M,
                                                                   VIEW_MARGIN_TILES)))

    def _take_view(self, view: frozenset) -> None:
        if not view:
            return  # nothing hit: keep the last view
        self._view = view
        if self._on_view is not None:
            self._on_view(view)
        for tile in [t for t in self._far if t in view]:
            self._came_into_view.append(self._far.pop(tile))

    def prepare(self) -> None:
        """Create the view's tiles (empty: the same to the matcher as no tile) here and in
        the write-back's scratch map, pages touched, so the first scans do not pay for
        creating them (measured: a first registration into a new replica 1-2.6 ms against
        0.2 ms after; 12 agents starting together dropped their 4th-6th scans)."""
        if self._scratch is None:
            self._scratch = TileStore(self.store.geometry)
        for lv in range(self.store.geometry.levels):
            tiles = np.array([(tx, ty) for level, tx, ty in self._view or () if level == lv],
                             dtype=np.int64).reshape(-1, 2)
            for store in (self.store, self._scratch):
                grid = store.levels[lv]
                fresh = [s for s in grid.ensure(tiles[:, 0], tiles[:, 1]).tolist()
                         if not grid.versions[s]]
                grid.logodds[fresh] = 0.0

    def apply_pending(self, budget: int | None = None) -> int:
        """Install every queued tile that is newer than ours (of the channel's, at most
        `budget`; see drain_channel); returns how many were new."""
        self.drain_channel(budget)
        installed: dict[tuple[int, int, int], int] = {}  # tile -> its map_version
        while not self._inbox.empty():  # (no Empty raised and caught at every frame)
            try:
                tile = self._inbox.get_nowait()
            except queue.Empty:
                break
            self.received += 1
            try:
                if self._install(tile):
                    installed[(tile.level, tile.tx, tile.ty)] = tile.map_version
            except (MappingError, IndexError) as e:
                self.refused += 1
                log.warning("refused tile (%d, %d, %d): %s", tile.level, tile.tx, tile.ty, e)
        if installed:
            self.newest_map_version = max(self.newest_map_version, *installed.values())
        if installed and self._own:
            self._write_back(installed)
        return len(installed)

    def _install(self, tile: Tile) -> bool:
        """Install a tile newer than the center's last one: it replaces whatever the local
        registrations wrote there (the center's tile holds them once it has applied them).
        The store's version still only grows, so caches keyed on it see the change."""
        key = (tile.level, tile.tx, tile.ty)
        if tile.version <= self._center_versions.get(key, -1):
            return False
        self._put_local(key, tile.data, tile.version)
        self._center_versions[key] = tile.version
        return True

    def register(self, pose, scan, params, seq: int | None = None) -> None:
        """Write this robot's own registration into the replica at once (RegisterScan, as
        the center will): the robot keeps localizing against its newest scans before the
        center's tiles come back, and through a partition, when they do not come at all
        (measured: a robot partitioned for 60 s drifted off the map 4 s in without it).
        seq: its seq in this boot's stream, so that it is written back over center tiles
        that do not hold it yet (see the module docstring; None: never)."""
        register_scan(self.store, pose, scan, params)
        if seq is not None:
            if params is not self._register_params and self._register_params is not None:
                # the write-back replays with the newest params: reaches under others differ
                self._own = deque((replace(o, reaches=None) for o in self._own),
                                  maxlen=OWN_KEPT)
            self._register_params = params
            self._own.append(_Own(int(seq), tuple(pose), scan, time.monotonic(),
                                  reaches=reached_tiles(self.store)))

    def restart_in_frame(self, transform) -> None:
        """The robot was placed (an unknown start, center/joining.py): what it mapped in its
        own frame is cleared here (the shared map's tiles hold it, drawn in the shared
        frame; versions still grow, for the caches), and its own registrations are moved by
        transform (shared <- own, x [m], y [m], theta [rad]) for the write-back."""
        zeros = np.zeros((self.store.geometry.tile_size,) * 2, dtype=np.float32)
        for key in self.store.all_tiles():
            self._put_local(key, zeros)
        self._center_versions.clear()
        self._far.clear()
        self._came_into_view = []
        self._view = None
        self._scratch = None
        self._own = deque((replace(o, pose=compose(transform, o.pose), reaches=None)
                           for o in self._own), maxlen=OWN_KEPT)

    def on_ack(self, seq: int, map_version: int) -> None:
        """This boot's registrations up to seq were applied by the center's map version
        map_version (0, unknown: taken as held by every tile)."""
        for own in self._own:
            if own.seq > seq:
                break
            if own.applied_at is None:
                own.applied_at = int(map_version)
                self._applied_in_order &= own.applied_at >= self._applied_high
                self._applied_high = max(self._applied_high, own.applied_at)

    def _write_back(self, installed: dict[tuple[int, int, int], int]) -> None:
        """Re-register, into each just-installed tile only, the own registrations that tile
        does not hold. Their seqs and applied_at grow together, so a tile lacks a suffix of
        self._own: the registrations are replayed oldest first into a scratch map, each tile
        copied in just before the first one it lacks that can reach it, and the tiles copied
        back. A registration that reaches no tile copied in so far is not replayed (it would
        write none of them), nor is a tile copied that none of those it lacks can reach: it
        is exactly what the center sent (measured: most lacking tiles are other robots'
        changes where this robot's newest scans do not reach; docs/results.md)."""
        young = time.monotonic() - WRITE_BACK_AFTER_S
        if not self._lacks_old(installed, young):
            return
        own = list(self._own)
        applied_at = [o.applied_at if o.applied_at is not None else math.inf for o in own]
        starts: dict[int, list[tuple[int, int, int]]] = {}
        for key, map_version in installed.items():
            i = bisect.bisect_right(applied_at, map_version)  # the first one it lacks
            if i < len(own) and (own[i].at <= young or own[i].seq < EARLY_OWN):
                lacking = range(max(i, len(own) - WRITE_BACK_MAX), len(own))
                first = next((j for j in lacking if _reaches(own[j], key)), None)
                self.write_back_skipped += (first if first is not None else len(own)) \
                    - lacking.start
                if first is not None:
                    starts.setdefault(first, []).append(key)
        if not starts:
            return
        scratch = self._scratch
        if scratch is None or sum(g.n for g in scratch.levels) > _SCRATCH_MAX_TILES:
            scratch = self._scratch = TileStore(self.store.geometry)
        copied: list[tuple[int, int, int]] = []
        for i in range(min(starts), len(own)):
            for key in starts.get(i, ()):
                data, _ = self.store.tile(*key)
                old = scratch.tile(*key)
                scratch.put_tile(*key, data, (old[1] + 1) if old is not None else 1)
                copied.append(key)
            reached = sum(_reaches(own[i], key) for key in copied)
            self.written_back += reached
            self.write_back_skipped += len(copied) - reached
            if reached:
                register_scan(scratch, own[i].pose, own[i].scan, self._register_params)
        for key in copied:
            self._put_local(key, scratch.tile(*key)[0])

    def _lacks_old(self, installed: dict[tuple[int, int, int], int], young: float) -> bool:
        """False only if no installed tile (its map_version) lacks an own registration that
        _write_back would write back: with applied_at in order, every registration's seq at
        least EARLY_OWN and their times in order, a tile lacks one written by `young` [s,
        monotonic] iff its map_version is below the newest such one's applied_at.
        Why: most batches lack only registrations younger than that, and _write_back built
        its lists (every own registration's, a search per tile) for each of them."""
        own = self._own
        if not own or not self._applied_in_order or own[0].seq < EARLY_OWN:
            return bool(own)
        for o in reversed(own):
            if o.at <= young:
                bar = math.inf if o.applied_at is None else o.applied_at
                return any(map_version < bar for map_version in installed.values())
        return False

    def _put_local(self, key: tuple[int, int, int], data, version: int = 0) -> None:
        """Write a tile's data here under a version above both `version` and ours: the
        store's versions only grow, so caches keyed on them see the change."""
        self.store.overwrite_tile(*key, data, version)

    def counts(self) -> dict:
        """What came and what was done with it (agent summary)."""
        return {"received": self.received, "refused": self.refused,
                "superseded": self.superseded, "deferred": self.deferred,
                "postponed": self.postponed,
                "held": self.held, "written_back": self.written_back,
                "write_back_skipped": self.write_back_skipped,
                "own_kept": len(self._own)}

    @property
    def held(self) -> int:
        """Tiles whose newest sample waits out of view."""
        return len(self._far)

    def summary(self) -> dict:
        """Tile count and the sum of tile versions received from the center (what "the
        whole map" is compared by)."""
        return {"tiles": len(self._center_versions),
                "version_sum": int(sum(self._center_versions.values()))}


def _reaches(own: _Own, tile: tuple[int, int, int]) -> bool:
    """Whether replaying `own` can write into `tile` (unknown reaches: it can)."""
    return own.reaches is None or tile in own.reaches


def view_tiles(geometry, pose, endpoints: np.ndarray, margin: int) -> frozenset:
    """The tiles (level, tx, ty) of every level of `geometry` within `margin` tiles of the
    tiles holding the endpoints [n, 2] (metres, robot frame) seen from pose (x [m], y [m],
    theta [rad])."""
    if endpoints.shape[0] == 0:
        return frozenset()
    extents = np.array([geometry.tile_extent(lv) for lv in range(geometry.levels)])
    x, y, th = (float(v) for v in pose)
    found = _view_tiles_kernel(np.ascontiguousarray(endpoints, dtype=np.float64), x, y,
                               math.cos(th), math.sin(th), extents, int(margin))
    return frozenset(map(tuple, found.tolist()))


@njit(cache=True)
def _view_tiles_kernel(endpoints, x, y, c, s, extents, margin):
    """[k, 3] int64 (level, tx, ty), each once: per level, a raster of the tiles holding
    endpoints over their bounds, dilated by `margin`. Plain loops, no array min / max / sum /
    slice assignment: numba's library forms of those were half of this kernel's compile."""
    n = endpoints.shape[0]
    tx = np.empty(n, np.int64)
    ty = np.empty(n, np.int64)
    levels = extents.shape[0]
    rasters = []
    origins = np.empty((levels, 2), np.int64)
    total = 0
    for lv in range(levels):
        inv = 1.0 / extents[lv]
        x_lo, x_hi, y_lo, y_hi = 0, 0, 0, 0
        for k in range(n):
            ex, ey = endpoints[k, 0], endpoints[k, 1]
            tx[k] = int(math.floor((x + c * ex - s * ey) * inv))
            ty[k] = int(math.floor((y + s * ex + c * ey) * inv))
            if k == 0 or tx[k] < x_lo:
                x_lo = tx[k]
            if k == 0 or tx[k] > x_hi:
                x_hi = tx[k]
            if k == 0 or ty[k] < y_lo:
                y_lo = ty[k]
            if k == 0 or ty[k] > y_hi:
                y_hi = ty[k]
        x0, y0 = x_lo - margin, y_lo - margin
        w, h = x_hi + margin - x0 + 1, y_hi + margin - y0 + 1
        held = np.zeros((w, h), np.bool_)
        for k in range(n):
            held[tx[k] - x0, ty[k] - y0] = True
        near = np.zeros((w, h), np.bool_)
        for i in range(margin, w - margin):
            for j in range(margin, h - margin):
                if held[i, j]:
                    for a in range(i - margin, i + margin + 1):
                        for b in range(j - margin, j + margin + 1):
                            near[a, b] = True
        for i in range(w):
            for j in range(h):
                if near[i, j]:
                    total += 1
        rasters.append(near)
        origins[lv, 0], origins[lv, 1] = x0, y0
    out = np.empty((total, 3), np.int64)
    m = 0
    for lv in range(levels):
        near = rasters[lv]
        for i in range(near.shape[0]):
            for j in range(near.shape[1]):
                if near[i, j]:
                    out[m, 0], out[m, 1], out[m, 2] = lv, i + origins[lv, 0], j + origins[lv, 1]
                    m += 1
    return out
