"""Single-particle gMapping scan matcher: gmapping's ScanMatcher::optimize hill climbing.

From the guess, try the six moves +-x, +-y, +-theta by (lstep, astep); take the best if it
raises the score, otherwise halve both steps; stop once the steps were halved `iterations`
times and no move helps. The score (gmapping's `score()`) sums over the hit beams
exp(-d^2 / sigma), d the distance from the endpoint to the centre of the nearest occupied cell
in the (2k+1)^2 kernel around it whose "free cell" -- the cell free_cell_ratio cells back along
the beam from it -- is not occupied (a wall seen from the right side). gmapping measures d to
the mean of the hits accumulated in the cell; our map keeps no such mean, so the cell centre
stands in for it. The map read is the finest level's probability pool: occupied means
p > occupied_threshold (unknown 0.5 is not occupied).

Speed: the occupancy of the window the scan can reach is copied once per call into a dense
uint8 grid, so each of the ~60-100 score evaluations reads plain bytes instead of tiles.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from protocol.messages import Scan

from .config import GMappingConfig
from .grid import TileStore
from .matching import MatchResult
from .scan_points import endpoints_kernel, hit_limit

_DEFAULTS = GMappingConfig()
_NULL_LIKELIHOOD = -0.5  # gmapping's ScanMatcher::nullLikelihood
_WINDOW_MARGIN = 1.0  # [m] the hill climb may wander this far from the guess's endpoints


def match_gmapping(store: TileStore, scan: Scan, guess,
                   params: GMappingConfig = _DEFAULTS) -> MatchResult:
    """Hill-climb a scan against the finest level from a guess (x [m], y [m], theta [rad]).

    Returns the best pose, a covariance (gmapping's likelihood-weighted spread of the probed
    moves, floored by the final step sizes squared), gmapping's score, converged (finished
    before max_evaluations with at least half the endpoints matched) and the number of score
    evaluations.
    """
    grid = store.levels[0]
    ranges = scan.ranges
    if ranges.dtype != np.float32 or not ranges.flags.c_contiguous:
        ranges = np.ascontiguousarray(ranges, dtype=np.float32)
    x, y, t, score, converged, evaluations, cov = _match(
        ranges, (float(scan.angle_min), float(scan.angle_increment), float(scan.range_min),
                 hit_limit(scan, params.usable_range)),
        _numbers(params), grid.index, grid.tx0, grid.ty0, grid.prob, grid.tile_size,
        grid.cell_size, float(guess[0]), float(guess[1]), float(guess[2]))
    return MatchResult(pose=(x, y, t), covariance=cov, score=score, converged=converged,
                       iterations=evaluations)


@functools.lru_cache(maxsize=16)
def _numbers(p: GMappingConfig):
    """The config as the plain numbers the kernel takes (resolved once per config)."""
    return (float(p.sigma), int(p.kernel_size), float(p.lstep), float(p.astep),
            int(p.iterations), float(p.lsigma), float(p.occupied_threshold),
            float(p.free_cell_ratio), int(p.max_evaluations), int(p.min_points))


@njit(cache=True)
def _match(ranges, scan_numbers, numbers, index, tx0, ty0, pool, tile_size, cell, gx, gy, gt):
    angle_min, angle_increment, range_min, range_limit = scan_numbers
    (sigma, kernel, lstep, astep, iterations, lsigma, threshold, free_ratio, max_evals,
     min_points) = numbers
    points = np.empty((ranges.shape[0], 2), dtype=np.float64)
    n = endpoints_kernel(ranges, angle_min, angle_increment, range_min, range_limit, points)
    cov = np.full((3, 3), np.inf)
    if n < min_points:
        return gx, gy, gt, 0.0, False, 0, cov
    # free point: free_ratio cells back from the endpoint along the beam (robot frame)
    free = np.empty((n, 2))
    back = free_ratio * cell
    for k in range(n):
        r = math.hypot(points[k, 0], points[k, 1])
        f = max(r - back, 0.0) / r
        free[k, 0] = points[k, 0] * f
        free[k, 1] = points[k, 1] * f
    occ, wi0, wj0 = _occupancy_window(points, n, gx, gy, gt, index, tx0, ty0, pool, tile_size,
                                      cell, threshold, _WINDOW_MARGIN + kernel * cell)
    inv_sigma = 1.0 / sigma
    inv_lsigma = 1.0 / lsigma
    # every probed move and its likelihood, for the covariance (as gmapping's optimize(cov))
    moves = np.empty((max_evals + 7, 4))
    cur_x, cur_y, cur_t = gx, gy, gt
    cur, cur_l, matched = _score(points, free, n, cur_x, cur_y, cur_t, occ, wi0, wj0, cell,
                                 kernel, inv_sigma, inv_lsigma)
    moves[0, 0], moves[0, 1], moves[0, 2], moves[0, 3] = cur_x, cur_y, cur_t, cur_l
    evals = 1
    best = -1.0
    ldelta, adelta = lstep, astep
    refinement = 0
    finished = True
    while True:
        if best >= cur:
            refinement += 1
            ldelta *= 0.5
            adelta *= 0.5
        best = cur
        bx, by, bt = cur_x, cur_y, cur_t
        for move in range(6):  # front, back, left, right, turn left, turn right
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
            s, lk, c = _score(points, free, n, lx, ly, lt, occ, wi0, wj0, cell, kernel,
                              inv_sigma, inv_lsigma)
            moves[evals, 0], moves[evals, 1], moves[evals, 2], moves[evals, 3] = lx, ly, lt, lk
            evals += 1
            if s > cur:
                cur = s
                bx, by, bt = lx, ly, lt
                matched = c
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
def _occupancy_window(points, n, x, y, t, index, tx0, ty0, pool, tile_size, cell, threshold,
                      margin):
    """uint8 grid (1 = occupied) of the cells the endpoints can reach, rows = y, and the cell
    index (i0, j0) of its lower-left corner."""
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
    occ = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=np.uint8)
    # copy tile by tile: one index lookup per tile, contiguous rows inside it
    for ty in range(j0 // tile_size, j1 // tile_size + 1):
        r = ty - ty0
        if r < 0 or r >= index.shape[0]:
            continue
        for tx in range(i0 // tile_size, i1 // tile_size + 1):
            col = tx - tx0
            if col < 0 or col >= index.shape[1]:
                continue
            slot = index[r, col]
            if slot < 0:
                continue
            ja = max(j0, ty * tile_size)
            jb = min(j1, ty * tile_size + tile_size - 1)
            ia = max(i0, tx * tile_size)
            ib = min(i1, tx * tile_size + tile_size - 1)
            for j in range(ja, jb + 1):
                lj = j - ty * tile_size
                for i in range(ia, ib + 1):
                    if pool[slot, lj, i - tx * tile_size] > threshold:
                        occ[j - j0, i - i0] = 1
    return occ, i0, j0


@njit(cache=True)
def _score(points, free, n, x, y, t, occ, wi0, wj0, cell, kernel, inv_sigma, inv_lsigma):
    """gmapping's likelihoodAndScore at pose (x, y, t): (score, likelihood, matched beams).
    Endpoints closer than kernel + 3 cells to the window's edge count as unmatched, which lets
    the kernel loop read the flattened window with unchecked unsigned indices (~40% faster
    than 2-D indexing, which checks for negative indices on every read)."""
    c, s = math.cos(t), math.sin(t)
    inv_cell = 1.0 / cell
    no_hit = _NULL_LIKELIHOOD * inv_lsigma
    pad = kernel + 3
    width = occ.shape[1]
    rows = occ.shape[0] - pad
    cols = width - pad
    flat = occ.ravel()
    unmatched = 1e30
    score = 0.0
    likelihood = 0.0
    matched = 0
    for k in range(n):
        hx = x + c * points[k, 0] - s * points[k, 1]
        hy = y + s * points[k, 0] + c * points[k, 1]
        fx = x + c * free[k, 0] - s * free[k, 1]
        fy = y + s * free[k, 0] + c * free[k, 1]
        # window-relative cells of the endpoint and of the free point's offset from it
        ux = hx * inv_cell
        uy = hy * inv_cell
        fux = math.floor(ux)
        fuy = math.floor(uy)
        hi = int(fux) - wi0
        hj = int(fuy) - wj0
        oi = int(math.floor(fx * inv_cell)) - wi0 - hi
        oj = int(math.floor(fy * inv_cell)) - wj0 - hj
        if not (hi >= pad and hj >= pad and hi < cols and hj < rows
                and abs(oi) < 3 and abs(oj) < 3):
            likelihood += no_hit
            continue
        ox = (ux - fux - 0.5) * cell  # endpoint relative to its cell's centre
        oy = (uy - fuy - 0.5) * cell
        centre = hj * width + hi
        free_offset = oj * width + oi
        best = unmatched
        for dj in range(-kernel, kernel + 1):
            my = oy - dj * cell
            row = centre + dj * width
            for di in range(-kernel, kernel + 1):
                q = row + di
                # occupied, and its free cell is not (seen from the right side)
                if flat[np.uint64(q)] > flat[np.uint64(q + free_offset)]:
                    mx = ox - di * cell
                    best = min(best, mx * mx + my * my)
        if best < unmatched:
            score += math.exp(-best * inv_sigma)
            likelihood -= best * inv_lsigma
            matched += 1
        else:
            likelihood += no_hit
    return score, likelihood, matched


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
