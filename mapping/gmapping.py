"""Single-particle gMapping scan matcher: gmapping's ScanMatcher::optimize hill climbing.

From the guess, try the six moves +-x, +-y, +-theta by (lstep, astep); take the best if it
raises the score, otherwise halve both steps; stop once the steps were halved `iterations`
times and no move helps. The score (gmapping's `score()`) sums over the hit beams
exp(-d^2 / sigma), d the distance from the endpoint to the nearest occupied cell in the
(2k+1)^2 kernel around it whose "free cell" is not occupied (a wall seen from the right
side). As in gmapping, the free cell of a candidate is the candidate shifted by the offset
between the cell of the point free_cell_ratio cells back along the beam and the endpoint's
cell. (Upstream computes that offset with world2map() of a difference vector, which adds the
map's centre offset, so in ROS gmapping the test usually reads a cell far outside the map and
passes; we do what the code means. free_cell_check=False drops the test.) The map read is
the finest level's probability pool: occupied means p > occupied_threshold (unknown 0.5 is
not occupied). likelihood_skip > 0 scores every (skip + 1)-th beam, as gmapping's lskip.

gmapping measures d to the mean of the hits accumulated in the cell; our map keeps no such
mean, so the cell centre stands in for it. thick_wall_border=True moves that target half a
cell away from the sensor (on each axis of the free-cell offset) when the cell behind the
candidate -- the candidate shifted the other way -- is occupied too: a wall two cells thick
has its surface near their common border (the back cell only holds the hits that landed past
it). With the plain centre the match sits on the front layer: on bench/matchers.py's map
(built at the true poses) the match from the true pose is off by 1.8 cm backwards on average
(robot frame; +0.8 cm forwards without the free check), 0.3 cm with the border. Serial demo,
office_maze, 3 robots, 120 s, seeds 0 / 1 / 2, plain -> border: ATE 0.060 / 0.042 / 0.042 m
-> 0.039 / 0.038 / 0.045 m, avg grid distance 0.0067 / 0.0037 / 0.0032 m -> 0.0024 / 0.0028
/ 0.0042 m. But on the real logs (mrmap replay --serial, Kuemmerle translational error)
plain -> border: intel 0.78 -> 2.17 m, aces 0.059 -> 0.113 m, mit-csail 0.66 -> 1.41 m; so
the default stays the plain centre.

Speed (bench/matchers.py: 2000 office_maze scans, 541 beams, guesses off by 2 cm / 1 deg,
~75 score evaluations per scan; 1 / median per-scan time, the previous version side by side
in one run, quiet machine): 3,156 scans/s vs 536 before, the same poses (199 of 200 scans
identical; bench error 2.64 cm, 0.31 deg both); 2,281 with thick_wall_border (2.27 cm, 0.30
deg). Under the usual load of other processes: 2,950 vs 485, and 2,040.
The previous version packed the occupancy of the window the scan can reach from the tiles
on every call (200-500 us of each 2 ms) and scored each beam with up to six scalar reads and
a branchy kernel search (~15 ns per beam and evaluation).
- The level's occupancy stays bit-packed in the store's scratch (OccupancyBits), refreshed
  per call only for the tiles whose version changed (~8 us a tile); a 3 x 3 block of cells
  anywhere is one read of its "triple" words (rows at a power-of-two stride: +7%).
- With the default kernel 1 the score is branch-free, so that LLVM vectorises it (AVX2,
  two gathers per beam: the block and its free cells, ~4 us per evaluation of 540 beams;
  thick_wall_border adds a third, the cells behind, and the moved targets: ~6 us); other
  kernels take a scalar path.
- The whole climb is one numba call; a heading's rotated endpoints (vectorised too) are
  shared by its four translation moves.
Measured and not taken: the free cell as the rounded back vector (one fixed neighbour per
beam; bench error 1.8 instead of 2.5 cm, but the demo's avg grid distance 0.011-0.012 m over
seeds 0-2); skipping the move opposite one that raised the score (7% fewer evaluations,
bench error 2.7 instead of 2.5 cm; with the border 2.4 instead of 2.2); with the border,
iterations 4 / 3 (63 / 50
evaluations, bench error 2.23 / 2.32 cm); likelihood_skip 1 (every second beam: 3,450
scans/s, bench error 2.13 cm, but demo ATE 0.044 / 0.047 / 0.046 m and avg grid distance
0.0041 / 0.0032 / 0.0064 m over seeds 0-2); float32 distances (no faster: mixed widths).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.messages import Scan
from mrmap.protocol.se2 import wrap_angle_s

from .config import GMappingConfig
from .grid import LevelGrid, TileStore
from .matching import MatchResult, matcher_inputs
from .scan_points import endpoints_kernel, hit_limit

_DEFAULTS = GMappingConfig()
_NULL_LIKELIHOOD = -0.5  # gmapping's ScanMatcher::nullLikelihood
_SCRATCH_KEY = "gmapping"
_MAX_KERNEL = 15  # a kernel row (2k + 1 cells) must fit one 32-column run of the packed map


class OccupancyBits:
    """The finest level's occupancy (p > threshold) bit-packed over the level's whole tile
    index box, kept in the store's scratch and brought up to date tile by tile (by version).
    Rows and columns count from the box's lower-left cell (tx0 * tile_size, ty0 *
    tile_size); outside the box every cell is unknown, i.e. not occupied.

    base [rows, words32] int64: bit b of word w = column 32 w + b (32-bit values, so that
    base w | base w+1 << 32 is the run of 64 columns from 32 w, all arithmetic in int64).
    triple [rows << row_shift] int64 (flattened; words16 used per row): word w of row r holds
    columns [16 w, 16 w + 21) of rows r - 1, r, r + 1 in bits 0..20, 21..41 and 42..62, so one
    read gives a 3 x 3 block anywhere (what the kernel-1 score reads). 6-10 bits per cell of
    the box in all: less than the tiles' two float pools (64 bits per cell) unless the box is
    mostly empty."""

    def __init__(self, grid: LevelGrid, threshold: float):
        t = grid.tile_size
        rows, cols = grid.index.shape[0] * t, grid.index.shape[1] * t
        self.threshold = threshold
        self.layout = grid.layout
        self.origin = (grid.tx0 * t, grid.ty0 * t)
        self.rows, self.cols = rows, cols
        self.base = np.zeros((rows, (cols + 31) // 32 + 1), dtype=np.int64)
        self.words16 = (cols + 15) // 16
        # rows of triple words at a power-of-two stride: a shift, not a multiply, per read
        # (the padding words are never read, so they cost no cache)
        self.row_shift = max(int(self.words16 - 1).bit_length(), 0)
        self.triple = np.zeros(rows << self.row_shift, dtype=np.int64)
        self.seen = np.full(0, -1, dtype=np.int64)  # per slot: the tile version packed

    def fits(self, grid: LevelGrid, threshold: float) -> bool:
        return self.layout == grid.layout and self.threshold == threshold

    def refresh(self, grid: LevelGrid) -> None:
        """Repack the tiles whose version differs from the one packed last."""
        if self.seen.shape[0] < grid.versions.shape[0]:
            seen = np.full(grid.versions.shape[0], -1, dtype=np.int64)
            seen[: self.seen.shape[0]] = self.seen
            self.seen = seen
        _refresh_bits(grid.versions, grid.coords, grid.n, grid.prob, grid.tile_size,
                      grid.tx0, grid.ty0, np.float32(self.threshold), self.seen, self.base,
                      self.triple, self.words16, self.row_shift)


def occupancy_bits(store: TileStore, threshold: float) -> OccupancyBits:
    """The store's packed finest-level occupancy (p > threshold), up to date. Rebuilt when
    the level's arrays were reallocated (LevelGrid.layout) or the threshold changed."""
    grid = store.levels[0]
    packed = store.scratch.get(_SCRATCH_KEY)
    if packed is None or not packed.fits(grid, threshold):
        packed = store.scratch[_SCRATCH_KEY] = OccupancyBits(grid, threshold)
    packed.refresh(grid)
    return packed


