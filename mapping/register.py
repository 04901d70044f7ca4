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
two bit masks over the scan's bounding box (a free bit and an occupied bit per cell, rows of
64-bit words), then applied to the tiles in one pass per level:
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
   The polygon edges are walked once, appending each crossing of a row centre line in edge
   order, then counting-sorted by row; a row's spans set whole words of bits (rows with 2 or
   4 crossings, ~95 % of them, without a sort loop). The cells a row marks depend only on
   the winding along it, not on the order of its crossings. The beam parts no triangle
   covers are traced with Bresenham in closed form (no loop-carried error term).
2. Hit end cells get their occupied bit (occupied wins: the apply drops free bits under
   occupied ones).
3. Coarse level l comes from the fine masks by 2x2 pooling: a coarse cell is occupied if
   any of its fine cells is, else free if any is. In bits: OR the two rows, OR each bit
   pair and gather the even bits with BMI2 pext (where numba compiles for this CPU and it
   has pext; else fold them in 5 shift/mask steps and join two folded words, the same
   result). Hector traces each level on its
   own; the coarse end cell of a beam is exactly the parent of its fine end cell, so the
   occupied sets are identical, and the free sets agree up to the sub-cell differences of
   tracing at two resolutions: each level stays a consistent map at its own resolution
   (tested: coarse occupied = parents of fine occupied; coarse free = parents of fine free
   minus those).
4. The scan's bbox is aligned in x to the tiles of the coarsest level, so at every level mask
   column c is in tile column c // tile_size (with tile_size a multiple of 64, mask word q is
   one 64-cell segment of one tile row). A tile is a candidate where the union of the row
   extents of its band of tile rows overlaps it (one index lookup per tile); only a candidate
   that does not exist has its mask bits read (an extent may span an empty tile, which is not
   allocated). Missing tiles are found before anything is written; only then does Python
   allocate them (`LevelGrid.ensure`) and the apply pass runs again.
5. The apply visits only the cells whose value changes. Per slot, RegisterScan keeps clamp
   bits in its scratch: for every 64-cell segment of every tile row, which cells sit at
   logodds_min and which at logodds_max. With logodds_free < 0 < logodds_occupied a free
   update changes a cell iff it is not at logodds_min, an occupied one iff it is not at
   logodds_max, so `(free & ~at_min) | (occ & ~at_max)` is exactly the set of cells to write
   (other signs: every masked cell is visited and compared). With 64-cell tiles (the
   default) a first pass over the mask words lists the words that have cells to visit
   (~1 in 8, unpredictably: each word is appended and kept, by counting it, only if it has
   any, so no branch), then one loop runs over the cells of all listed words (lowest set
   bit by tzcnt), moving on to the next word by a select; a loop per word mispredicted its
   exit once per word. Their prob refresh is queued and done in batches where `sigmoid32`
   vectorises. The clamp bits of a slot are valid while the tile's version equals the
   version they were computed at (RegisterScan bumps both; put_tile / mark_touched bump the
   version, so the clamp bits of a tile written by anyone else are recomputed from its
   log-odds when a scan next reaches it, before the apply; new params reset all). Every
   other writer of `logodds` must bump the version, as those do.
Results are bit-identical (log-odds, prob, versions, tiles, dirty set; only the slot order of
new tiles differs) to the byte-mask version of this module on the office_maze recording, and
to the bit-mask version before the changes of 2026-12-14 (bench.register --compare checks it
tile by tile; tests/test_register_kernels.py checks the closed-form Bresenham, the pext
pooling and the row fill against their plain versions).
Kernels: every helper in a per-cell or per-row loop is inlined (a non-inlined numba call cost
~25 ns: as much as the row fill itself); loops over contiguous data run over slices indexed
by the loop counter (with `base + q` indexing numba keeps its negative-index wraparound and
LLVM does not vectorise); no NRT reference counting (the atomic incref/decref numba puts on
every array handed to a helper cost ~20x the scan-line work); all scratch lives in a
ScanRaster in `store.scratch` (grown on demand, cleared only where written): no allocation
per call, and one numba call per scan (`register_scans`: one per batch). Branch
mispredictions (~20 cycles each) were the largest cost left in the bit-mask version: where a
data-dependent branch was unpredictable it is now a select or a counted append; in the edge
pass, where the branch saves a division, it stays (branch-free edges were no faster).

Measured with bench/register.py (office_maze recording, 3000 scans spread over the run, 541
beams / 270 deg, 3 levels, median range 3.0 m but 10 % of beams beyond 10 m, so ~41,000 /
12,400 / 3,500 cells updated per scan at levels 0 / 1 / 2, of which only ~250 / 55 / 26
change value in the warm map; CPU time on a machine shared with other jobs whose load
swung between 1 and 16 during the runs, so absolute figures vary ~2x; the ratios are from
side-by-side runs interleaved repeat by repeat, against the bit-mask version before the
changes of 2026-12-14):
- register_scan into an allocated map: 1.29-1.55x that version in the same runs (median of
  the per-repeat pairs 1.30-1.42x), e.g. 20,300 vs 13,000 and 19,300 vs 13,800 scans/s at
  load ~1-3; 28,200 vs 23,800 at a quiet moment with only part of the changes in; alone
  15,200-20,300; register_scans 1.30-1.47x (medians 1.33-1.45x), e.g. 22,800 vs 15,500,
  alone 19,400-22,800; into a fresh map (allocating the tiles) ~7,700-9,500; the naive
  baseline (per-level Bresenham per beam, no dedupe, no prob refresh) ~940-1,500 scans/s,
  i.e. ~15-20x slower than register_scan. (The first runs of the earlier version, under a
  heavier load, gave register_scan ~8,200-10,400 and register_scans ~9,200-11,200.)
