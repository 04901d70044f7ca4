"""TileStore: the sparse, tiled, multi-resolution log-odds occupancy grid.

Every level is a pool of tile_size x tile_size tiles plus a small 2D index over the tile
bounding box (index[ty - ty0, tx - tx0] = slot in the pool, or -1 if the tile does not exist).
That keeps storage proportional to explored area while a numba kernel still reaches any cell
in O(1) (see `cell_logodds` / `cell_prob`). Geometry and axes: protocol.geometry.TileGeometry.

Two pools per level: `logodds` (what RegisterScan writes, what travels as a Tile) and
`prob` (occupancy probability, what the matchers read; RegisterScan refreshes it for the cells
it changes, `mark_touched` / `put_tile` for whole tiles, both through `sigmoid32`).
Unknown cells are log-odds 0, probability 0.5. Per slot: `versions` (bumped on change) and
`dirty` flags (read and cleared by `pop_dirty`); `layout` counts array reallocations so that
callers may cache the arrays between calls.

Rule for every writer: a change to a tile's `logodds` bumps its version (as RegisterScan,
`put_tile` and `mark_touched` do). Caches keyed on versions rely on it: RegisterScan's clamp
bits and gMapping's packed occupancy copy are re-read only for tiles whose version moved.
"""

from __future__ import annotations

import numpy as np

from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.kernel_cache import njit

from .errors import MappingError

_INDEX_MARGIN = 4  # tiles of slack added around the index bbox when it grows
# the largest tile index of a level (entries of its int32 bbox index: 256 MiB); a map that
# would need more is refused (MappingError), since a far-off pose must fail, not swap or die
MAX_INDEX_ENTRIES = 1 << 26
# up to this many tiles per `ensure` call are created in scalar steps (see _ensure_scalar)
_SCALAR_ENSURE = 64