def match_gmapping(store: TileStore, scan: Scan, guess,
                   params: GMappingConfig = _DEFAULTS) -> MatchResult:
    """Hill-climb a scan against the finest level from a guess (x [m], y [m], theta [rad]).

    Returns the best pose, a covariance (gmapping's likelihood-weighted spread of the probed
    moves, floored by the final step sizes squared), gmapping's score, converged (finished
    before max_evaluations with at least half the endpoints matched) and the number of score
    evaluations.
    """
    gx, gy, gt, ranges = matcher_inputs(scan, guess, "match_gmapping")
    numbers = _numbers(params)
    packed = occupancy_bits(store, numbers[6])
    angle_min, angle_increment = float(scan.angle_min), float(scan.angle_increment)
    skip = int(params.likelihood_skip)
    if skip > 0:  # gmapping's likelihoodSkip: beams skip, 2 skip + 1, ... of each skip + 1
        ranges = np.ascontiguousarray(ranges[skip::skip + 1])
        angle_min += skip * angle_increment
        angle_increment *= skip + 1
    x, y, t, score, converged, evaluations, cov = _match(
        ranges, (angle_min, angle_increment, float(scan.range_min),
                 hit_limit(scan)),
        numbers, (packed.base, packed.triple, packed.row_shift, packed.rows, packed.cols),
        packed.origin, store.levels[0].cell_size, gx, gy, gt)
    return MatchResult(pose=(x, y, t), covariance=cov, score=score, converged=converged,
                       iterations=evaluations)