Where the time goes (register_scans, warm map, per scan, from TSC cycle counts around each
stage at load ~1-1.5; before -> after the changes of 2026-12-14): end points 0.5 us,
beam-pair cuts 0.9 -> 0.2, polygon edges 4.3, counting sort 1.0, row spans 4.2 -> 3.6,
Bresenham of the uncovered beam parts (28 beams, ~1,900 cells) 5.8 -> 4.0, occupied bits
1.5, pooling 4.2 -> 2.7, tile plan 0.9, apply 15.5 -> 8.3 (the pass over the ~1,170 mask
words most of it, the ~330 changed cells ~2-3: their log-odds and prob lines are scattered
over 4 MB of pools at level 0, beyond L2 when other jobs run; prob refresh 1.2); total
~38 -> ~27 us. At load ~3 the same counts gave 83 -> 49 us (the apply 32 -> 15). Python +
numba dispatch add ~3 us per register_scan call (~37 array arguments at ~35 ns, and the
per-scan set-up).
Tried, kept: the byte mask -> bit masks with clamp bits (the apply of the byte mask checked
all ~1,240 tile rows of a scan, 64 cells each, ~45 us, even on cache-resident data: it was
compute- not memory-bound); inlining the row fill and Bresenham (-15 us); one edge pass
instead of count + store (-8 us); the whole-beam vertex without a division; the 2-crossing
row fast path; the two-step pooling (2.2x over one step per coarse word); the batched prob
refresh (the scalar sigmoid of each changed cell was ~10 us of dependent arithmetic);
integer shifts / incremental row counters instead of `// tile_size` per row (a division
per row cost ~40 % of the bare apply loop). 2026-12-14: the word list + one loop over the
cells in the apply (-4 us), with tzcnt for the lowest bit, flat clamp-bit indexing and
their refresh up front (-2.5 us); the closed-form Bresenham (-1.7 us; stepping with register
accumulation instead of a store per cell gave only -0.3); pext pooling (-1.4 us); the
4-crossing row path by a sorting network of selects (-0.8 us); the beam-pair cuts by
selects over slices, which vectorise (-0.7 us); the per-level masks and extents as one
array each (6 fewer kernel arguments).
Tried, no gain: a saturation byte per 16-cell chunk of the byte mask (the per-chunk branches
cost more than the skipped checks: apply 82 vs 55 us hot); prefetching the changed cells'
lines (llvm.prefetch through a numba intrinsic) before updating them, in the old two-pass
apply and again before the new cell loop: within noise (+-3 %), removed; (earlier) a
1-byte-per-cell shadow of "would an update be a no-op", tile-major apply order, a separately
compiled write loop. 2026-12-14: branch-free edges for the 0/1/2-crossing case (the slope
division then runs for every edge, and costs what the mispredictions did: no change);
vertices and slopes precomputed in passes over the beams, all edges branch-free (+3 us:
twice the divisions); only the e_k-1 -> e_k edges (most) branch-free, their slopes by one
vectorised division pass up front (no gain either, within noise or worse: the edge pass's
cost is not its divisions alone); the end-point loop by selects (no change).
Not tried (ideas): int16 log-odds or a prob LUT in grid.py (halves the pools, but every
user of the pools would change); the occupied bits without a store chain per beam (~1 us);
packing the clamp bits and the remaining per-level arrays (~4 more arguments, ~0.15 us).
The 20,000 scans/s
target (50 us/scan) is reached in the quieter runs (best 20,300 register_scan / 22,800
register_scans; the kernel's stages sum to ~27 us a scan at the quietest), not robustly on
this shared machine.
"""

from __future__ import annotations

import math

import llvmlite.binding as llvm_binding
import numba
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.cpython.unsafe.numbers import trailing_zeros
from numba.extending import intrinsic

from mrmap.protocol.messages import Scan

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
# passed to an inlined helper cost ~10x the work of the scan-line loop), and without the GIL
# (the center's intake decodes the next registrations meanwhile: bench.capacity flood
# 3,900 -> 4,100-4,700 registrations/s)
_KERNEL = dict(cache=True, error_model="numpy", _nrt=False, nogil=True)
_EMPTY = np.iinfo(np.int64).max // 4  # extents[row, 0] of a row nothing was written to
# rows of ScanRaster.beam: per beam of the layout, then per scan
_B_COS, _B_SIN, _B_INV_CHORD, _B_EX, _B_EY, _B_LEN, _B_CUT = range(7)
_ONE = np.uint64(1)
_EVEN = np.uint64(0x5555555555555555)
_CLOSED_FORM_STEPS = 1 << 14  # longest Bresenham walk traced in closed form (_floor_exact)
_FLOOR_EPS = 2.0 ** -20
# BMI2's pext (bit gather) for the 2x2 pooling, when numba compiles for this very CPU and it
# has one; else the shift/mask fold
_USE_PEXT = numba.config.CPU_NAME is None and \
    llvm_binding.get_host_cpu_features().get("bmi2", False)
_ALL = np.uint64(0xFFFFFFFFFFFFFFFF)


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
        self.beam = np.zeros((7, 0))  # rows _B_*: per beam of the layout, then per scan
        self._params_key = None
        self._params_arg = self._fill_gap_arg = None  # the arguments of the last use_params
        self.params = np.zeros(7)
        self.missing = np.zeros((64, 3), dtype=np.int64)
        # prob refreshes queued by the apply: flat index, new log-odds, new prob
        self.prob_queue = np.zeros((3, 2048), dtype=np.float64)
        self._alloc(mask_cells, rows, crossings, tiles)
        self.layout_key = None
        self.level_arrays = None
        self.closed = False
        self._scan_args = None
        # per level, per slot: the clamp bits of every 64-cell segment of every tile row
        # ([slot, row, segment, 0]: cells at logodds_min, [..., 1]: at logodds_max), valid
        # while state_versions[slot] == the tile's version
        self.states: list[np.ndarray] = []
        self.state_versions: list[np.ndarray] = []

    def _alloc(self, mask_cells: int, rows: int, crossings: int, tiles: int) -> None:
        L = self.n_levels
        self.mask_cells = mask_cells
        # level l masks are (h >> l) x (w >> l) bits of the fine bbox, one row of words per
        # mask row (plus a spare word): a free and an occupied bit per cell; one array per
        # kind, a row per level, all of the level-0 size (fewer kernel arguments: ~35 ns of
        # dispatch each)
        words = mask_cells // 64 + 2 * rows + 16
        self.free_bits = np.zeros((L, words), dtype=np.uint64)
        self.occ_bits = np.zeros((L, words), dtype=np.uint64)
        # rows 0, 1: a row's folded words (_pool_fold); rows 0..3: the apply's word list
        self.pool_tmp = np.zeros((4, words), dtype=np.uint64)
        # [row, 0] first written column, [row, 1] last (empty: first > last)
        self.extents = np.stack([_empty_extents(max(rows, 4)) for _ in range(L)])
        self.row_start = np.zeros(rows + 2, dtype=np.int64)  # crossings per row (CSR)
        self.cross_x = np.zeros(crossings, dtype=np.float64)
        self.cross_dir = np.zeros(crossings, dtype=np.int8)
        self.cross_tmp_x = np.zeros(crossings, dtype=np.float64)  # in edge order
        self.cross_tmp_row = np.zeros(crossings, dtype=np.int64)  # 2 * row + (1 if upward)
        self.tile_slots = np.zeros((L, tiles), dtype=np.int64)
        self.tile_changed = np.zeros((L, tiles), dtype=np.uint8)
        self.tile_dims = np.zeros((L, 4), dtype=np.int64)  # tx_first, ty_first, ntx, nty
        self._scan_args = None

    def scan_args(self) -> tuple:
        """The scratch arrays in the order of _raster_scan's parameters."""
        if self._scan_args is None:
            self._scan_args = (self.beam, self.row_start, self.cross_x, self.cross_dir,
                               self.cross_tmp_x, self.cross_tmp_row) + self.plan_args()
        return self._scan_args

    def plan_args(self) -> tuple:
        """The scratch arrays in the order of _plan_apply's first parameters."""
        return (self.free_bits, self.occ_bits, self.extents, self.tile_slots,
                self.tile_changed, self.tile_dims, self.missing, self.prob_queue, self.info,
                self.pool_tmp)

    def grow(self) -> None:
        """Enlarge the buffers the last kernel call found too small (info[_I_NEED_*])."""
        need_mask = int(self.info[_I_NEED_MASK])
        need_cross = int(self.info[_I_NEED_CROSS])
        h = int(self.info[_I_H])
        mask_cells = max(self.mask_cells, 2 * need_mask)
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
        last = self._beams_key
        if last is not None and n == last[0] and scan.angle_min == last[1] \
                and scan.angle_increment == last[2]:
            return
        key = (n, float(scan.angle_min), float(scan.angle_increment))
        if key != self._beams_key:
            a = key[1] + key[2] * np.arange(n, dtype=np.float64)
            # per scan: end points [cells], beam lengths [cells], reach of the triangle of
            # pair (k, k+1) [cells]
            self.beam = np.zeros((7, n))
            cos_a, sin_a = np.cos(a), np.sin(a)
            self.beam[_B_COS], self.beam[_B_SIN] = cos_a, sin_a
            # 1 / |d_k+1 - d_k| (unit beam directions): range per unit of gap between rays
            chord = np.hypot(np.roll(cos_a, -1) - cos_a, np.roll(sin_a, -1) - sin_a)
            self.beam[_B_INV_CHORD] = np.where(chord > 1e-12,
                                               1.0 / np.maximum(chord, 1e-12), 0.0)
            self._beams_key = key
            self._scan_args = None
            self.closed = n * abs(key[2]) >= 2.0 * math.pi - 0.5 * abs(key[2])

    def clamp_states(self, levels: list[LevelGrid]) -> tuple[tuple, tuple]:
        """The per-level clamp bits, grown to the levels' slot capacity (contents kept)."""
        t = self.tile_size
        segments = (t + 63) // 64
        for lv, g in enumerate(levels):
            cap = g.logodds.shape[0]
            if lv == len(self.states):
                self.states.append(np.zeros((0, t, segments, 2), dtype=np.uint64))
                self.state_versions.append(np.zeros(0, dtype=np.int64))
            old, old_ver = self.states[lv], self.state_versions[lv]
            if old.shape[0] < cap:
                st = np.zeros((cap, t, segments, 2), dtype=np.uint64)
                ver = np.full(cap, -1, dtype=np.int64)  # -1: not computed yet
                st[: old.shape[0]] = old
                ver[: old.shape[0]] = old_ver
                self.states[lv], self.state_versions[lv] = st, ver
        return tuple(self.states), tuple(self.state_versions)

    def use_params(self, params: RegisterConfig, fill_gap: float | None) -> None:
        """set_params(params, fill_gap resolved as register_scan documents), skipped when
        called with the very objects of the last call (the per-scan fast path)."""
        if params is self._params_arg and fill_gap is self._fill_gap_arg:
            return
        self.set_params(params, _fill_gap(params, fill_gap))
        self._params_arg, self._fill_gap_arg = params, fill_gap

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
            for ver in self.state_versions:  # clamp bits are relative to the clamps
                ver[:] = -1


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
    raster.use_params(params, fill_gap)
    if len(pose) != 3:
        raise MappingError(f"register_scan: pose {pose!r} is not (x, y, theta)")
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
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
    raster.use_params(params, fill_gap)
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
            tuple(g.versions for g in levels), tuple(g.dirty for g in levels),
            *raster.clamp_states(levels))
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
def _raster_batch(poses, ranges, k0, range_min, range_max, c0, closed, params, beam,
                  row_start, cross_x, cross_dir, cross_tmp_x, cross_tmp_row, free_bits,
                  occ_bits, extents, tile_slots, tile_changed, tile_dims, missing, queue,
                  info, pool_tmp, indices, origins, logodds, probs, versions, dirty, states,
                  state_versions):
    """_raster_scan for scans k0.. in turn; stops at the first that is not _OK and returns
    (its index, its status), else (n, _OK)."""
    for k in range(k0, poses.shape[0]):
        status = _raster_scan(poses[k, 0], poses[k, 1], poses[k, 2], ranges[k], range_min,
                              range_max, c0, closed, params, beam, row_start, cross_x,
                              cross_dir, cross_tmp_x, cross_tmp_row, free_bits,
                              occ_bits, extents, tile_slots, tile_changed, tile_dims, missing,
                              queue, info, pool_tmp, indices, origins, logodds, probs, versions,
                              dirty, states, state_versions)
        if status != _OK:
            return k, status
    return poses.shape[0], _OK