class LevelGrid:
    """The tiles of one level. Arrays are public so kernels can take them directly."""

    def __init__(self, tile_size: int, cell_size: float, capacity: int = 64,
                 max_index_entries: int = MAX_INDEX_ENTRIES):
        self.tile_size = tile_size
        self.max_index_entries = max_index_entries
        self.cell_size = cell_size
        self.tx0 = 0
        self.ty0 = 0
        self.index = np.full((0, 0), -1, dtype=np.int32)
        self.logodds = np.zeros((capacity, tile_size, tile_size), dtype=np.float32)
        self.prob = np.full((capacity, tile_size, tile_size), 0.5, dtype=np.float32)
        self.versions = np.zeros(capacity, dtype=np.int64)
        self.coords = np.zeros((capacity, 2), dtype=np.int64)  # (tx, ty) of each slot
        self.dirty = np.zeros(capacity, dtype=np.uint8)  # 1: changed since the last pop_dirty
        self.n = 0
        # bumped whenever an array above is replaced (growth) or tx0/ty0 move, so callers
        # may cache the arrays between calls
        self.layout = 0

    # -- lookup ---------------------------------------------------------------------------
    def slot(self, tx: int, ty: int) -> int:
        """Slot of tile (tx, ty), or -1."""
        r, c = ty - self.ty0, tx - self.tx0
        if 0 <= r < self.index.shape[0] and 0 <= c < self.index.shape[1]:
            return int(self.index[r, c])
        return -1

    def tiles(self):
        """(tx, ty, slot) of every existing tile."""
        for s in range(self.n):
            yield int(self.coords[s, 0]), int(self.coords[s, 1]), s

    # -- growth ---------------------------------------------------------------------------
    def ensure(self, txs, tys) -> np.ndarray:
        """Create the tiles (txs[k], tys[k]) that do not exist yet; return their slots."""
        txs = np.asarray(txs, dtype=np.int64).ravel()
        tys = np.asarray(tys, dtype=np.int64).ravel()
        if txs.size == 0:
            return np.zeros(0, dtype=np.int64)
        self._grow_index(int(txs.min()), int(tys.min()), int(txs.max()), int(tys.max()))
        if txs.size <= _SCALAR_ENSURE:
            return self._ensure_scalar(txs.tolist(), tys.tolist())
        slots = self.index[tys - self.ty0, txs - self.tx0].astype(np.int64)
        missing = np.flatnonzero(slots < 0)
        if missing.size:
            # unique missing tiles, in first-seen order
            keys = np.stack([txs[missing], tys[missing]], axis=1)
            _, first = np.unique(keys, axis=0, return_index=True)
            for k in np.sort(first):
                self._create(int(keys[k, 0]), int(keys[k, 1]))
            slots = self.index[tys - self.ty0, txs - self.tx0].astype(np.int64)
        return slots

    def ensure_few(self, txs: list[int], tys: list[int]) -> None:
        """`ensure` for a short list of tiles as Python ints, slots not returned: what
        RegisterScan's allocation calls (a few tiles at a time, no array work at all)."""
        if txs:
            self._grow_index(min(txs), min(tys), max(txs), max(tys))
            self._ensure_scalar(txs, tys)

    def _ensure_scalar(self, txs: list, tys: list) -> np.ndarray:
        """`ensure`'s creation in scalar steps, the index already grown: the same tiles in
        the same first-seen order (RegisterScan asks for a few tiles at a time, where the
        array work, np.unique above all, cost ~0.3 ms a call: 4 % of an intel replay)."""
        slots = np.empty(len(txs), dtype=np.int64)
        index, tx0, ty0 = self.index, self.tx0, self.ty0
        for k, (tx, ty) in enumerate(zip(txs, tys, strict=True)):
            s = int(index[ty - ty0, tx - tx0])
            slots[k] = s if s >= 0 else self._create(tx, ty)
        return slots

    def ensure_one(self, tx: int, ty: int) -> int:
        """`ensure` for one tile, in scalar steps: a replica creates tiles one at a time as
        they arrive (measured: ~130 us a new tile through `ensure`'s array work)."""
        s = self.slot(tx, ty)
        if s >= 0:
            return s
        self._grow_index(tx, ty, tx, ty)
        return self._create(tx, ty)

    def _create(self, tx: int, ty: int) -> int:
        """A new slot for tile (tx, ty), indexed (the index must already cover it)."""
        s = self._new_slot(tx, ty)
        self.index[ty - self.ty0, tx - self.tx0] = s
        return s

    def index_shape_for(self, x0: int, y0: int, x1: int, y1: int) -> tuple[int, int] | None:
        """The (rows, cols) the index grows to so that it covers tiles x0..x1, y0..y1 (None:
        it covers them already). MappingError if that exceeds `max_index_entries`."""
        h, w = self.index.shape
        if h and w and x0 >= self.tx0 and y0 >= self.ty0 and \
                x1 < self.tx0 + w and y1 < self.ty0 + h:
            return None
        if h and w:
            x0, y0 = min(x0, self.tx0), min(y0, self.ty0)
            x1, y1 = max(x1, self.tx0 + w - 1), max(y1, self.ty0 + h - 1)
        m = _INDEX_MARGIN
        rows, cols = y1 - y0 + 1 + 2 * m, x1 - x0 + 1 + 2 * m
        if rows * cols > self.max_index_entries:
            raise MappingError(
                f"tile index: tiles x {x0}..{x1}, y {y0}..{y1} need {rows} x {cols} index "
                f"entries, more than {self.max_index_entries} (a pose or tile far off the map)")
        return rows, cols

    def _grow_index(self, x0: int, y0: int, x1: int, y1: int) -> None:
        shape = self.index_shape_for(x0, y0, x1, y1)
        if shape is None:
            return
        h, w = self.index.shape
        if h and w:
            x0, y0 = min(x0, self.tx0), min(y0, self.ty0)
        m = _INDEX_MARGIN
        nx0, ny0 = x0 - m, y0 - m
        try:
            new = np.full(shape, -1, dtype=np.int32)
        except MemoryError as e:
            raise MappingError(f"tile index: {shape[0]} x {shape[1]} entries cannot be "
                               "allocated") from e
        if h and w:
            new[self.ty0 - ny0:self.ty0 - ny0 + h, self.tx0 - nx0:self.tx0 - nx0 + w] = self.index
        self.index, self.tx0, self.ty0 = new, nx0, ny0
        self.layout += 1

    def _new_slot(self, tx: int, ty: int) -> int:
        if self.n == self.logodds.shape[0]:
            cap = max(64, 2 * self.n)
            try:  # all five first, then swap: a failure leaves the level as it was
                grown = [_grow(a, cap, fill) for a, fill in (
                    (self.logodds, 0.0), (self.prob, 0.5), (self.versions, 0),
                    (self.coords, 0), (self.dirty, 0))]
            except MemoryError as e:
                raise MappingError(f"tile pool: {cap} tiles cannot be allocated") from e
            self.logodds, self.prob, self.versions, self.coords, self.dirty = grown
            self.layout += 1
        s = self.n
        self.coords[s] = (tx, ty)
        self.n += 1
        return s

    def refresh_prob(self, slots) -> None:
        """Recompute the probability pool of the given slots from their log-odds."""
        slots = np.asarray(slots, dtype=np.int64).ravel()
        if slots.size:
            _refresh_prob(self.logodds, self.prob, slots)