@functools.lru_cache(maxsize=16)
def _numbers(p: GMappingConfig):
    """The config as the plain numbers the kernel takes (resolved once per config)."""
    return (float(p.sigma), min(max(int(p.kernel_size), 0), _MAX_KERNEL), float(p.lstep),
            float(p.astep), int(p.iterations), float(p.lsigma), float(p.occupied_threshold),
            float(p.free_cell_ratio), bool(p.free_cell_check), int(p.max_evaluations),
            int(p.min_points), bool(p.thick_wall_border))


@njit(cache=True, inline="always")
def _run(base, r, c):
    """Bits of columns c .. c + 31 of row r of the base words (c >= 0), in bits 0..31."""
    w = c >> 5
    return ((base[r, w] | (base[r, w + 1] << 32)) >> (c & 31)) & 0xFFFFFFFF


@njit(cache=True)
def _refresh_bits(versions, coords, n, prob, tile_size, tx0, ty0, threshold, seen, base,
                  triple, words16, row_shift):
    """Repack every slot < n whose version is not seen[slot]; then seen[slot] = version."""
    rows = base.shape[0]
    field = (1 << 21) - 1
    for s in range(n):
        if seen[s] == versions[s]:
            continue
        seen[s] = versions[s]
        c0 = (coords[s, 0] - tx0) * tile_size
        r0 = (coords[s, 1] - ty0) * tile_size
        for lj in range(tile_size):
            row = r0 + lj
            src = prob[s, lj]
            if tile_size & 31 == 0:  # whole words (c0 is a multiple of 32 too)
                for q in range(tile_size >> 5):
                    v = np.int64(0)
                    for b in range(32):
                        v |= np.int64(src[32 * q + b] > threshold) << b
                    base[row, (c0 >> 5) + q] = v
                continue
            for li in range(tile_size):
                c = c0 + li
                w = c >> 5
                bit = np.int64(1) << (c & 31)
                if src[li] > threshold:
                    base[row, w] |= bit
                else:
                    base[row, w] &= ~bit
        # the triple words whose columns [16 w, 16 w + 21) meet the tile's, one row around it
        w_first = max((c0 - 20 + 15) >> 4, 0)
        w_last = min((c0 + tile_size - 1) >> 4, words16 - 1)
        for row in range(max(r0 - 1, 0), min(r0 + tile_size + 1, rows)):
            for w in range(w_first, w_last + 1):
                v = _run(base, row, 16 * w) & field
                v <<= 21
                if row > 0:
                    v |= _run(base, row - 1, 16 * w) & field
                if row + 1 < rows:
                    v |= (_run(base, row + 1, 16 * w) & field) << 42
                triple[(row << row_shift) + w] = v