@njit(inline="always", **_KERNEL)
def _row_words(lw):
    """Words per bit-mask row of lw cells (one spare: a field read may touch the next)."""
    return (lw + 63) // 64 + 1


@njit(**_KERNEL)
def _raster_scan(x, y, th, ranges, range_min, range_max, c0, closed, params, beam, row_start,
                 cross_x, cross_dir, cross_tmp_x, cross_tmp_row, free_bits, occ_bits,
                 extents, tile_slots, tile_changed, tile_dims, missing, queue, info, pool_tmp,
                 indices, origins, logodds, probs, versions, dirty, states, state_versions):
    """Rasterise one scan into the fine bit masks, pool the coarse ones, then plan + apply.
    Returns _OK, _MISSING_TILES (masks kept for _plan_apply) or _GROW (nothing written).
    beam rows: cos, sin of the beam angles, 1 / chord, then scratch end x, end y, length,
    cut [cells]."""
    n_levels = len(free_bits)
    cos_a = beam[_B_COS]
    sin_a = beam[_B_SIN]
    ex = beam[_B_EX]
    ey = beam[_B_EY]
    lens = beam[_B_LEN]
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
    # bbox with a one-cell margin, aligned to the coarsest level so pooling meets its grid,
    # in x to the tiles of the coarsest level, so that at every level mask column c is in
    # tile column c // tile_size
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
    if h + 2 > row_start.shape[0] or h > extents[0].shape[0]:
        return _GROW
    for lv in range(n_levels):
        if (h >> lv) * _row_words(w >> lv) > free_bits[lv].shape[0]:
            return _GROW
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
    s0 = _row_words(w)
    status = _fill_free(n, closed, rsx, rsy, beam, fill_gap, row_start, cross_x, cross_dir,
                        cross_tmp_x, cross_tmp_row, free_bits[0], extents[0], s0, w, h, info)
    if status != _OK:
        return status
    # occupied end cells of hits (occupied wins: the apply clears their free bits)
    ob = occ_bits[0]
    e0 = extents[0]
    for k in range(n):
        r = ranges[k]
        if r >= range_min and r < range_max and r < usable:
            ci = math.floor(ex[k])
            cj = math.floor(ey[k])
            ob[cj * s0 + (ci >> 6)] |= _ONE << np.uint64(ci & 63)
            e0[cj, 0] = min(e0[cj, 0], ci)
            e0[cj, 1] = max(e0[cj, 1], ci)
    for lv in range(1, n_levels):
        _pool(free_bits[lv - 1], occ_bits[lv - 1], extents[lv - 1], _row_words(w >> (lv - 1)),
              h >> (lv - 1), free_bits[lv], occ_bits[lv], extents[lv], _row_words(w >> lv),
              pool_tmp)
    return _plan_apply(free_bits, occ_bits, extents, tile_slots, tile_changed, tile_dims,
                       missing, queue, info, pool_tmp, params, indices, origins, logodds, probs,
                       versions, dirty, states, state_versions)


