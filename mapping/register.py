"""RegisterScan (paper Eq. 2, first factor): write one laser scan at a known pose into every
level of a TileStore as clamped log-odds updates.

What a scan does to a level (the hector rule: each cell updated at most once per scan):
- a hit (range_min <= r < range_max and r < usable_range) puts `logodds_occupied` on the cell
  that holds its end point;
- cells the beams saw through get `logodds_free` once, however many beams crossed them;
- a cell that is both gets only the occupied update ("occupied wins", as hector's
  updateSetOccupied undoes the free mark of the same scan);
- a no-hit beam (r >= range_max, or r >= usable_range) clears free space up to
  min(r, range_max, max_range_clear); an invalid beam (r < range_min, NaN) does nothing;
  the end cell of a beam is never marked free (the traversed cells are the ones before it);
- values are clamped to [logodds_min, logodds_max]; `prob` is refreshed for the changed
  cells; a tile whose values changed bumps its version once and goes into the dirty set
  (a tile the scan reached whose cells all sat at their clamp is left alone: nothing to
  publish).

How, chosen by measurement. Per scan, at the finest level only, the update is rasterised into
a byte mask over the scan's bounding box (0 none, 1 free, 2 occupied), then applied to the
tiles in one pass per level:
1. Free space is the visibility polygon. Adjacent beams k, k+1 bound a free triangle
   (sensor, e_k, e_k+1) if their end points lie within `fill_gap` (default 0.1 m) of each
   other; otherwise (depth discontinuities, grazing walls) the triangle is cut where the two
   rays are fill_gap apart, at most at the shorter range, and the rest of the longer beam is
   traced with Bresenham, as hector would. The union of the triangles is filled in one
   scan-line pass (non-zero winding, cell centres inside): the cost is area + perimeter, not
   beams x range, and every near-field cell, crossed by hundreds of beams, is written once.
   It also fills the gaps between diverging beams on far walls. fill_gap = 0 gives the plain
   per-beam trace. Map quality at the true poses of the office_maze recording (3 robots,
   120 s, gated 0.1 m / 0.05 rad): avg grid distance truth->map 0.0015 m with fill_gap 0.1 vs
   0.0036 m per-beam; map->truth 0.0244 vs 0.0242 m; coverage 0.918 vs 0.918.
2. Hit end cells are set to 2 (occupied wins by construction).
3. Coarse level l comes from the fine mask by 2x2 max-pooling: a coarse cell is occupied if
   any of its fine cells is, else free if any is. Hector traces each level on its own; the
   coarse end cell of a beam is exactly the parent of its fine end cell, so the occupied sets
   are identical, and the free sets agree up to the sub-cell differences of tracing at two
   resolutions: each level stays a consistent map at its own resolution (tested: coarse
   occupied = parents of fine occupied; coarse free = parents of fine free minus those).
4. The scan's bbox is aligned in x to the tiles of the coarsest level, so at every level a
   mask row is a whole number of tile rows. A tile is a candidate where a row's written
   extent overlaps it; only a candidate that does not exist has its mask cells read (an
   extent may span an all-zero tile, which is not allocated). Missing tiles are found before
   anything is written; only then does Python allocate them (`LevelGrid.ensure`) and the
   apply pass runs again. The apply pass walks each level's mask row by row, one whole tile
   row (tile_size cells) at a time: skipped when no value would change (all 0, or all at the
   clamp); else written branch-free (add, clamp, `prob` through `sigmoid32`, an exp in plain
   arithmetic), and its tile is marked changed.
Vectorising, measured: every inner loop runs over slices indexed by the loop counter. With
`base + q` indexing numba keeps its negative-index wraparound and LLVM does not vectorise
(the tile-row check was ~1.7 ns/cell instead of ~0.2); whole tile rows rather than ragged
runs avoid the scalar remainder loop (a 39-cell run cost about as much as two 64-cell rows).
The 2x2 pooling reads bytes at stride 2 (max over uint16 pairs is widened to int64: 3x
slower). Kernels run without NRT reference counting: the atomic incref/decref numba puts on
every array handed to a helper cost ~20x the scan-line work. All scratch lives in a
ScanRaster in `store.scratch` (grown on demand, cleared only where written): no allocation
per call, and one numba call per scan (`register_scans`: one per batch). Results are
bit-identical (log-odds, prob, versions, tiles, dirty set) to the earlier version of this
module on the office_maze recording.

Measured with bench/register.py (office_maze recording, 3000 scans spread over the run, 541
beams / 270 deg, 3 levels, median range 3.0 m but 10 % of beams beyond 10 m, so ~41,000 /
12,400 / 3,500 cells updated per scan at levels 0 / 1 / 2; CPU time, machine shared with
other jobs, so +-15 %):
- register_scan into an allocated map: 5,400 scans/s (185 us/scan, ~3 ns per updated cell);
  register_scans 6,100 scans/s (165 us/scan); into a fresh map (allocating the tiles)
  ~4,400 scans/s; the earlier version in the same conditions: 2,500 / 2,400 / 1,900;
- the naive baseline (per-level Bresenham per beam, no dedupe, no prob refresh) in the same
  runs: ~770 scans/s, i.e. 7x slower than register_scan.
Where the time goes (register_scans, warm map, by cutting the kernel short): free-space fill
~55 us (polygon edges + row fill ~35, Bresenham of the long beams ~11, per-beam set-up ~8),
occupied cells + pooling ~10 us, tile plan ~10 us, apply ~80 us, of which ~35 us is the
writes of the ~17 % of tile rows that change and the rest the checks of the others: about
5x what the same loops cost on cache-resident data (one scan registered over and over: apply
14 us, 64 us/scan in all), so the apply is bound by the pools (4 MB at level 0) not
fitting in L2 next to the other jobs. Tried without gain: a 1-byte-per-cell shadow of "would
a free / occupied update be a no-op" so the check reads 1 byte instead of 4 (no measurable
change: the misses are not the log-odds reads alone); tile-major instead of row-major apply
order; a separately compiled write loop. Python + numba dispatch is ~7 us per call (41
array arguments), ~20 us with the per-scan set-up: use register_scans where scans queue up.
The 20,000 scans/s target (50 us/scan) assumed ~4 m ranges; on this recording it would mean
< 1 ns per updated cell including the prob refresh and the cache misses of a map larger than
L2; this is short of it by ~3x.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from protocol.messages import Scan

from .config import RegisterConfig
from .errors import MappingError
from .grid import LevelGrid, TileStore, sigmoid32

DEFAULT_FILL_GAP = 0.1  # [m] adjacent beam end points closer than this bound a free triangle
DEFAULT_PARAMS = RegisterConfig()

# status codes of the raster kernel
_OK = 0
_MISSING_TILES = 1
_GROW = 2

# info[] slots written by the kernels
_I_I0, _I_J0, _I_W, _I_H, _I_NCROSS, _I_NMISS, _I_NEED_MASK = range(7)
_I_NEED_CROSS = 16
_I_COUNT = 7  # set to 1 to have the kernels count the cells changed (statistics)
_I_TOUCHED = 8  # 8 + level: cells changed at that level in the last scan (if counted)
_INFO_SIZE = 24
# numba options of every kernel here: no ZeroDivisionError checks (they block vectorising),
# and no reference counting (nothing here allocates; NRT's atomic incref/decref of every array
# passed to an inlined helper cost ~10x the work of the scan-line loop)
_KERNEL = dict(cache=True, error_model="numpy", _nrt=False)
_EMPTY = np.iinfo(np.int64).max // 4  # extents[row, 0] of a row nothing was written to


class ScanRaster:
    """Reusable scratch of RegisterScan for one store geometry: the per-level update masks,
    their row extents, polygon vertices and crossings, per-tile plan, and the cached beam
    directions of the last scan layout. Not thread-safe: one per writer."""

    def __init__(self, n_levels: int, tile_size: int, mask_cells: int = 1 << 16,
                 rows: int = 512, crossings: int = 8192, tiles: int = 256):
        self.n_levels = n_levels
        self.tile_size = tile_size
        self.info = np.zeros(_INFO_SIZE, dtype=np.int64)
        self._beams_key = None
        self.cos_a = np.zeros(0)
        self.sin_a = np.zeros(0)
        self._params_key = None
        self.params = np.zeros(7)
        self.missing = np.zeros((64, 3), dtype=np.int64)
        self._alloc(mask_cells, rows, crossings, tiles)
        self.ex = self.ey = self.lens = self.cuts = self.inv_chord = np.zeros(0)
        self.layout_key = None
        self.level_arrays = None
        self.closed = False
        self._scan_args = None

    def _alloc(self, mask_cells: int, rows: int, crossings: int, tiles: int) -> None:
        L = self.n_levels
        # level l mask is (h >> l) x (w >> l) of the fine bbox: a quarter of the one below
        self.masks = tuple(np.zeros(max(mask_cells >> (2 * lv), 16) & ~1, dtype=np.uint8)
                           for lv in range(L))
        # [row, 0] first written column, [row, 1] last (empty: first > last)
        self.extents = tuple(_empty_extents(max(rows >> lv, 4)) for lv in range(L))
        self.row_start = np.zeros(rows + 2, dtype=np.int64)  # crossings per row (CSR)
        self.cross_x = np.zeros(crossings, dtype=np.float64)
        self.cross_dir = np.zeros(crossings, dtype=np.int8)
        self.tile_slots = np.zeros((L, tiles), dtype=np.int64)
        self.tile_changed = np.zeros((L, tiles), dtype=np.uint8)
        self.tile_dims = np.zeros((L, 4), dtype=np.int64)  # tx_first, ty_first, ntx, nty
        self._scan_args = None

    def scan_args(self) -> tuple:
        """The scratch arrays in the order of _raster_scan's parameters."""
        if self._scan_args is None:
            self._scan_args = (self.cos_a, self.sin_a, self.inv_chord, self.ex, self.ey,
                               self.lens, self.cuts, self.row_start, self.cross_x,
                               self.cross_dir, self.masks, self.extents,
                               self.tile_slots, self.tile_changed, self.tile_dims,
                               self.missing, self.info)
        return self._scan_args

    def plan_args(self) -> tuple:
        """The scratch arrays in the order of _plan_apply's first parameters."""
        return (self.masks, self.extents, self.tile_slots, self.tile_changed, self.tile_dims,
                self.missing, self.info)

    def grow(self) -> None:
        """Enlarge the buffers the last kernel call found too small (info[_I_NEED_*])."""
        need_mask = int(self.info[_I_NEED_MASK])
        need_cross = int(self.info[_I_NEED_CROSS])
        h = int(self.info[_I_H])
        mask_cells = max(self.masks[0].size, 2 * need_mask)
        rows = max(self.row_start.size - 2, 2 * h)
        cross = max(self.cross_x.size, 2 * need_cross)
        t = self.tile_size
        tiles = max(self.tile_slots.shape[1],
                    4 * ((int(self.info[_I_W]) // t + 2) * (h // t + 2)))
        self._alloc(mask_cells, rows, cross, tiles)

    def count_cells(self, on: bool = True) -> None:
        """Have the kernels count the cells each scan changes (statistics; costs a little)."""
        self.info[_I_COUNT] = int(on)

    def cells_changed(self) -> np.ndarray:
        """Cells changed by the last scan, per level (only while count_cells is on)."""
        return self.info[_I_TOUCHED:_I_TOUCHED + self.n_levels].copy()

    def beams(self, scan: Scan) -> None:
        """Cache cos/sin of the beam angles (sensor frame) for this scan layout."""
        n = int(scan.ranges.shape[0])
        key = (n, float(scan.angle_min), float(scan.angle_increment))
        if key != self._beams_key:
            a = key[1] + key[2] * np.arange(n, dtype=np.float64)
            self.cos_a, self.sin_a = np.cos(a), np.sin(a)
            self.ex = np.zeros(n)  # end points of the scan being registered [cells]
            self.ey = np.zeros(n)
            self.lens = np.zeros(n)  # beam lengths [cells]
            self.cuts = np.zeros(n)  # reach of the triangle of pair (k, k+1) [cells]
            # 1 / |d_k+1 - d_k| (unit beam directions): range per unit of gap between rays
            chord = np.hypot(np.roll(self.cos_a, -1) - self.cos_a,
                             np.roll(self.sin_a, -1) - self.sin_a)
            self.inv_chord = np.where(chord > 1e-12, 1.0 / np.maximum(chord, 1e-12), 0.0)
            self._beams_key = key
            self._scan_args = None
            self.closed = n * abs(key[2]) >= 2.0 * math.pi - 0.5 * abs(key[2])

    def set_params(self, params: RegisterConfig, fill_gap: float) -> None:
        key = (params, fill_gap)
        if key != self._params_key:
            if not params.logodds_min <= 0.0 <= params.logodds_max:
                raise MappingError("register: need logodds_min <= 0 <= logodds_max, got "
                                   f"[{params.logodds_min}, {params.logodds_max}]")
            self.params = np.array([params.logodds_free, params.logodds_occupied,
                                    params.logodds_min, params.logodds_max,
                                    params.max_range_clear, params.usable_range, fill_gap],
                                   dtype=np.float64)
            self._params_key = key


def _empty_extents(rows: int) -> np.ndarray:
    e = np.empty((rows, 2), dtype=np.int64)
    e[:, 0] = _EMPTY
    e[:, 1] = -1
    return e


def scan_raster(store: TileStore) -> ScanRaster:
    """The store's RegisterScan scratch (created on first use)."""
    r = store.scratch.get("register")
    if r is None:
        g = store.geometry
        r = store.scratch["register"] = ScanRaster(g.levels, g.tile_size)
    return r


def register_scan(store: TileStore, pose, scan: Scan,
                  params: RegisterConfig = DEFAULT_PARAMS,
                  fill_gap: float | None = None) -> None:
    """Write `scan` taken at `pose` (x [m], y [m], theta [rad], map frame) into every level of
    `store` (see the module docstring for the update rule). `fill_gap` [m]: adjacent beam end
    points closer than this bound a free triangle; 0 traces every beam on its own (plain
    hector); None: `params.fill_gap` if the config has it, else DEFAULT_FILL_GAP."""
    raster = scan_raster(store)
    raster.beams(scan)
    raster.set_params(params, _fill_gap(params, fill_gap))
    x, y, th = (float(v) for v in pose)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        raise MappingError(f"register_scan: pose {pose!r} is not finite")
    ranges = scan.ranges
    if ranges.dtype != np.float32 or not ranges.flags.c_contiguous or ranges.ndim != 1:
        ranges = np.ascontiguousarray(ranges, dtype=np.float32).ravel()
    _register_one(store, raster, x, y, th, ranges, float(scan.range_min),
                  float(scan.range_max))
    store.map_version += 1


def register_scans(store: TileStore, poses, scans, params: RegisterConfig = DEFAULT_PARAMS,
                   fill_gap: float | None = None) -> None:
    """register_scan for each (poses[k], scans[k]) in order; poses [n, 3]. Scans that share
    one beam layout go through one numba call."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(scans) != poses.shape[0]:
        raise MappingError(f"register_scans: {poses.shape[0]} poses for {len(scans)} scans")
    if not np.all(np.isfinite(poses)):
        raise MappingError("register_scans: poses contain NaN/inf")
    raster = scan_raster(store)
    raster.set_params(params, _fill_gap(params, fill_gap))
    k = 0
    while k < len(scans):
        s0 = scans[k]
        # run of scans with the same layout
        e = k + 1
        while e < len(scans) and _same_layout(scans[e], s0):
            e += 1
        raster.beams(s0)
        ranges = np.ascontiguousarray(np.stack([s.ranges for s in scans[k:e]]),
                                      dtype=np.float32)
        _register_batch(store, raster, poses[k:e], ranges, float(s0.range_min),
                        float(s0.range_max))
        store.map_version += e - k
        k = e


def _fill_gap(params: RegisterConfig, fill_gap: float | None) -> float:
    if fill_gap is None:
        fill_gap = getattr(params, "fill_gap", DEFAULT_FILL_GAP)
    fill_gap = float(fill_gap)
    if not (math.isfinite(fill_gap) and fill_gap >= 0.0):
        raise MappingError(f"register: fill_gap {fill_gap!r} must be a finite value >= 0 [m]")
    return fill_gap


def _same_layout(a: Scan, b: Scan) -> bool:
    return (a.ranges.shape == b.ranges.shape and a.angle_min == b.angle_min
            and a.angle_increment == b.angle_increment and a.range_min == b.range_min
            and a.range_max == b.range_max)


def _level_arrays(raster: ScanRaster, levels: list[LevelGrid]):
    """The store's arrays as kernel arguments, cached until a level reallocates."""
    key = [g.layout for g in levels]
    if key != raster.layout_key:
        raster.level_arrays = (
            tuple(g.index for g in levels),
            np.array([(g.tx0, g.ty0) for g in levels], dtype=np.int64).reshape(-1, 2),
            tuple(g.logodds for g in levels), tuple(g.prob for g in levels),
            tuple(g.versions for g in levels), tuple(g.dirty for g in levels))
        raster.layout_key = key
    return raster.level_arrays


def _register_one(store, raster, x, y, th, ranges, range_min, range_max) -> None:
    c0 = store.geometry.resolution
    while True:
        status = _raster_scan(x, y, th, ranges, range_min, range_max, c0, raster.closed,
                              raster.params, *raster.scan_args(),
                              *_level_arrays(raster, store.levels))
        if status != _GROW:
            break
        raster.grow()
    while status == _MISSING_TILES:
        _allocate_missing(store, raster)
        status = _plan_apply(*raster.plan_args(), raster.params,
                             *_level_arrays(raster, store.levels))


def _register_batch(store, raster, poses, ranges, range_min, range_max) -> None:
    c0 = store.geometry.resolution
    k = 0
    while k < poses.shape[0]:
        k, status = _raster_batch(poses, ranges, k, range_min, range_max, c0, raster.closed,
                                  raster.params, *raster.scan_args(),
                                  *_level_arrays(raster, store.levels))
        if status == _GROW:
            raster.grow()
            continue  # scan k again: nothing of it was written
        while status == _MISSING_TILES:
            _allocate_missing(store, raster)
            status = _plan_apply(*raster.plan_args(), raster.params,
                                 *_level_arrays(raster, store.levels))
        k += 1


def _allocate_missing(store: TileStore, raster: ScanRaster) -> None:
    m = raster.missing[: int(raster.info[_I_NMISS])]
    if int(raster.info[_I_NMISS]) > raster.missing.shape[0]:
        # more than the buffer holds: grow it; the plan pass will report the rest next time
        raster.missing = np.zeros((2 * int(raster.info[_I_NMISS]), 3), dtype=np.int64)
        raster._scan_args = None
    for lv in range(store.geometry.levels):
        sel = m[m[:, 0] == lv]
        if sel.shape[0]:
            store.levels[lv].ensure(sel[:, 1], sel[:, 2])


# --------------------------------------------------------------------------------------------
# kernels (all lengths in fine-level cells; mask coordinates relative to the bbox)

@njit(**_KERNEL)
def _raster_batch(poses, ranges, k0, range_min, range_max, c0, closed, params, cos_a, sin_a,
                  inv_chord, ex, ey, lens, cuts, row_start, cross_x, cross_dir, masks,
                  extents, tile_slots, tile_changed, tile_dims, missing, info, indices,
                  origins, logodds, probs, versions, dirty):
    """_raster_scan for scans k0.. in turn; stops at the first that is not _OK and returns
    (its index, its status), else (n, _OK)."""
    for k in range(k0, poses.shape[0]):
        status = _raster_scan(poses[k, 0], poses[k, 1], poses[k, 2], ranges[k], range_min,
                              range_max, c0, closed, params, cos_a, sin_a, inv_chord, ex, ey,
                              lens, cuts, row_start, cross_x, cross_dir, masks,
                              extents, tile_slots, tile_changed, tile_dims, missing, info,
                              indices, origins, logodds, probs, versions, dirty)
        if status != _OK:
            return k, status
    return poses.shape[0], _OK


@njit(**_KERNEL)
def _raster_scan(x, y, th, ranges, range_min, range_max, c0, closed, params, cos_a, sin_a,
                 inv_chord, ex, ey, lens, cuts, row_start, cross_x, cross_dir, masks,
                 extents, tile_slots, tile_changed, tile_dims, missing, info, indices, origins,
                 logodds, probs, versions, dirty):
    """Rasterise one scan into the fine mask, pool the coarse masks, then plan + apply.
    Returns _OK, _MISSING_TILES (masks kept for _plan_apply) or _GROW (nothing written)."""
    n_levels = len(masks)
    max_range_clear = params[4]
    usable = params[5]
    fill_gap = params[6] / c0
    n = ranges.shape[0]
    ct = math.cos(th)
    st = math.sin(th)
    sx = x / c0  # sensor, in fine cells: cell (i, j) spans [i, i+1) x [j, j+1)
    sy = y / c0
    bx0 = math.floor(sx)
    bx1 = bx0
    by0 = math.floor(sy)
    by1 = by0
    for k in range(n):
        r = ranges[k]
        length = 0.0
        if r >= range_min:  # False for NaN: an invalid beam stays at the sensor
            if r < range_max and r < usable:
                length = r
            else:
                length = min(min(r, range_max), max_range_clear)
        length = length / c0
        lens[k] = length
        ex[k] = sx + length * (ct * cos_a[k] - st * sin_a[k])
        ey[k] = sy + length * (st * cos_a[k] + ct * sin_a[k])
        fx = math.floor(ex[k])
        fy = math.floor(ey[k])
        bx0 = min(bx0, fx)
        bx1 = max(bx1, fx)
        by0 = min(by0, fy)
        by1 = max(by1, fy)
    # bbox with a one-cell margin, aligned to the coarsest level so pooling meets its grid;
    # in x to the tiles of the coarsest level, so that at every level a mask row is a whole
    # number of tile rows and the apply pass works on whole tile rows (fixed-length loops
    # vectorise; a ragged run is mostly scalar remainder: ~2x the cost of a whole row)
    t = logodds[0].shape[1]
    a = 1 << (n_levels - 1)
    ax = t << (n_levels - 1)
    i0 = ((bx0 - 1) // ax) * ax
    j0 = ((by0 - 1) // a) * a
    w = ((bx1 + 2 - i0 + ax - 1) // ax) * ax
    h = ((by1 + 2 - j0 + a - 1) // a) * a
    info[_I_I0] = i0
    info[_I_J0] = j0
    info[_I_W] = w
    info[_I_H] = h
    info[_I_NEED_MASK] = w * h
    info[_I_NEED_CROSS] = 0
    if w * h > masks[0].shape[0] or h + 2 > row_start.shape[0] or h > extents[0].shape[0]:
        return _GROW
    for lv in range(n_levels):
        li0 = i0 >> lv
        lj0 = j0 >> lv
        ntx = (li0 + (w >> lv) - 1) // t - li0 // t + 1
        nty = (lj0 + (h >> lv) - 1) // t - lj0 // t + 1
        if ntx * nty > tile_slots.shape[1]:
            return _GROW
    # from here on ex/ey are relative to the bbox
    for k in range(n):
        ex[k] -= i0
        ey[k] -= j0
    rsx = sx - i0
    rsy = sy - j0
    status = _fill_free(n, closed, rsx, rsy, ex, ey, lens, cuts, inv_chord, fill_gap,
                        row_start, cross_x, cross_dir, masks[0], extents[0], w, h, info)
    if status != _OK:
        return status
    # occupied end cells of hits (written after the free cells: occupied wins)
    m0 = masks[0]
    e0 = extents[0]
    for k in range(n):
        r = ranges[k]
        if r >= range_min and r < range_max and r < usable:
            ci = math.floor(ex[k])
            cj = math.floor(ey[k])
            m0[cj * w + ci] = 2
            e0[cj, 0] = min(e0[cj, 0], ci)
            e0[cj, 1] = max(e0[cj, 1], ci)
    for lv in range(1, n_levels):
        _pool(masks[lv - 1], extents[lv - 1], w >> (lv - 1), h >> (lv - 1),
              masks[lv], extents[lv])
    return _plan_apply(masks, extents, tile_slots, tile_changed, tile_dims, missing, info,
                       params, indices, origins, logodds, probs, versions, dirty)


@njit(**_KERNEL)
def _fill_free(n, closed, sx, sy, ex, ey, lens, cuts, inv_chord, fill_gap, row_start, cross_x,
               cross_dir, mask, ext, w, h, info):
    """Mark free cells (1) in the fine mask: the scan-line fill (non-zero winding, cell
    centres) of the union of the beam-pair triangles, then Bresenham traces of the beam parts
    no triangle covers. The polygon is s, a_0, b_1, a_1, ..., b_n-1 (open scans) or
    a_0, b_1, ..., a_n-1, b_0 (a full turn): a_k / b_k are beam k's vertices of the triangles
    of pairs (k, k+1) / (k-1, k); the fan of those triangles from s is the polygon."""
    n_pairs = n if closed else n - 1
    use_triangles = n_pairs > 0 and fill_gap > 0.0
    g2 = fill_gap * fill_gap
    # cuts[k]: how far [cells] the triangle of pair (k, k+1) reaches: both whole beams if
    # their end points are within fill_gap, else where the two rays are still within
    # fill_gap of each other, at most the shorter beam
    for k in range(n_pairs if use_triangles else 0):
        k1 = k + 1 if k + 1 < n else 0
        dx = ex[k] - ex[k1]
        dy = ey[k] - ey[k1]
        if dx * dx + dy * dy <= g2:
            cuts[k] = max(lens[k], lens[k1])
        else:
            cuts[k] = min(min(lens[k], lens[k1]), fill_gap * inv_chord[k])
    if use_triangles:
        for r in range(h + 1):
            row_start[r] = 0
        total = 0
        for pass_ in range(2):  # 0: count crossings per row, 1: store them (CSR by row)
            if pass_ == 1:
                acc = 0
                for r in range(h):
                    c = row_start[r]
                    row_start[r] = acc
                    acc += c
                total = acc
                info[_I_NCROSS] = total
                if total > cross_x.shape[0]:
                    info[_I_NEED_CROSS] = total
                    return _GROW
            if closed:
                px, py = _vertex(0, cuts[n - 1], sx, sy, ex, ey, lens)
            else:
                px, py = sx, sy
            for k in range(n):
                if k > 0 or closed:  # b_k
                    qx, qy = _vertex(k, cuts[k - 1 if k > 0 else n - 1], sx, sy, ex, ey, lens)
                    _edge(px, py, qx, qy, pass_, row_start, cross_x, cross_dir, h)
                    px, py = qx, qy
                if k < n_pairs:  # a_k
                    qx, qy = _vertex(k, cuts[k], sx, sy, ex, ey, lens)
                    _edge(px, py, qx, qy, pass_, row_start, cross_x, cross_dir, h)
                    px, py = qx, qy
            if closed:
                qx, qy = _vertex(0, cuts[n - 1], sx, sy, ex, ey, lens)
            else:
                qx, qy = sx, sy
            _edge(px, py, qx, qy, pass_, row_start, cross_x, cross_dir, h)
        # after pass 1 row_start[r] is the end of row r's crossings, i.e. the start of r+1
        a = 0
        for r in range(h):
            b = row_start[r]
            if b - a >= 2:
                _fill_row(cross_x, cross_dir, a, b, mask, ext, r, w)
            a = b
    # Bresenham for the beam parts beyond the triangles on either side of the beam
    for k in range(n):
        length = lens[k]
        if length <= 0.0:
            continue
        cover = 0.0
        if use_triangles:
            if k < n_pairs:
                cover = cuts[k]
            if k > 0 or closed:
                cover = max(cover, cuts[k - 1 if k > 0 else n - 1])
        if cover >= length:
            continue
        f = cover / length
        _bresenham_free(math.floor(sx + f * (ex[k] - sx)), math.floor(sy + f * (ey[k] - sy)),
                        math.floor(ex[k]), math.floor(ey[k]), mask, ext, w)
    return _OK


@njit(inline="always", **_KERNEL)
def _vertex(k, cut, sx, sy, ex, ey, lens):
    """Beam k's vertex of a triangle that reaches `cut` [cells]."""
    lk = lens[k]
    if lk <= 0.0:
        return sx, sy
    f = min(cut / lk, 1.0)
    return sx + f * (ex[k] - sx), sy + f * (ey[k] - sy)


@njit(inline="always", **_KERNEL)
def _edge(px, py, qx, qy, pass_, row_start, cross_x, cross_dir, h):
    """Crossings of polygon edge p->q with the row centre lines y = r + 0.5 (half-open)."""
    if py == qy:
        return
    if py < qy:
        ylo, yhi, d = py, qy, 1
    else:
        ylo, yhi, d = qy, py, -1
    r0 = max(math.ceil(ylo - 0.5), 0)
    r1 = min(math.ceil(yhi - 0.5) - 1, h - 1)
    if pass_ == 0:
        for r in range(r0, r1 + 1):
            row_start[r] += 1
        return
    slope = (qx - px) / (qy - py)
    for r in range(r0, r1 + 1):
        pos = row_start[r]
        cross_x[pos] = px + (r + 0.5 - py) * slope
        cross_dir[pos] = d
        row_start[r] = pos + 1


@njit(**_KERNEL)
def _fill_row(xs, ds, a, b, mask, ext, r, w):
    """Sort row r's crossings by x and mark the cells whose centre has non-zero winding."""
    for i in range(a + 1, b):  # insertion sort: a row holds a handful of crossings
        x = xs[i]
        d = ds[i]
        j = i - 1
        while j >= a and xs[j] > x:
            xs[j + 1] = xs[j]
            ds[j + 1] = ds[j]
            j -= 1
        xs[j + 1] = x
        ds[j + 1] = d
    wnd = 0
    start = 0.0
    base = r * w
    for k in range(a, b):
        prev = wnd
        wnd += ds[k]
        if prev == 0 and wnd != 0:
            start = xs[k]
        elif prev != 0 and wnd == 0:
            c0 = max(math.ceil(start - 0.5), 0)
            c1 = min(math.ceil(xs[k] - 0.5) - 1, w - 1)
            if c1 >= c0:
                mask[base + c0: base + c1 + 1] = 1
                ext[r, 0] = min(ext[r, 0], c0)
                ext[r, 1] = max(ext[r, 1], c1)


@njit(**_KERNEL)
def _bresenham_free(x0, y0, x1, y1, mask, ext, w):
    """Mark the cells from (x0, y0) up to, not including, (x1, y1) free."""
    dx = abs(x1 - x0)
    dy = -abs(y1 - y0)
    sx = 1 if x0 < x1 else -1
    sy = 1 if y0 < y1 else -1
    err = dx + dy
    x = x0
    y = y0
    while x != x1 or y != y1:
        mask[y * w + x] = 1
        ext[y, 0] = min(ext[y, 0], x)
        ext[y, 1] = max(ext[y, 1], x)
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x += sx
        if e2 <= dx:
            err += dx
            y += sy


@njit(**_KERNEL)
def _pool(src, sext, sw, sh, dst, dext):
    """2x2 max-pool of a mask (0 none < 1 free < 2 occupied) and of its row extents. Rows
    are taken as slices indexed by the loop counter so that the loop vectorises (stride-2
    byte loads; ~3x faster than max over uint16 pairs, which numba widens to int64)."""
    dw = sw // 2
    for r in range(sh // 2):
        a0 = min(sext[2 * r, 0], sext[2 * r + 1, 0])
        a1 = max(sext[2 * r, 1], sext[2 * r + 1, 1])
        if a1 < a0:
            continue
        c0 = a0 // 2
        c1 = a1 // 2
        nc = c1 - c0 + 1
        top = src[2 * r * sw + 2 * c0: 2 * r * sw + 2 * c0 + 2 * nc]
        bot = src[(2 * r + 1) * sw + 2 * c0: (2 * r + 1) * sw + 2 * c0 + 2 * nc]
        out = dst[r * dw + c0: r * dw + c0 + nc]
        for c in range(nc):
            out[c] = max(max(top[2 * c], top[2 * c + 1]), max(bot[2 * c], bot[2 * c + 1]))
        dext[r, 0] = c0
        dext[r, 1] = c1


@njit(**_KERNEL)
def _plan_apply(masks, extents, tile_slots, tile_changed, tile_dims, missing, info, params,
                indices, origins, logodds, probs, versions, dirty):
    """Find the tiles with any non-zero mask cell per level; if all exist, apply the masks
    to them, bump the versions of the tiles whose values changed, flag those dirty, clear the
    masks. Else record the missing tiles (level, tx, ty) and return _MISSING_TILES without
    writing anything. The candidates are the tiles the row extents overlap; only one that
    does not exist has its mask cells read (an extent may span an all-zero tile, which must
    not be allocated), so a scan into an allocated map reads the mask once, in the apply."""
    n_levels = len(masks)
    i0 = info[_I_I0]
    j0 = info[_I_J0]
    w = info[_I_W]
    h = info[_I_H]
    t = logodds[0].shape[1]
    n_miss = 0
    count_cells = info[_I_COUNT] != 0
    for lv in range(n_levels):
        li0 = i0 >> lv
        lj0 = j0 >> lv
        lw = w >> lv
        lh = h >> lv
        txf = li0 // t
        tyf = lj0 // t
        ntx = (li0 + lw - 1) // t - txf + 1
        nty = (lj0 + lh - 1) // t - tyf + 1
        tile_dims[lv, 0] = txf
        tile_dims[lv, 1] = tyf
        tile_dims[lv, 2] = ntx
        tile_dims[lv, 3] = nty
        slots = tile_slots[lv]
        slots[: ntx * nty] = -2  # -2 not looked up, -3 missing (recorded), else the slot
        mask = masks[lv]
        ext = extents[lv]
        index = indices[lv]
        ox = origins[lv, 0]
        oy = origins[lv, 1]
        if count_cells:
            touched = 0
            for r in range(lh):
                run = mask[r * lw + ext[r, 0]: r * lw + ext[r, 1] + 1]
                for q in range(run.shape[0]):
                    touched += run[q] != 0
            info[_I_TOUCHED + lv] = touched
        for r in range(lh):
            c0 = ext[r, 0]
            c1 = ext[r, 1]
            if c1 < c0:
                continue
            ty = (lj0 + r) // t
            row = (ty - tyf) * ntx - txf
            for tx in range((li0 + c0) // t, (li0 + c1) // t + 1):
                k = row + tx
                if slots[k] >= -1 or slots[k] == -3:
                    continue
                rr = ty - oy
                cc = tx - ox
                sl = -1
                if 0 <= rr < index.shape[0] and 0 <= cc < index.shape[1]:
                    sl = index[rr, cc]
                if sl >= 0:
                    slots[k] = sl
                    continue
                # missing: only if this row has a non-zero cell in it
                a = max(c0, tx * t - li0)
                b = min(c1, (tx + 1) * t - li0 - 1)
                run = mask[r * lw + a: r * lw + b + 1]
                seen = np.uint8(0)
                for q in range(run.shape[0]):
                    seen |= run[q]
                if seen:
                    slots[k] = -3
                    if n_miss < missing.shape[0]:
                        missing[n_miss, 0] = lv
                        missing[n_miss, 1] = tx
                        missing[n_miss, 2] = ty
                    n_miss += 1
    info[_I_NMISS] = n_miss
    if n_miss > 0:
        return _MISSING_TILES
    lo_free = np.float32(params[0])
    lo_occ = np.float32(params[1])
    lo_min = np.float32(params[2])
    lo_max = np.float32(params[3])
    for lv in range(n_levels):
        li0 = i0 >> lv
        lj0 = j0 >> lv
        lw = w >> lv
        lh = h >> lv
        tyf = tile_dims[lv, 1]
        ntx = tile_dims[lv, 2]
        slots = tile_slots[lv]
        changed = tile_changed[lv]
        changed[: ntx * tile_dims[lv, 3]] = 0
        mask = masks[lv]
        ext = extents[lv]
        pool = logodds[lv]
        prob = probs[lv]
        for r in range(lh):
            c0 = ext[r, 0]
            c1 = ext[r, 1]
            if c1 < c0:
                continue
            ty = (lj0 + r) // t
            rr = lj0 + r - ty * t
            row = (ty - tyf) * ntx  # li0 is tile-aligned: mask column c is in tile c // t
            for kx in range(c0 // t, c1 // t + 1):
                s = slots[row + kx]
                if s >= 0:
                    mo = r * lw + kx * t
                    if _apply_run(mask[mo:mo + t], pool[s, rr], prob[s, rr], lo_free, lo_occ,
                                  lo_min, lo_max):
                        changed[row + kx] = 1
            mask[r * lw + c0: r * lw + c1 + 1] = 0
            ext[r, 0] = _EMPTY
            ext[r, 1] = -1
        ver = versions[lv]
        dty = dirty[lv]
        for k in range(ntx * tile_dims[lv, 3]):
            s = slots[k]
            if s >= 0 and changed[k]:
                ver[s] += 1
                dty[s] = 1
    return _OK


@njit(inline="always", **_KERNEL)
def _apply_run(mask, lrow, prow, lo_free, lo_occ, lo_min, lo_max):
    """One tile-row run (at most tile_size cells; mask, lrow, prow are slices of the same
    length). Skipped when no value would change (mask all 0, or every cell already at its
    clamp: most of a well-observed map); else written branch-free, `prob` refreshed. Returns
    whether anything changed. The arguments are slices so that the loops index from 0 with a
    loop counter: numba then drops its negative-index wraparound and LLVM vectorises (with
    `base + q` indexing neither loop vectorises: ~8x slower)."""
    differs = False
    for q in range(mask.shape[0]):
        m = mask[q]
        v = lrow[q]
        d = lo_free if m == 1 else np.float32(0.0)
        d = lo_occ if m == 2 else d
        nv = min(max(v + d, lo_min), lo_max)
        differs |= (nv != v) & (m != 0)
    if differs:
        for q in range(mask.shape[0]):
            m = mask[q]
            v = lrow[q]
            d = lo_free if m == 1 else np.float32(0.0)
            d = lo_occ if m == 2 else d
            nv = min(max(v + d, lo_min), lo_max)
            nv = nv if m != 0 else v
            lrow[q] = nv
            p = sigmoid32(nv)
            prow[q] = p if m != 0 else prow[q]
    return differs