@njit(cache=True)
def _match(ranges, scan_numbers, numbers, packed, origin, cell, gx, gy, gt):
    angle_min, angle_increment, range_min, range_limit = scan_numbers
    (sigma, kernel, lstep, astep, iterations, lsigma, threshold, free_ratio, free_check,
     max_evals, min_points, border) = numbers
    points = np.empty((ranges.shape[0], 2), dtype=np.float64)
    n = endpoints_kernel(ranges, angle_min, angle_increment, range_min, range_limit, points)
    cov = np.full((3, 3), np.inf)
    if n < min_points:
        return gx, gy, gt, 0.0, False, 0, cov
    # robot frame, structure of arrays: endpoints, and the vector free_ratio cells back from
    # each endpoint along its beam
    px = np.empty(n)
    py = np.empty(n)
    back_x = np.empty(n)
    back_y = np.empty(n)
    for k in range(n):
        px[k] = points[k, 0]
        py[k] = points[k, 1]
        r = math.hypot(px[k], py[k])
        f = min(free_ratio * cell, r) / r
        back_x[k] = -px[k] * f
        back_y[k] = -py[k] * f
    robot = (px, py, back_x, back_y)
    cur_beams = (np.empty(n), np.empty(n), np.empty(n), np.empty(n))  # current heading ...
    turn_beams = (np.empty(n), np.empty(n), np.empty(n), np.empty(n))  # ... a turn tried
    inv_cell = 1.0 / cell
    # d [cells] -> d^2 / sigma and d^2 / lsigma with d in metres
    k_sigma = cell * cell / sigma
    k_lsigma = cell * cell / lsigma
    no_hit = _NULL_LIKELIHOOD / lsigma  # gmapping's noHit
    # the branch-free 3 x 3 score: kernel 1, exp(-d^2 / sigma) within its polynomial's range
    # for d up to a shifted corner target (2 cells on both axes), free cells within +-2 cells
    fast = kernel == 1 and 8.0 * k_sigma <= 1.0 and free_ratio <= 1.5
    weights = (k_sigma, k_lsigma, no_hit)
    checks = (free_check, border)
    # every probed move and its likelihood, for the covariance (as gmapping's optimize(cov))
    moves = np.empty((max_evals + 7, 4))
    cur_x, cur_y, cur_t = gx, gy, gt
    ox, oy = origin
    _rotate(robot, n, cur_t, inv_cell, cur_beams)
    cur, cur_l, matched = _score(cur_beams, n, cur_x * inv_cell - ox, cur_y * inv_cell - oy,
                                 packed, kernel, checks, fast, weights)
    moves[0, 0], moves[0, 1], moves[0, 2], moves[0, 3] = cur_x, cur_y, cur_t, cur_l
    evals = 1
    best = -1.0
    ldelta, adelta = lstep, astep
    refinement = 0
    finished = True
    came = -1  # the move that led to the current pose, at the current step sizes
    while True:
        if best >= cur:
            refinement += 1
            ldelta *= 0.5
            adelta *= 0.5
            came = -1
        best = cur
        bx, by, bt = cur_x, cur_y, cur_t
        chosen = -1
        for move in range(6):  # front, back, left, right, turn left, turn right
            if came >= 0 and move == came ^ 1:
                continue  # straight back to the last pose: scored already, and lower
            lx, ly, lt = cur_x, cur_y, cur_t
            if move == 0:
                lx += ldelta
            elif move == 1:
                lx -= ldelta
            elif move == 2:
                ly -= ldelta
            elif move == 3:
                ly += ldelta
            elif move == 4:
                lt += adelta
            else:
                lt -= adelta
            ux, uy = lx * inv_cell - ox, ly * inv_cell - oy
            if move < 4:  # translations share the current heading's rotation
                s, lk, c = _score(cur_beams, n, ux, uy, packed, kernel, checks, fast,
                                  weights)
            else:
                _rotate(robot, n, lt, inv_cell, turn_beams)
                s, lk, c = _score(turn_beams, n, ux, uy, packed, kernel, checks, fast,
                                  weights)
            moves[evals, 0], moves[evals, 1], moves[evals, 2], moves[evals, 3] = lx, ly, lt, lk
            evals += 1
            if s > cur:
                cur = s
                bx, by, bt = lx, ly, lt
                matched = c
                chosen = move
        came = chosen
        if bt != cur_t:
            _rotate(robot, n, bt, inv_cell, cur_beams)
        cur_x, cur_y, cur_t = bx, by, bt
        if not (cur > best or refinement < iterations):
            break
        if evals + 6 > max_evals:
            finished = False
            break
    _moves_covariance(moves, evals, ldelta, adelta, cov)
    t = wrap_angle_s(cur_t)
    converged = finished and 2 * matched >= n
    return cur_x, cur_y, t, best, converged, evals, cov