@njit(**_KERNEL)
def _fill_free(n, closed, sx, sy, beam, fill_gap, row_start, cross_x, cross_dir, tmp_x,
               tmp_row, bits, ext, stride, w, h, info):
    """Mark free cells in the fine bit mask: the scan-line fill (non-zero winding, cell
    centres) of the union of the beam-pair triangles, then Bresenham traces of the beam parts
    no triangle covers. The polygon is s, a_0, b_1, a_1, ..., b_n-1 (open scans) or
    a_0, b_1, ..., a_n-1, b_0 (a full turn): a_k / b_k are beam k's vertices of the triangles
    of pairs (k, k+1) / (k-1, k); the fan of those triangles from s is the polygon."""
    ex = beam[_B_EX]
    ey = beam[_B_EY]
    lens = beam[_B_LEN]
    cuts = beam[_B_CUT]
    inv_chord = beam[_B_INV_CHORD]
    n_pairs = n if closed else n - 1
    use_triangles = n_pairs > 0 and fill_gap > 0.0
    g2 = fill_gap * fill_gap
    # cuts[k]: how far [cells] the triangle of pair (k, k+1) reaches: both whole beams if
    # their end points are within fill_gap, else where the two rays are still within
    # fill_gap of each other, at most the shorter beam
    # (selects, not branches, over contiguous slices: the loop vectorises)
    n_open = n - 1 if use_triangles else 0  # pairs (k, k + 1); a full turn adds (n - 1, 0)
    ex0 = ex[:n_open]
    ex1 = ex[1:n_open + 1]
    ey0 = ey[:n_open]
    ey1 = ey[1:n_open + 1]
    len0 = lens[:n_open]
    len1 = lens[1:n_open + 1]
    inv_c = inv_chord[:n_open]
    cut = cuts[:n_open]
    for k in range(n_open):
        dx = ex0[k] - ex1[k]
        dy = ey0[k] - ey1[k]
        near = dx * dx + dy * dy <= g2
        cut[k] = max(len0[k], len1[k]) if near else \
            min(min(len0[k], len1[k]), fill_gap * inv_c[k])
    if use_triangles and closed:
        k = n - 1
        dx = ex[k] - ex[0]
        dy = ey[k] - ey[0]
        if dx * dx + dy * dy <= g2:
            cuts[k] = max(lens[k], lens[0])
        else:
            cuts[k] = min(min(lens[k], lens[0]), fill_gap * inv_chord[k])
    if use_triangles:
        # one pass over the polygon edges appends every crossing (row, x, winding) in edge
        # order; a counting sort by row then gives each row its crossings (still in edge
        # order, so ties resolve as before). One pass, not a count pass and a store pass:
        # the edges' data-dependent branches (most cross 0 or 1 row) are the cost here
        for r in range(h + 1):
            row_start[r] = 0
        cap = cross_x.shape[0]
        total = 0
        if closed:
            px, py = _vertex(0, cuts[n - 1], sx, sy, ex, ey, lens)
        else:
            px, py = sx, sy
        for k in range(n):
            if k > 0 or closed:  # b_k
                cut_b = cuts[k - 1 if k > 0 else n - 1]
                if k < n_pairs and cut_b >= lens[k] and cuts[k] >= lens[k] and lens[k] > 0.0:
                    # b_k = a_k = e_k (both triangles take the whole beam, as along any
                    # smooth wall): the edge b_k -> a_k is a point
                    qx, qy = ex[k], ey[k]
                    total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
                    px, py = qx, qy
                    continue
                qx, qy = _vertex(k, cut_b, sx, sy, ex, ey, lens)
                total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
                px, py = qx, qy
            if k < n_pairs:  # a_k
                qx, qy = _vertex(k, cuts[k], sx, sy, ex, ey, lens)
                total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
                px, py = qx, qy
        if closed:
            qx, qy = _vertex(0, cuts[n - 1], sx, sy, ex, ey, lens)
        else:
            qx, qy = sx, sy
        total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
        info[_I_NCROSS] = total
        if total > cap:
            info[_I_NEED_CROSS] = total
            return _GROW
        acc = 0
        for r in range(h):
            c = row_start[r]
            row_start[r] = acc
            acc += c
        for i in range(total):  # scatter, stable
            v = tmp_row[i]
            r = v >> 1
            pos = row_start[r]
            cross_x[pos] = tmp_x[i]
            cross_dir[pos] = 2 * (v & 1) - 1
            row_start[r] = pos + 1
        # now row_start[r] is the end of row r's crossings, i.e. the start of r+1
        a = 0
        for r in range(h):
            b = row_start[r]
            if b - a >= 2:
                _fill_row(cross_x, cross_dir, a, b, bits, ext, r, stride, w)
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
                        math.floor(ex[k]), math.floor(ey[k]), bits, ext, stride)
    return _OK


@njit(inline="always", **_KERNEL)
def _vertex(k, cut, sx, sy, ex, ey, lens):
    """Beam k's vertex of a triangle that reaches `cut` [cells]."""
    lk = lens[k]
    if lk <= 0.0:
        return sx, sy
    if cut >= lk:  # the whole beam (most pairs): no division, same result as min(cut/lk, 1)
        return ex[k], ey[k]
    f = cut / lk
    return sx + f * (ex[k] - sx), sy + f * (ey[k] - sy)


@njit(inline="always", **_KERNEL)
def _edge(px, py, qx, qy, total, cap, row_count, tmp_x, tmp_row, h):
    """Append the crossings of polygon edge p->q with the row centre lines y = r + 0.5
    (half-open) at tmp[total:] (as 2 * row + (1 if upward)); count them per row. Returns the
    new total (counted on past `cap`, nothing stored there)."""
    if py == qy:
        return total
    up = 1 if py < qy else 0
    ylo = min(py, qy)
    yhi = max(py, qy)
    r0 = max(math.ceil(ylo - 0.5), 0)
    r1 = min(math.ceil(yhi - 0.5) - 1, h - 1)
    if r1 < r0:
        return total
    slope = (qx - px) / (qy - py)
    for r in range(r0, r1 + 1):
        if total < cap:
            tmp_x[total] = px + (r + 0.5 - py) * slope
            tmp_row[total] = 2 * r + up
        row_count[r] += 1
        total += 1
    return total