def _grow(a: np.ndarray, cap: int, fill) -> np.ndarray:
    """a grown to cap rows, the new ones `fill` (each byte written once: np.full then a
    copy wrote the old rows twice, ~1/3 of a growth's time)."""
    new = np.empty((cap,) + a.shape[1:], dtype=a.dtype)
    new[: a.shape[0]] = a
    new[a.shape[0]:] = fill
    return new


class TileStore:
    """All levels of the map, their tile versions and the set of tiles changed since the
    last `pop_dirty`."""

    def __init__(self, geometry: TileGeometry | None = None):
        self.geometry = geometry or TileGeometry()
        g = self.geometry
        self.levels = [LevelGrid(g.tile_size, g.cell_size(lv)) for lv in range(g.levels)]
        self.map_version = 0
        # reusable buffers of kernels that write this store (e.g. RegisterScan's ScanRaster),
        # keyed by their owner module, so hot paths do not allocate per call
        self.scratch: dict = {}

    def level(self, lv: int) -> LevelGrid:
        return self.levels[lv]

    def mark_touched(self, lv: int, slots, refresh_prob: bool = True) -> None:
        """After a kernel wrote these slots of a level: bump their versions once, refresh
        their probability (skip with refresh_prob=False if the kernel kept `prob` current),
        remember them as dirty."""
        grid = self.levels[lv]
        slots = np.unique(np.asarray(slots, dtype=np.int64))
        if slots.size == 0:
            return
        if slots[0] < 0 or slots[-1] >= grid.n:
            raise MappingError(f"mark_touched: level {lv} slots outside [0, {grid.n})")
        grid.versions[slots] += 1
        grid.dirty[slots] = 1
        if refresh_prob:
            grid.refresh_prob(slots)
        self.map_version += 1

    def pop_dirty(self) -> list[tuple[int, int, int]]:
        """Tiles (level, tx, ty) changed since the last call, sorted; clears the set.
        Not safe against a concurrent writer: call it from the thread that writes the map."""
        out = []
        for lv, grid in enumerate(self.levels):
            slots = np.flatnonzero(grid.dirty[: grid.n])
            if slots.size:
                grid.dirty[slots] = 0
                out.extend((lv, int(grid.coords[s, 0]), int(grid.coords[s, 1])) for s in slots)
        out.sort()
        return out

    def tile(self, lv: int, tx: int, ty: int) -> tuple[np.ndarray, int] | None:
        """(log-odds copy, version) of a tile, or None if it does not exist."""
        grid = self.levels[lv]
        s = grid.slot(tx, ty)
        if s < 0:
            return None
        return grid.logodds[s].copy(), int(grid.versions[s])

    def tile_view(self, lv: int, tx: int, ty: int) -> tuple[np.ndarray, int] | None:
        """(log-odds view into the pool, version) of a tile, or None: no copy, so it is
        valid only until the map is next written (or its arrays grow); for a reader on the
        writing thread that is done with it before then (the center's tile encoding)."""
        grid = self.levels[lv]
        s = grid.slot(tx, ty)
        if s < 0:
            return None
        return grid.logodds[s], int(grid.versions[s])

    def put_tile(self, lv: int, tx: int, ty: int, data: np.ndarray, version: int) -> bool:
        """Install a received tile if it is newer than ours; True if it was applied."""
        grid = self.levels[lv]
        t = grid.tile_size
        if data.shape != (t, t):
            raise MappingError(f"tile ({lv},{tx},{ty}): shape {data.shape} != ({t},{t})")
        s = grid.slot(tx, ty)
        if s >= 0 and grid.versions[s] >= version:
            return False
        if s < 0:
            s = grid.ensure_one(tx, ty)
        grid.logodds[s] = data
        grid.versions[s] = version
        grid.refresh_prob([s])
        self.map_version += 1
        return True

    def overwrite_tile(self, lv: int, tx: int, ty: int, data: np.ndarray,
                       version: int) -> int:
        """Write a tile's data whatever ours holds, under a version above both `version`
        and ours (a new tile: `version`, at least 0); returns that version. The store's
        versions only grow, so caches keyed on them see the change. The same as
        put_tile(..., max(version, ours + 1)) in one slot lookup and one compiled call (a
        replica overwrites center tiles every frame)."""
        grid = self.levels[lv]
        t = grid.tile_size
        if data.shape != (t, t):
            raise MappingError(f"tile ({lv},{tx},{ty}): shape {data.shape} != ({t},{t})")
        s = grid.slot(tx, ty)
        ours = int(grid.versions[s]) if s >= 0 else -1
        version = max(version, ours + 1)
        if s < 0:
            s = grid.ensure_one(tx, ty)
        grid.logodds[s] = data
        grid.versions[s] = version
        _refresh_prob(grid.logodds, grid.prob, np.array((s,), dtype=np.int64))
        self.map_version += 1
        return version

    def all_tiles(self):
        """(level, tx, ty) of every existing tile, sorted."""
        return sorted((lv, tx, ty) for lv, g in enumerate(self.levels) for tx, ty, _ in g.tiles())

    def bounds(self, lv: int = 0) -> tuple[float, float, float, float] | None:
        """World bounding box (x0, y0, x1, y1) [m] of the existing tiles of a level."""
        grid = self.levels[lv]
        if grid.n == 0:
            return None
        c = grid.coords[: grid.n]
        e = self.geometry.tile_extent(lv)
        return (float(c[:, 0].min() * e), float(c[:, 1].min() * e),
                float((c[:, 0].max() + 1) * e), float((c[:, 1].max() + 1) * e))

    def dense(self, lv: int = 0, bounds=None) -> tuple[np.ndarray, tuple[float, float]]:
        """A dense log-odds window of a level: (array[rows=y, cols=x], (x0, y0) of its
        lower-left corner [m]). Row 0 is the lowest y. `bounds` (x0, y0, x1, y1) [m] is
        snapped outward to cells; default: all existing tiles."""
        g = self.geometry
        grid = self.levels[lv]
        bounds = bounds if bounds is not None else self.bounds(lv)
        if bounds is None:
            return np.zeros((0, 0), dtype=np.float32), (0.0, 0.0)
        i0, j0 = (int(v) for v in g.world_to_cell(lv, bounds[0] + 1e-9, bounds[1] + 1e-9))
        i1, j1 = (int(v) for v in g.world_to_cell(lv, bounds[2] - 1e-9, bounds[3] - 1e-9))
        out = np.zeros((max(j1 - j0 + 1, 0), max(i1 - i0 + 1, 0)), dtype=np.float32)
        _fill_dense(grid.index, grid.tx0, grid.ty0, grid.logodds, grid.tile_size, i0, j0, out)
        c = grid.cell_size
        return out, (i0 * c, j0 * c)