@njit(cache=True, fastmath=True, _nrt=False)
def _rotate(robot, n, t, inv_cell, beams):
    """For heading t, in cells along the map axes: the endpoints (ex, ey) and the back
    vectors to their free points (fx, fy). Shared by every move with that heading."""
    px, py, bx, by = robot
    ex, ey, fx, fy = beams
    c, s = math.cos(t), math.sin(t)
    for k in range(n):
        ex[k] = (c * px[k] - s * py[k]) * inv_cell
        ey[k] = (s * px[k] + c * py[k]) * inv_cell
        fx[k] = (c * bx[k] - s * by[k]) * inv_cell
        fy[k] = (s * bx[k] + c * by[k]) * inv_cell


@njit(cache=True, _nrt=False)
def _score(beams, n, ux0, uy0, packed, kernel, checks, fast, weights):
    """gmapping's likelihoodAndScore with the pose at (ux0, uy0) [cells from the packed map's
    origin] and its heading baked into beams: (score, likelihood, matched beams).
    Endpoints within kernel + 3 cells of the packed box's edge count as unmatched (outside
    the tile index box every cell is unknown anyway)."""
    base, triple, row_shift, rows, cols = packed
    ex, ey, fx, fy = beams
    k_sigma, k_lsigma, no_hit = weights
    free_check, border = checks
    if fast:
        if border:  # separate instances: without the border the third read and the
            # moved targets compile away (~40% of the time)
            return _score_kernel1(ex, ey, fx, fy, n, ux0, uy0, triple, row_shift, rows, cols,
                                  free_check, True, k_sigma, k_lsigma, no_hit)
        return _score_kernel1(ex, ey, fx, fy, n, ux0, uy0, triple, row_shift, rows, cols,
                              free_check, False, k_sigma, k_lsigma, no_hit)
    return _score_any(ex, ey, fx, fy, n, ux0, uy0, base, rows, cols, kernel, free_check,
                      border, k_sigma, k_lsigma, no_hit)


# the bits of a 3 x 3 block in a triple word shifted to its first column
_BLOCK = 0x7 | 0x7 << 21 | 0x7 << 42


@njit(cache=True, inline="always")
def _candidate(block, behind, bit, d2_centre, d2_shifted):
    """Squared distance to the candidate at `bit` of a 3 x 3 block: to its centre, or to the
    shifted target if the cell behind it is occupied; 1e30 if it is not a candidate."""
    if (block >> bit) & 1 == 0:
        return 1e30
    return d2_shifted if (behind >> bit) & 1 else d2_centre