@njit(inline="always", **_KERNEL)
def _fill_row(xs, ds, a, b, bits, ext, r, stride, w):
    """Sort row r's crossings by x and mark the cells whose centre has non-zero winding.
    The cells are a function of the winding along the row alone (crossings at equal x may
    come in any order: the span between them holds no cell centre)."""
    if b - a == 2 and ds[a] + ds[a + 1] == 0:  # the common row: one span
        _span(bits, ext, r, stride, w, min(xs[a], xs[a + 1]), max(xs[a], xs[a + 1]))
        return
    if b - a == 4 and ds[a] + ds[a + 1] + ds[a + 2] + ds[a + 3] == 0:
        # the next most common (~60 rows a scan: corners, doorways): sorted by a network of
        # selects, not branches; the winding is non-zero after the first crossing and before
        # the last, so the spans are [x0, x3) if it is after the second, else [x0, x1) and
        # [x2, x3)
        x0, d0, x1, d1 = _order(xs[a], ds[a], xs[a + 1], ds[a + 1])
        x2, d2, x3, d3 = _order(xs[a + 2], ds[a + 2], xs[a + 3], ds[a + 3])
        x0, d0, x2, d2 = _order(x0, d0, x2, d2)
        x1, d1, x3, d3 = _order(x1, d1, x3, d3)
        x1, d1, x2, d2 = _order(x1, d1, x2, d2)
        if d0 + d1 != 0:
            _span(bits, ext, r, stride, w, x0, x3)
        else:
            _span(bits, ext, r, stride, w, x0, x1)
            _span(bits, ext, r, stride, w, x2, x3)
        return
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
    base = r * stride
    for k in range(a, b):
        prev = wnd
        wnd += ds[k]
        if prev == 0 and wnd != 0:
            start = xs[k]
        elif prev != 0 and wnd == 0:
            c0 = max(math.ceil(start - 0.5), 0)
            c1 = min(math.ceil(xs[k] - 0.5) - 1, w - 1)
            if c1 >= c0:
                _set_span(bits, base, c0, c1)
                ext[r, 0] = min(ext[r, 0], c0)
                ext[r, 1] = max(ext[r, 1], c1)


@njit(inline="always", **_KERNEL)
def _order(xa, da, xb, db):
    """The crossings (xa, da), (xb, db) in order of x."""
    swap = xb < xa
    return (xb if swap else xa, db if swap else da, xa if swap else xb, da if swap else db)


@njit(inline="always", **_KERNEL)
def _span(bits, ext, r, stride, w, xa, xb):
    """Mark the cells of row r whose centre lies in [xa, xb)."""
    c0 = max(math.ceil(xa - 0.5), 0)
    c1 = min(math.ceil(xb - 0.5) - 1, w - 1)
    if c1 >= c0:
        _set_span(bits, r * stride, c0, c1)
        ext[r, 0] = min(ext[r, 0], c0)
        ext[r, 1] = max(ext[r, 1], c1)


@njit(inline="always", **_KERNEL)
def _set_span(bits, base, c0, c1):
    """Set bits c0..c1 (inclusive) of the bit row starting at word `base`."""
    w0 = c0 >> 6
    w1 = c1 >> 6
    lo = _ALL << np.uint64(c0 & 63)
    hi = _ALL >> np.uint64(63 - (c1 & 63))
    if w0 == w1:
        bits[base + w0] |= lo & hi
    else:
        bits[base + w0] |= lo
        for q in range(w0 + 1, w1):
            bits[base + q] = _ALL
        bits[base + w1] |= hi


@njit(inline="always", **_KERNEL)
def _bresenham_free(x0, y0, x1, y1, bits, ext, stride):
    """Mark the cells from (x0, y0) up to, not including, (x1, y1) free: the cells of the
    Bresenham walk (x0, y0) -> (x1, y1), in closed form, without its loop-carried error
    term. The walk takes n = max(|dx|, |dy|) steps; before step i it is i along the major
    axis and floor((2 m i + n) / (2 n)) along the minor one (m = min(|dx|, |dy|); checked
    against the stepping loop for every |dx|, |dy| < 400). x-major walks are set a row's
    run of cells at a time, y-major ones a cell per row, each independent of the last."""
    a = abs(x1 - x0)
    b = abs(y1 - y0)
    n = max(a, b)
    if n == 0:
        return
    if n > _CLOSED_FORM_STEPS:
        _bresenham_steps(x0, y0, x1, y1, bits, ext, stride)
        return
    m = min(a, b)
    sx = 1 if x0 < x1 else -1
    sy = 1 if y0 < y1 else -1
    if a >= b:
        # row k holds steps i_k .. i_k+1 - 1, i_k = ceil((2k - 1) n / (2m)) (k >= 1)
        last = (2 * m * (n - 1) + n) // (2 * n)  # the row of the last step
        inv = 1.0 / max(2 * m, 1)
        i_s = 0
        for k in range(last + 1):
            i_e = n - 1
            if k < last:  # ceil(N / D) = floor((N + D - 1) / D)
                i_e = _floor_exact((n * (2 * k + 1) + 2 * m - 1) * inv) - 1
            y = y0 + sy * k
            c0 = x0 + i_s if sx > 0 else x0 - i_e
            c1 = x0 + i_e if sx > 0 else x0 - i_s
            _set_span(bits, y * stride, c0, c1)
            ext[y, 0] = min(ext[y, 0], c0)
            ext[y, 1] = max(ext[y, 1], c1)
            i_s = i_e + 1
        return
    inv = 1.0 / (2 * n)
    for i in range(n):
        x = x0 + sx * _floor_exact((2 * m * i + n) * inv)
        y = y0 + sy * i
        bits[y * stride + (x >> 6)] |= _ONE << np.uint64(x & 63)
        ext[y, 0] = min(ext[y, 0], x)
        ext[y, 1] = max(ext[y, 1], x)


@njit(inline="always", **_KERNEL)
def _floor_exact(q):
    """floor(N / D) from q = N * (1 / D) in float64, for integers 0 <= N < 2^31 and
    1 <= D <= 2^15 with N / D < 2^15 (as _bresenham_free's walks of at most
    _CLOSED_FORM_STEPS give): q is within 2^-36 of N / D, which is an integer or at least
    1 / D away from one, so rounding q + 2^-20 down is exact."""
    return np.int64(math.floor(q + _FLOOR_EPS))