def logodds_to_prob(logodds: np.ndarray) -> np.ndarray:
    """Log-odds -> occupancy probability in [0, 1] (float32)."""
    return (1.0 / (1.0 + np.exp(-np.asarray(logodds, dtype=np.float32)))).astype(np.float32)


def to_occupancy_int8(logodds: np.ndarray, known_eps: float = 1e-6) -> np.ndarray:
    """nav_msgs/OccupancyGrid convention: -1 unknown, else round(100 * p) in 0..100."""
    lo = np.asarray(logodds, dtype=np.float32)
    out = np.rint(100.0 * logodds_to_prob(lo)).astype(np.int8)
    out[np.abs(lo) <= known_eps] = -1
    return out


@njit(cache=True, inline="always")
def cell_logodds(index, tx0, ty0, pool, tile_size, i, j):
    """Log-odds of global cell (i, j) of a level; 0.0 (unknown) where no tile exists."""
    tx = i // tile_size
    ty = j // tile_size
    r = ty - ty0
    c = tx - tx0
    if r < 0 or c < 0 or r >= index.shape[0] or c >= index.shape[1]:
        return 0.0
    s = index[r, c]
    if s < 0:
        return 0.0
    return pool[s, j - ty * tile_size, i - tx * tile_size]


@njit(cache=True, inline="always")
def cell_prob(index, tx0, ty0, prob, tile_size, i, j):
    """Occupancy probability of global cell (i, j) of a level; 0.5 where no tile exists."""
    tx = i // tile_size
    ty = j // tile_size
    r = ty - ty0
    c = tx - tx0
    if r < 0 or c < 0 or r >= index.shape[0] or c >= index.shape[1]:
        return 0.5
    s = index[r, c]
    if s < 0:
        return 0.5
    return prob[s, j - ty * tile_size, i - tx * tile_size]