@njit(cache=True, fastmath=True, _nrt=False)
def _score_kernel1(ex, ey, fx, fy, n, ux0, uy0, triple, row_shift, rows, cols, free_check,
                   border, k_sigma, k_lsigma, no_hit):
    """_score for kernel 1, branch-free so that LLVM vectorises it (with gathers): a beam's
    3 x 3 candidates, their free cells and the cells behind them are three reads of the
    triple words, the nearest target a min over nine masked squared distances, the exp a
    polynomial (the caller guarantees d^2 / sigma <= 1 for d up to 2 cells on both axes)."""
    pad = 3.0
    last_row = rows - pad
    last_col = cols - pad
    unmatched = 1e30
    score = 0.0
    likelihood = 0.0
    matched = 0
    for k in range(n):
        ux = ux0 + ex[k]
        uy = uy0 + ey[k]
        inside = (ux >= pad) & (uy >= pad) & (ux < last_col) & (uy < last_row)
        ux = min(max(ux, pad), last_col)  # keeps the reads in the box; outside is unmatched
        uy = min(max(uy, pad), last_row)
        hi = np.int64(ux)  # ux > 0: truncation is floor
        hj = np.int64(uy)
        dx = ux - hi - 0.5  # endpoint relative to its cell's centre [cells]
        dy = uy - hj - 0.5
        # the free point's cell minus the endpoint's, within +-2 (the caller guarantees
        # free_cell_ratio <= 1.5; ux + fx > 0: truncation is floor). The candidates' free
        # cells are the 3 x 3 block shifted by it, the cells behind them the block shifted
        # the other way
        oi = np.int64(ux + fx[k]) - hi
        oj = np.int64(uy + fy[k]) - hj
        c0 = hi - 1
        f0 = c0 + oi
        g0 = c0 - oi
        block = (triple[(hj << row_shift) + (c0 >> 4)] >> (c0 & 15)) & _BLOCK
        free = triple[((hj + oj) << row_shift) + (f0 >> 4)] >> (f0 & 15)
        behind = triple[((hj - oj) << row_shift) + (g0 >> 4)] >> (g0 & 15) if border else 0
        block &= ~free if free_check else block
        # a candidate with an occupied cell behind it: its target moves half a cell away
        # from the sensor on each axis the free cell's offset has (see the module docstring)
        sx = 0.5 * min(max(np.float64(oi), -1.0), 1.0)
        sy = 0.5 * min(max(np.float64(oj), -1.0), 1.0)
        a0 = (dx + 1.0) * (dx + 1.0)
        a1 = dx * dx
        a2 = (dx - 1.0) * (dx - 1.0)
        b0 = (dy + 1.0) * (dy + 1.0)
        b1 = dy * dy
        b2 = (dy - 1.0) * (dy - 1.0)
        p0 = (dx + 1.0 + sx) * (dx + 1.0 + sx)
        p1 = (dx + sx) * (dx + sx)
        p2 = (dx - 1.0 + sx) * (dx - 1.0 + sx)
        q0 = (dy + 1.0 + sy) * (dy + 1.0 + sy)
        q1 = (dy + sy) * (dy + sy)
        q2 = (dy - 1.0 + sy) * (dy - 1.0 + sy)
        d2 = unmatched
        d2 = min(d2, _candidate(block, behind, 0, a0 + b0, p0 + q0))
        d2 = min(d2, _candidate(block, behind, 1, a1 + b0, p1 + q0))
        d2 = min(d2, _candidate(block, behind, 2, a2 + b0, p2 + q0))
        d2 = min(d2, _candidate(block, behind, 21, a0 + b1, p0 + q1))
        d2 = min(d2, _candidate(block, behind, 22, a1 + b1, p1 + q1))
        d2 = min(d2, _candidate(block, behind, 23, a2 + b1, p2 + q1))
        d2 = min(d2, _candidate(block, behind, 42, a0 + b2, p0 + q2))
        d2 = min(d2, _candidate(block, behind, 43, a1 + b2, p1 + q2))
        d2 = min(d2, _candidate(block, behind, 44, a2 + b2, p2 + q2))
        hit = inside & (d2 < unmatched)
        # exp(v), -1 <= v <= 0: (degree-5 Taylor of exp(v / 4))^4, relative error < 2e-6
        u = d2 * (-0.25 * k_sigma)
        e = 1.0 + u * (1.0 + u * (0.5 + u * (1.0 / 6.0 + u * (1.0 / 24.0 + u * (1.0 / 120.0)))))
        e = e * e
        score += e * e if hit else 0.0
        likelihood += -d2 * k_lsigma if hit else no_hit
        matched += 1 if hit else 0
    return score, likelihood, matched


