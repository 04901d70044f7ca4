"""Single-particle gMapping scan matcher: gmapping's ScanMatcher::optimize hill climbing.

From the guess, try the six moves +-x, +-y, +-theta by (lstep, astep); take the best if it
raises the score, otherwise halve both steps; stop once the steps were halved `iterations`
times and no move helps. The score (gmapping's `score()`) sums over the hit beams
exp(-d^2 / sigma), d the distance from the endpoint to the centre of the nearest occupied cell
in the (2k+1)^2 kernel around it whose "free cell" is not occupied (a wall seen from the right
side). As in gmapping, the free cell of a candidate is the candidate shifted by the offset
between the cell of the point free_cell_ratio cells back along the beam and the endpoint's
cell. (Upstream computes that offset with world2map() of a difference vector, which adds the
map's centre offset, so in ROS gmapping the test usually reads a cell far outside the map and
passes; we do what the code means. free_cell_check=False drops the test.) gmapping measures d
to the mean of the hits accumulated in the cell; our map keeps no such mean, so the cell
centre stands in for it. The map read is the finest level's probability pool: occupied
means p > occupied_threshold (unknown 0.5 is not occupied).

Speed: the occupancy of the window the scan can reach is packed once per call into 64-bit
row words, so each of the ~60-100 score evaluations reads a (2k+1)-bit run per kernel row
instead of (2k+1)^2 cells from tiles, and a heading's rotated endpoints are shared by the
four translation moves.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from protocol.messages import Scan

from .config import GMappingConfig
from .grid import TileStore
from .matching import MatchResult, matcher_inputs
from .scan_points import endpoints_kernel, hit_limit

_DEFAULTS = GMappingConfig()
_NULL_LIKELIHOOD = -0.5  # gmapping's ScanMatcher::nullLikelihood
_WINDOW_MARGIN = 0.5  # [m] the hill climb may wander this far from the guess's endpoints


def match_gmapping(store: TileStore, scan: Scan, guess,
                   params: GMappingConfig = _DEFAULTS) -> MatchResult:
    """Hill-climb a scan against the finest level from a guess (x [m], y [m], theta [rad]).

    Returns the best pose, a covariance (gmapping's likelihood-weighted spread of the probed
    moves, floored by the final step sizes squared), gmapping's score, converged (finished
    before max_evaluations with at least half the endpoints matched) and the number of score
    evaluations.
    """
    grid = store.levels[0]
    gx, gy, gt, ranges = matcher_inputs(scan, guess, "match_gmapping")
    x, y, t, score, converged, evaluations, cov = _match(
        ranges, (float(scan.angle_min), float(scan.angle_increment), float(scan.range_min),
                 hit_limit(scan, params.usable_range)),
        _numbers(params), grid.index, grid.tx0, grid.ty0, grid.prob, grid.tile_size,
        grid.cell_size, gx, gy, gt)
    return MatchResult(pose=(x, y, t), covariance=cov, score=score, converged=converged,
                       iterations=evaluations)


@functools.lru_cache(maxsize=16)
def _numbers(p: GMappingConfig):
    """The config as the plain numbers the kernel takes (resolved once per config)."""
    return (float(p.sigma), int(p.kernel_size), float(p.lstep), float(p.astep),
            int(p.iterations), float(p.lsigma), float(p.occupied_threshold),
            float(p.free_cell_ratio), bool(p.free_cell_check), int(p.max_evaluations),
            int(p.min_points))


@njit(cache=True)
def _match(ranges, scan_numbers, numbers, index, tx0, ty0, pool, tile_size, cell, gx, gy, gt):
    angle_min, angle_increment, range_min, range_limit = scan_numbers
    (sigma, kernel, lstep, astep, iterations, lsigma, threshold, free_ratio, free_check,
     max_evals, min_points) = numbers
    points = np.empty((ranges.shape[0], 2), dtype=np.float64)
    n = endpoints_kernel(ranges, angle_min, angle_increment, range_min, range_limit, points)
    cov = np.full((3, 3), np.inf)
    if n < min_points:
        return gx, gy, gt, 0.0, False, 0, cov
    # free point: free_ratio cells back from the endpoint along the beam (robot frame)
    free = np.empty((n, 2))
    for k in range(n):
        r = math.hypot(points[k, 0], points[k, 1])
        f = max(r - free_ratio * cell, 0.0) / r
        free[k, 0] = points[k, 0] * f
        free[k, 1] = points[k, 1] * f
    occ, wi0, wj0, cols = _occupancy_bits(points, n, gx, gy, gt, index, tx0, ty0, pool, tile_size,
                                    cell, threshold, _WINDOW_MARGIN + kernel * cell)
    rows, words = occ.shape
    rot = np.empty((n, 2))  # for the current heading ...
    rot_free = np.empty((n, 2))
    rot_turn = np.empty((n, 2))  # ... and for a turn being tried
    rot_free_turn = np.empty((n, 2))
    inv_sigma = 1.0 / sigma
    inv_lsigma = 1.0 / lsigma
    # every probed move and its likelihood, for the covariance (as gmapping's optimize(cov))
    moves = np.empty((max_evals + 7, 4))
    cur_x, cur_y, cur_t = gx, gy, gt
    _rotate(points, free, n, cur_t, cell, rot, rot_free)
    window = (occ.ravel(), rows, words, cols, wi0, wj0)
    cur, cur_l, matched = _score(rot, rot_free, n, cur_x, cur_y, window, cell, kernel,
                                 free_check, inv_sigma, inv_lsigma)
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
            if move < 4:  # translations share the current heading's rotation
                s, lk, c = _score(rot, rot_free, n, lx, ly, window, cell, kernel, free_check,
                                  inv_sigma, inv_lsigma)
            else:
                _rotate(points, free, n, lt, cell, rot_turn, rot_free_turn)
                s, lk, c = _score(rot_turn, rot_free_turn, n, lx, ly, window, cell, kernel,
                                  free_check, inv_sigma, inv_lsigma)
            moves[evals, 0], moves[evals, 1], moves[evals, 2], moves[evals, 3] = lx, ly, lt, lk
            evals += 1
            if s > cur:
                cur = s
                bx, by, bt = lx, ly, lt
                matched = c
                chosen = move
        came = chosen
        if bt != cur_t:
            _rotate(points, free, n, bt, cell, rot, rot_free)
        cur_x, cur_y, cur_t = bx, by, bt
        if not (cur > best or refinement < iterations):
            break
        if evals + 6 > max_evals:
            finished = False
            break
    _moves_covariance(moves, evals, ldelta, adelta, cov)
    t = (cur_t + math.pi) % (2.0 * math.pi) - math.pi
    converged = finished and 2 * matched >= n
    return cur_x, cur_y, t, best, converged, evals, cov


@njit(cache=True)
def _occupancy_bits(points, n, x, y, t, index, tx0, ty0, pool, tile_size, cell, threshold,
                    margin):
    """Occupancy (p > threshold) of the window the endpoints can reach, bit-packed by rows:
    word w of a row holds columns [32 w, 32 w + 63) in bits 0..62 (overlapping, so any run
    of up to 30 bits starting at offset 1..32 lies in one word; int64 with bit 63 unused, so
    shifts stay logical and numba never mixes signed and unsigned). Returns (bits [rows,
    words] int64, i0, j0, cols) with (i0, j0) the cell index of the window's lower-left
    corner and cols its width in cells."""
    c, s = math.cos(t), math.sin(t)
    xmin = ymin = math.inf
    xmax = ymax = -math.inf
    for k in range(n):
        wx = x + c * points[k, 0] - s * points[k, 1]
        wy = y + s * points[k, 0] + c * points[k, 1]
        xmin, xmax = min(xmin, wx), max(xmax, wx)
        ymin, ymax = min(ymin, wy), max(ymax, wy)
    i0 = int(math.floor((xmin - margin) / cell))
    j0 = int(math.floor((ymin - margin) / cell))
    i1 = int(math.floor((xmax + margin) / cell))
    j1 = int(math.floor((ymax + margin) / cell))
    rows = j1 - j0 + 1
    words = (i1 - i0 + 1) // 32 + 2
    bits = np.zeros((rows, words), dtype=np.int64)
    # one byte per cell for a row (a vectorized compare), then 8 cells -> 8 bits at once by
    # the multiply trick: (bytes as uint64) * 0x0102040810204080 >> 56 gathers byte k's
    # low bit into bit k
    n_bytes = 4 * words + 8
    row = np.zeros(8 * n_bytes, dtype=np.uint8)
    row64 = row.view(np.uint64)
    packed = np.zeros(n_bytes, dtype=np.uint64)
    magic = np.uint64(0x0102040810204080)
    low63 = np.uint64(0x7FFFFFFFFFFFFFFF)
    for j in range(j0, j1 + 1):
        ty = j // tile_size
        r = ty - ty0
        if r < 0 or r >= index.shape[0]:
            continue
        lj = j - ty * tile_size
        row[:] = 0
        seen = False
        for tx in range(i0 // tile_size, i1 // tile_size + 1):
            col = tx - tx0
            if col < 0 or col >= index.shape[1]:
                continue
            slot = index[r, col]
            if slot < 0:
                continue
            seen = True
            base = tx * tile_size
            for i in range(max(i0, base), min(i1, base + tile_size - 1) + 1):
                row[i - i0] = pool[slot, lj, i - base] > threshold
        if not seen:
            continue
        for k in range(n_bytes):
            packed[k] = (row64[k] * magic) >> np.uint64(56)
        for w in range(words):  # word w = bytes 4w .. 4w + 7, bit 63 dropped
            v = np.uint64(0)
            for q in range(8):
                v |= packed[4 * w + q] << np.uint64(8 * q)
            bits[j - j0, w] = np.int64(v & low63)
    return bits, i0, j0, i1 - i0 + 1


@njit(cache=True)
def _rotate(points, free, n, t, cell, rot, rot_free):
    """For heading t, in cells along the map axes: the endpoints (rot) and the free points
    relative to them (rot_free), [n, 2]. Shared by every move with that heading."""
    c, s = math.cos(t), math.sin(t)
    inv_cell = 1.0 / cell
    for k in range(n):
        rot[k, 0] = (c * points[k, 0] - s * points[k, 1]) * inv_cell
        rot[k, 1] = (s * points[k, 0] + c * points[k, 1]) * inv_cell
        dx = free[k, 0] - points[k, 0]
        dy = free[k, 1] - points[k, 1]
        rot_free[k, 0] = (c * dx - s * dy) * inv_cell
        rot_free[k, 1] = (s * dx + c * dy) * inv_cell


@njit(cache=True)
def _score(rot, rot_free, n, x, y, window, cell, kernel, free_check, inv_sigma, inv_lsigma):
    """gmapping's likelihoodAndScore at (x, y) with the heading baked into rot / rot_free:
    (score, likelihood, matched beams). Per beam the (2k+1)^2 candidates around the
    endpoint's cell come as 2k+1 bit runs of the packed occupancy; only occupied candidates
    cost a free-cell test and a distance.
    Endpoints closer than kernel + 3 cells to the window's edge count as unmatched (the
    window has a margin for the climb to wander in)."""
    occ, rows, words, cols, wi0, wj0 = window  # see _occupancy_bits; occ flattened
    no_hit = _NULL_LIKELIHOOD * inv_lsigma
    pad = kernel + 3
    last_row = rows - pad
    last_col = cols - pad
    span = 2 * kernel + 1
    run_mask = (1 << span) - 1
    unmatched = 1e30
    mx2 = np.empty(span)  # per beam: squared x distance to each kernel column's centre
    # window-relative cell coordinates: inside the window they are >= 0, so truncation is
    # floor (no floor calls on the hot path)
    ux0 = x / cell - wi0
    uy0 = y / cell - wj0
    score = 0.0
    likelihood = 0.0
    matched = 0
    for k in range(n):
        ux = ux0 + rot[k, 0]
        uy = uy0 + rot[k, 1]
        if ux < pad or uy < pad or ux >= last_col or uy >= last_row:
            likelihood += no_hit
            continue
        hi = int(ux)
        hj = int(uy)
        ax = ux - hi  # in [0, 1)
        ay = uy - hj
        # the free cell's offset from the endpoint's cell (gmapping: pf = pr + ipfree);
        # ax + d > -2 for the back step d >= -1.5 cells, so truncation after +3 is floor
        oi = int(ax + rot_free[k, 0] + 3.0) - 3
        oj = int(ay + rot_free[k, 1] + 3.0) - 3
        if abs(oi) > 2 or abs(oj) > 2:
            likelihood += no_hit
            continue
        ox = (ax - 0.5) * cell  # endpoint relative to its cell's centre
        oy = (ay - 0.5) * cell
        c0 = hi - kernel
        w = (c0 - 1) >> 5
        off = c0 - (w << 5)
        f0 = c0 + oi  # the candidates' free cells: the same run, shifted by (oi, oj)
        fw = (f0 - 1) >> 5
        foff = f0 - (fw << 5)
        for q in range(span):
            dx = ox - (q - kernel) * cell
            mx2[q] = dx * dx
        best = unmatched
        for r in range(span):
            cj = hj - kernel + r
            # flat, unsigned index: 2-D indexing checks for negative indices on every read
            run = (occ[np.uint64(cj * words + w)] >> off) & run_mask
            if free_check:  # occupied, and its free cell not (seen from the right side)
                run &= ~(occ[np.uint64((cj + oj) * words + fw)] >> foff)
            if run == 0:
                continue
            dy = oy - (r - kernel) * cell
            dy2 = dy * dy
            for q in range(span):  # branch-free: the bit pattern defeats prediction
                best = min(best, mx2[q] + dy2 + ((run >> q) & 1 ^ 1) * unmatched)
        if best < unmatched:
            score += _exp_nonpositive(-best * inv_sigma)
            likelihood -= best * inv_lsigma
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
             (moves[k, 2] - mt + math.pi) % (2.0 * math.pi) - math.pi)
        for a in range(3):
            for b in range(3):
                cov[a, b] += w[k] * d[a] * d[b] / acc
    cov[0, 0] += ldelta * ldelta
    cov[1, 1] += ldelta * ldelta
    cov[2, 2] += adelta * adelta