@njit(inline="always", **_KERNEL)
def _bresenham_steps(x0, y0, x1, y1, bits, ext, stride):
    """_bresenham_free by stepping (for walks too long for its closed form)."""
    dx = abs(x1 - x0)
    dy = -abs(y1 - y0)
    sx = 1 if x0 < x1 else -1
    sy = 1 if y0 < y1 else -1
    err = dx + dy
    x = x0
    y = y0
    while x != x1 or y != y1:
        bits[y * stride + (x >> 6)] |= _ONE << np.uint64(x & 63)
        ext[y, 0] = min(ext[y, 0], x)
        ext[y, 1] = max(ext[y, 1], x)
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x += sx
        if e2 <= dx:
            err += dx
            y += sy


@njit(inline="always", **_KERNEL)
def _pairs_or(x):
    """Bit k of the result = bit 2k | bit 2k+1 of x (k < 32): 2x2 pooling along a row."""
    x = (x | (x >> np.uint64(1))) & np.uint64(0x5555555555555555)
    x = (x | (x >> np.uint64(1))) & np.uint64(0x3333333333333333)
    x = (x | (x >> np.uint64(2))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    x = (x | (x >> np.uint64(4))) & np.uint64(0x00FF00FF00FF00FF)
    x = (x | (x >> np.uint64(8))) & np.uint64(0x0000FFFF0000FFFF)
    x = (x | (x >> np.uint64(16))) & np.uint64(0x00000000FFFFFFFF)
    return x


@njit(**_KERNEL)
def _pool_fold(fsrc, osrc, sext, sstride, sh, fdst, odst, dext, dstride, tmp):
    """2x2 pooling of the bit masks and their row extents, the portable version of
    _pool_pext: a coarse cell is occupied if any of its four fine cells is, else free if any
    is (occupied wins: free bits under occupied ones do not count). Two steps per row pair
    so that the heavy one runs over contiguous slices and vectorises: OR the rows and fold
    each word's bit pairs into tmp, then join two folded words into one coarse word (2.2x
    faster than doing both per coarse word)."""
    to = tmp[0]
    tf = tmp[1]
    for r in range(sh // 2):
        a0 = min(sext[2 * r, 0], sext[2 * r + 1, 0])
        a1 = max(sext[2 * r, 1], sext[2 * r + 1, 1])
        if a1 < a0:
            continue
        ca = (a0 >> 6) >> 1
        cb = ((a1 >> 6) >> 1) + 1
        nq = 2 * (cb - ca)  # fine words 2 ca .. 2 cb - 1 (the last may be the spare one)
        top = 2 * r * sstride + 2 * ca
        bot = top + sstride
        ot = osrc[top: top + nq]
        ob = osrc[bot: bot + nq]
        ft = fsrc[top: top + nq]
        fb = fsrc[bot: bot + nq]
        for q in range(nq):
            to[q] = _pairs_or(ot[q] | ob[q])
            tf[q] = _pairs_or((ft[q] & ~ot[q]) | (fb[q] & ~ob[q]))
        out_o = odst[r * dstride + ca: r * dstride + cb]
        out_f = fdst[r * dstride + ca: r * dstride + cb]
        for c in range(cb - ca):
            occ = to[2 * c] | (to[2 * c + 1] << np.uint64(32))
            out_o[c] = occ
            out_f[c] = (tf[2 * c] | (tf[2 * c + 1] << np.uint64(32))) & ~occ
        dext[r, 0] = a0 >> 1
        dext[r, 1] = a1 >> 1


@intrinsic
def _pext(typingctx, x, mask):
    """BMI2 parallel bit extract: the bits of x under mask, packed into the low bits."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        fn = builder.module.declare_intrinsic("llvm.x86.bmi.pext.64",
                                              fnty=ir.FunctionType(i64, [i64, i64]))
        return builder.call(fn, args)

    return sig, codegen


@njit(**_KERNEL)
def _pool_pext(fsrc, osrc, sext, sstride, sh, fdst, odst, dext, dstride, tmp):
    """_pool_fold with pext: per coarse word, OR the two rows' fine words, OR each bit pair
    and gather the even bits (~4x fewer operations than the fold)."""
    for r in range(sh // 2):
        a0 = min(sext[2 * r, 0], sext[2 * r + 1, 0])
        a1 = max(sext[2 * r, 1], sext[2 * r + 1, 1])
        if a1 < a0:
            continue
        ca = (a0 >> 6) >> 1
        cb = ((a1 >> 6) >> 1) + 1
        top = 2 * r * sstride
        bot = top + sstride
        out = r * dstride
        for c in range(ca, cb):
            q = 2 * c
            ot0 = osrc[top + q]
            ob0 = osrc[bot + q]
            ot1 = osrc[top + q + 1]
            ob1 = osrc[bot + q + 1]
            o0 = ot0 | ob0
            o1 = ot1 | ob1
            f0 = (fsrc[top + q] & ~ot0) | (fsrc[bot + q] & ~ob0)
            f1 = (fsrc[top + q + 1] & ~ot1) | (fsrc[bot + q + 1] & ~ob1)
            occ = _pext(o0 | (o0 >> _ONE), _EVEN) | \
                (_pext(o1 | (o1 >> _ONE), _EVEN) << np.uint64(32))
            free = _pext(f0 | (f0 >> _ONE), _EVEN) | \
                (_pext(f1 | (f1 >> _ONE), _EVEN) << np.uint64(32))
            odst[out + c] = occ
            fdst[out + c] = free & ~occ
        dext[r, 0] = a0 >> 1
        dext[r, 1] = a1 >> 1


_pool = _pool_pext if _USE_PEXT else _pool_fold


@njit(inline="always", **_KERNEL)
def _field(bits, base, b, n):
    """n (1..64) bits at bit offset b of the bit row starting at word `base`, as the low
    bits of a word."""
    wi = base + (b >> 6)
    off = np.uint64(b & 63)
    x = bits[wi] >> off
    if off != np.uint64(0):
        x |= bits[wi + 1] << (np.uint64(64) - off)
    if n < 64:
        x &= (_ONE << np.uint64(n)) - _ONE
    return x


@njit(inline="always", **_KERNEL)
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(**_KERNEL)
def _plan_apply(free_bits, occ_bits, extents, tile_slots, tile_changed, tile_dims, missing,
                queue, info, word_tmp, params, indices, origins, logodds, probs, versions, dirty,
                states, state_versions):
    """Find the tiles with any update per level; if all exist, apply the updates to them,
    bump the versions of the tiles whose values changed, flag those dirty, clear the masks.
    Else record the missing tiles (level, tx, ty) and return _MISSING_TILES without writing
    anything. The candidates are the tiles the union of the row extents of their band of
    tile rows overlaps (one index lookup per tile); only one that does not exist has its
    mask bits read (an extent may span an empty tile, which must not be allocated)."""
    n_levels = len(free_bits)
    i0 = info[_I_I0]
    j0 = info[_I_J0]
    w = info[_I_W]
    h = info[_I_H]
    t = logodds[0].shape[1]
    segs = (t + 63) // 64  # 64-cell segments of a tile row
    n_miss = 0
    count_cells = info[_I_COUNT] != 0
    for lv in range(n_levels):
        li0 = i0 >> lv
        lj0 = j0 >> lv
        lw = w >> lv
        lh = h >> lv
        stride = _row_words(lw)
        txf = li0 // t
        tyf = lj0 // t
        ntx = (li0 + lw - 1) // t - txf + 1
        nty = (lj0 + lh - 1) // t - tyf + 1
        tile_dims[lv, 0] = txf
        tile_dims[lv, 1] = tyf
        tile_dims[lv, 2] = ntx
        tile_dims[lv, 3] = nty
        slots = tile_slots[lv]
        slots[: ntx * nty] = -2  # -2 not needed, -3 missing (recorded), else the slot
        fb = free_bits[lv]
        ob = occ_bits[lv]
        ext = extents[lv]
        index = indices[lv]
        ox = origins[lv, 0]
        oy = origins[lv, 1]
        if count_cells:
            touched = 0
            for r in range(lh):
                if ext[r, 1] >= ext[r, 0]:
                    for q in range(ext[r, 0] >> 6, (ext[r, 1] >> 6) + 1):
                        touched += np.int64(_popcount(fb[r * stride + q] | ob[r * stride + q]))
            info[_I_TOUCHED + lv] = touched
        for by in range(nty):
            ty = tyf + by
            ra = max(ty * t - lj0, 0)
            rb = min((ty + 1) * t - lj0, lh)
            u0 = _EMPTY
            u1 = -1
            for r in range(ra, rb):
                u0 = min(u0, ext[r, 0])
                u1 = max(u1, ext[r, 1])
            if u1 < u0:
                continue
            rr = ty - oy
            for kx in range(u0 // t, u1 // t + 1):  # li0 is tile-aligned
                tx = txf + kx
                cc = tx - ox
                sl = -1
                if 0 <= rr < index.shape[0] and 0 <= cc < index.shape[1]:
                    sl = index[rr, cc]
                if sl >= 0:
                    slots[by * ntx + kx] = sl
                    continue
                # missing: only if a row of the band has an update in this tile
                seen = np.uint64(0)
                for r in range(ra, rb):
                    if ext[r, 1] < ext[r, 0]:
                        continue
                    for g in range(segs):
                        b = kx * t + 64 * g
                        nb = min(64, t - 64 * g)
                        seen |= (_field(fb, r * stride, b, nb)
                                 | _field(ob, r * stride, b, nb))
                if seen != 0:
                    slots[by * ntx + kx] = -3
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
    # with lo_free < 0 < lo_occ a free update changes a cell iff it is not at lo_min, an
    # occupied one iff it is not at lo_max: the clamp bits say which cells to visit
    by_clamp = lo_free < 0.0 and lo_occ > 0.0
    clamp_on = _ALL if by_clamp else np.uint64(0)  # else every masked cell is visited
    word_tiles = t % 64 == 0
    for lv in range(n_levels):
        lj0 = j0 >> lv
        lw = w >> lv
        lh = h >> lv
        stride = _row_words(lw)
        tyf = tile_dims[lv, 1]
        ntx = tile_dims[lv, 2]
        slots = tile_slots[lv]
        changed = tile_changed[lv]
        changed[: ntx * tile_dims[lv, 3]] = 0
        fb = free_bits[lv]
        ob = occ_bits[lv]
        ext = extents[lv]
        pool = logodds[lv]
        prob_flat = probs[lv].reshape(probs[lv].size)
        n_q = 0  # queued prob refreshes
        ver = versions[lv]
        state = states[lv]
        state_ver = state_versions[lv]
        n_cand = ntx * tile_dims[lv, 3]
        for k in range(n_cand):  # clamp bits of new tiles, or of tiles written by others
            sl = slots[k]
            if sl >= 0 and state_ver[sl] != ver[sl]:
                _clamp_bits(pool[sl], state[sl], lo_min, lo_max)
                state_ver[sl] = ver[sl]
        st_flat = state.reshape(state.size)  # [((slot * t + row) * segs + g) * 2 + 0 / 1]
        words_todo = word_tmp[0]  # the t == 64 path's list of words with cells to visit
        words_occ = word_tmp[1]
        words_state = word_tmp[2]  # index in st_flat; the word's first cell is 32 times it
        words_tile = word_tmp[3]  # index in slots / changed
        n_words = 0
        ty = lj0 // t  # tile row and row in the tile of mask row r (no division per row)
        rr = lj0 - ty * t
        for r in range(lh):
            if r > 0:
                rr += 1
                if rr == t:
                    rr = 0
                    ty += 1
            c0 = ext[r, 0]
            c1 = ext[r, 1]
            if c1 < c0:
                continue
            ext[r, 0] = _EMPTY
            ext[r, 1] = -1
            base = r * stride
            row = (ty - tyf) * ntx
            if t == 64:  # mask word q is row rr of tile column q: list the words to visit
                for q in range(c0 >> 6, (c1 >> 6) + 1):
                    wi = np.uint64(base + q)  # unsigned: no negative-index wraparound code
                    ov = ob[wi]
                    fv = fb[wi] & ~ov
                    ob[wi] = 0
                    fb[wi] = 0
                    sl = max(slots[np.uint64(row + q)], 0)  # (no tile here: no bits either)
                    o = np.uint64((sl * 64 + rr) * 2)
                    todo = (fv & ~(st_flat[o] & clamp_on)) | \
                        (ov & ~(st_flat[o + _ONE] & clamp_on))
                    # appended always, kept only if it has cells to visit: no branch on the
                    # unpredictable todo != 0 (~1 word in 8)
                    words_todo[n_words] = todo
                    words_occ[n_words] = ov
                    words_state[n_words] = o
                    words_tile[n_words] = row + q
                    n_words += 1 if todo != 0 else 0
                continue
            if word_tiles:  # a mask word is one 64-cell segment of one tile row
                for q in range(c0 >> 6, (c1 >> 6) + 1):
                    ov = ob[base + q]
                    fv = fb[base + q] & ~ov
                    ob[base + q] = 0
                    fb[base + q] = 0
                    if (fv | ov) == 0:
                        continue
                    kx = q if segs == 1 else q // segs
                    sl = slots[row + kx]
                    if sl < 0:
                        continue
                    g = q - kx * segs
                    o = ((sl * t + rr) * segs + g) * 2
                    at_min = st_flat[o]
                    at_max = st_flat[o + 1]
                    todo = (fv & ~(at_min & clamp_on)) | (ov & ~(at_max & clamp_on))
                    if todo == 0:
                        continue
                    d, n_q, at_min, at_max = _update_cells(
                        todo, ov, at_min, at_max, pool[sl, rr], (sl * t + rr) * t + 64 * g,
                        64 * g, prob_flat, lo_free, lo_occ, lo_min, lo_max, queue, n_q)
                    st_flat[o] = at_min
                    st_flat[o + 1] = at_max
                    if d:
                        changed[row + kx] = 1
                continue
            for kx in range(c0 // t, c1 // t + 1):
                sl = slots[row + kx]
                if sl < 0:
                    continue
                ga = max(c0 - kx * t, 0) >> 6
                gb = min(c1 - kx * t, t - 1) >> 6
                for g in range(ga, gb + 1):
                    b = kx * t + 64 * g
                    nb = min(64, t - 64 * g)
                    ov = _field(ob, base, b, nb)
                    fv = _field(fb, base, b, nb) & ~ov
                    o = ((sl * t + rr) * segs + g) * 2
                    at_min = st_flat[o]
                    at_max = st_flat[o + 1]
                    todo = (fv & ~(at_min & clamp_on)) | (ov & ~(at_max & clamp_on))
                    if todo != 0:
                        d, n_q, at_min, at_max = _update_cells(
                            todo, ov, at_min, at_max, pool[sl, rr], (sl * t + rr) * t + 64 * g,
                            64 * g, prob_flat, lo_free, lo_occ, lo_min, lo_max, queue, n_q)
                        st_flat[o] = at_min
                        st_flat[o + 1] = at_max
                        if d:
                            changed[row + kx] = 1
            for q in range(c0 >> 6, (c1 >> 6) + 1):
                fb[base + q] = 0
                ob[base + q] = 0
        if n_words > 0:
            n_q = _visit_words(words_todo, words_occ, words_state, words_tile, n_words,
                               pool.reshape(pool.size), st_flat, changed, prob_flat, lo_free,
                               lo_occ, lo_min, lo_max, queue, n_q)
        _refresh_queued(queue, n_q, prob_flat)
        dty = dirty[lv]
        for k in range(ntx * tile_dims[lv, 3]):
            s = slots[k]
            if s >= 0 and changed[k]:
                ver[s] += 1
                dty[s] = 1
                state_ver[s] = ver[s]  # the clamp bits describe the values just written
    return _OK


@njit(inline="always", **_KERNEL)
def _visit_words(todo, occ, state_at, tile_at, n, logodds_flat, st_flat, changed, prob_flat,
                 lo_free, lo_occ, lo_min, lo_max, queue, n_q):
    """_update_cells for the listed words of a 64-cell tile level, as one loop over their
    cells (one iteration per cell; moving on to the next word is a select, not the exit of
    an inner loop, which would be mispredicted once per word). Returns the queue length."""
    k = 0
    cur = todo[0]
    while True:
        q = np.uint64(trailing_zeros(cur))
        bit = _ONE << q
        o = state_at[k]
        c = o * np.uint64(32) + q  # flat cell index: (slot * 64 + row) * 64 + q
        v = logodds_flat[c]
        nv = min(max(v + (lo_occ if (occ[k] & bit) != 0 else lo_free), lo_min), lo_max)
        if nv != v:
            logodds_flat[c] = nv
            if n_q == queue.shape[1]:
                n_q = _refresh_queued(queue, n_q, prob_flat)
            queue[0, n_q] = c
            queue[1, n_q] = nv
            n_q += 1
            st_flat[o] = st_flat[o] | bit if nv == lo_min else st_flat[o] & ~bit
            st_flat[o + _ONE] = st_flat[o + _ONE] | bit if nv == lo_max else \
                st_flat[o + _ONE] & ~bit
            changed[tile_at[k]] = 1
        cur &= cur - _ONE
        done = cur == 0
        k += 1 if done else 0
        if k == n:
            break
        nxt = todo[k]
        cur = nxt if done else cur
    return n_q


@njit(inline="always", **_KERNEL)
def _update_cells(todo, ov, at_min, at_max, lrow, flat0, c0, prob_flat, lo_free, lo_occ,
                  lo_min, lo_max, queue, n_q):
    """Update the cells of bits `todo` of one 64-cell segment (cells c0 + bit of the log-odds
    row lrow; flat0 + bit their flat prob index): occupied where ov has the bit, else free;
    keep the segment's clamp bits at_min / at_max. The prob refresh of a changed cell is
    queued (queue[0] flat prob index, queue[1] new log-odds) and done in batches by
    _refresh_queued, where the sigmoid vectorises. Returns (whether a value changed, the new
    queue length, at_min, at_max)."""
    differs = False
    while todo != 0:
        q = trailing_zeros(todo)  # the lowest set bit (llvm.cttz: tzcnt)
        bit = _ONE << np.uint64(q)
        todo &= ~bit
        c = c0 + q
        v = lrow[c]
        d = lo_occ if (ov & bit) != 0 else lo_free
        nv = min(max(v + d, lo_min), lo_max)
        if nv != v:
            lrow[c] = nv
            if n_q == queue.shape[1]:
                n_q = _refresh_queued(queue, n_q, prob_flat)
            queue[0, n_q] = flat0 + q
            queue[1, n_q] = nv
            n_q += 1
            differs = True
            at_min = at_min | bit if nv == lo_min else at_min & ~bit
            at_max = at_max | bit if nv == lo_max else at_max & ~bit
    return differs, n_q, at_min, at_max


@njit(inline="always", **_KERNEL)
def _refresh_queued(queue, n_q, prob_flat):
    """prob of the queued cells from their new log-odds; returns 0 (the emptied queue)."""
    vals = queue[1, :n_q]
    out = queue[2, :n_q]
    for i in range(n_q):  # contiguous: vectorises
        out[i] = sigmoid32(vals[i])
    idx = queue[0, :n_q]
    for i in range(n_q):
        prob_flat[np.int64(idx[i])] = out[i]
    return 0


@njit(inline="always", **_KERNEL)
def _clamp_bits(tile, bits, lo_min, lo_max):
    """Recompute a tile's clamp bits: bits[row, g, 0] bit q = cell 64 g + q of the row is at
    lo_min, bits[row, g, 1] the same for lo_max."""
    t = tile.shape[1]
    for a in range(tile.shape[0]):
        row = tile[a]
        for g in range(bits.shape[1]):
            at_min = np.uint64(0)
            at_max = np.uint64(0)
            for q in range(min(64, t - 64 * g)):
                v = row[64 * g + q]
                bit = _ONE << np.uint64(q)
                at_min |= bit if v == lo_min else np.uint64(0)
                at_max |= bit if v == lo_max else np.uint64(0)
            bits[a, g, 0] = at_min
            bits[a, g, 1] = at_max