@njit(cache=True)
def _score_any(ex, ey, fx, fy, n, ux0, uy0, base, rows, cols, kernel, free_check, border,
               k_sigma, k_lsigma, no_hit):
    """_score for any kernel (2k + 1 <= 32), scalar: the 2k + 1 rows of candidates, their
    free cells and the cells behind them come as bit runs of the base words."""
    pad = kernel + 3
    last_row = rows - pad
    last_col = cols - pad
    span = 2 * kernel + 1
    run_mask = (1 << span) - 1
    unmatched = 1e30
    score = 0.0
    likelihood = 0.0
    matched = 0
    for k in range(n):
        ux = ux0 + ex[k]
        uy = uy0 + ey[k]
        if ux < pad or uy < pad or ux >= last_col or uy >= last_row:
            likelihood += no_hit
            continue
        hi = int(ux)  # ux > 0: truncation is floor
        hj = int(uy)
        dx = ux - hi - 0.5  # endpoint relative to its cell's centre [cells]
        dy = uy - hj - 0.5
        # the free point's cell minus the endpoint's (ux + fx > 0: truncation is floor)
        oi = int(ux + fx[k]) - hi
        oj = int(uy + fy[k]) - hj
        if abs(oi) > 2 or abs(oj) > 2:
            likelihood += no_hit  # beyond the packed box's margin
            continue
        sx = 0.5 * min(max(oi, -1), 1)  # the shifted target (see _score_kernel1)
        sy = 0.5 * min(max(oj, -1), 1)
        best = unmatched
        c0 = hi - kernel
        for r in range(span):
            cj = hj - kernel + r
            run = _run(base, cj, c0) & run_mask
            if free_check and run != 0:
                run &= ~_run(base, cj + oj, c0 + oi)
            if run == 0:
                continue
            behind = _run(base, cj - oj, c0 - oi) if border else 0
            for q in range(span):
                if (run >> q) & 1:
                    shifted = (behind >> q) & 1
                    dq = dx - (q - kernel) + shifted * sx
                    dr = dy - (r - kernel) + shifted * sy
                    best = min(best, dq * dq + dr * dr)
        if best < unmatched:
            score += _exp_nonpositive(-best * k_sigma)
            likelihood -= best * k_lsigma
            matched += 1
        else:
            likelihood += no_hit
    return score, likelihood, matched


@njit(cache=True, inline="always")
def _exp_nonpositive(v):
    """exp(v), v <= 0: a 4th-order Taylor series for v > -0.25 (error < 1e-5; kernel 1 with
    sigma 0.05 at 5 cm cells keeps v > -0.12), math.exp below. exp was a fifth of the
    score's time."""
    if v > -0.25:
        return 1.0 + v * (1.0 + v * (0.5 + v * (1.0 / 6.0 + v * (1.0 / 24.0))))
    return math.exp(v)


@njit(cache=True)
def _moves_covariance(moves, count, ldelta, adelta, cov):
    """Likelihood-weighted covariance of the probed moves (gmapping's optimize(mean, cov)),
    plus the final step sizes squared on the diagonal: with hundreds of beams the weights
    concentrate on one move, and the search resolution is then the honest uncertainty."""
    lmax = -math.inf
    for k in range(count):
        lmax = max(lmax, moves[k, 3])
    w = np.empty(count)
    acc = 0.0
    mx = my = mt = 0.0
    for k in range(count):
        w[k] = math.exp(moves[k, 3] - lmax)
        acc += w[k]
        mx += w[k] * moves[k, 0]
        my += w[k] * moves[k, 1]
        mt += w[k] * moves[k, 2]
    mx /= acc
    my /= acc
    mt /= acc
    cov[:, :] = 0.0
    for k in range(count):
        d = (moves[k, 0] - mx, moves[k, 1] - my,
             wrap_angle_s(moves[k, 2] - mt))
        for a in range(3):
            for b in range(3):
                cov[a, b] += w[k] * d[a] * d[b] / acc
    cov[0, 0] += ldelta * ldelta
    cov[1, 1] += ldelta * ldelta
    cov[2, 2] += adelta * adelta