# no NRT refcounting in these loops (nothing allocates; the row views would cost atomics)
@njit(cache=True, error_model="numpy", _nrt=False)
def _fill_dense(index, tx0, ty0, pool, tile_size, i0, j0, out):
    # tile by tile: one index lookup per tile, then row copies (out is zero-filled already)
    h, w = out.shape
    if h == 0 or w == 0:
        return
    t = tile_size
    for ty in range(j0 // t, (j0 + h - 1) // t + 1):
        r = ty - ty0
        if r < 0 or r >= index.shape[0]:
            continue
        ra = max(j0, ty * t)
        rb = min(j0 + h, (ty + 1) * t)
        for tx in range(i0 // t, (i0 + w - 1) // t + 1):
            c = tx - tx0
            if c < 0 or c >= index.shape[1]:
                continue
            s = index[r, c]
            if s < 0:
                continue
            ca = max(i0, tx * t)
            cb = min(i0 + w, (tx + 1) * t)
            for j in range(ra, rb):
                src = pool[s, j - ty * t]
                dst = out[j - j0]
                for i in range(ca, cb):
                    dst[i - i0] = src[i - tx * t]


@njit(cache=True, inline="always", error_model="numpy")
def sigmoid32(x):
    """Log-odds -> probability (float32), in plain arithmetic so that loops over it vectorize
    (numba's exp does not). exp(-x) = exp(-x/16)**16 with a degree-9 Taylor polynomial; x is
    clamped to [-17, 17], beyond which float32 p is 0/1 to 4e-8. |error| < 5e-7 vs exact."""
    u = np.float32(-0.0625) * min(max(np.float32(x), np.float32(-17.0)), np.float32(17.0))
    e = np.float32(1.0 / 362880.0)
    e = np.float32(1.0 / 40320.0) + u * e
    e = np.float32(1.0 / 5040.0) + u * e
    e = np.float32(1.0 / 720.0) + u * e
    e = np.float32(1.0 / 120.0) + u * e
    e = np.float32(1.0 / 24.0) + u * e
    e = np.float32(1.0 / 6.0) + u * e
    e = np.float32(0.5) + u * e
    e = np.float32(1.0) + u * e
    e = np.float32(1.0) + u * e
    e = e * e
    e = e * e
    e = e * e
    e = e * e
    return np.float32(1.0) / (np.float32(1.0) + e)


@njit(cache=True, error_model="numpy", _nrt=False)
def _refresh_prob(logodds, prob, slots):
    t0, t1 = logodds.shape[1], logodds.shape[2]
    for k in range(slots.shape[0]):
        s = slots[k]
        for r in range(t0):
            lo = logodds[s, r]
            pr = prob[s, r]
            for c in range(t1):
                pr[c] = sigmoid32(lo[c])
