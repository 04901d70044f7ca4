"""Correlative scan matching for loop closure: multi-resolution branch and bound, then a
Gauss-Newton refinement (Olson 2009; Hess et al. 2016, Cartographer's
FastCorrelativeScanMatcher2D).

A `LikelihoodGrid` holds, per cell, how well an endpoint there agrees with a submap:
exp(-d^2 / (2 sigma^2)) with d the distance from the cell's centre to the nearest of the
submap's endpoints (a smooth score the refinement can differentiate). The search scores a pose
by the mean likelihood of the scan's endpoints, over a window of x, y (whole cells) and
theta (steps small enough that the farthest endpoint moves under a cell). Branch and bound
over the translations: a node covering 2^h x 2^h offsets is bounded by the precomputed grid
whose cell holds the max of the likelihood over the 2^h x 2^h cells above-right of it
(P_{h+1}(x) = max(P_h(x), P_h(x + 2^h)) per axis, exact), so the best leaf is found without
scoring every offset. Searching again with the best pose's neighbourhood excluded gives the
second hypothesis: a closure is only as good as its margin over it (a corridor scores the
same all along itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mrmap.protocol.kernel_cache import njit

from .errors import MappingError


class CorrelativeError(MappingError):
    """Bad input to the correlative matcher (no points, non-finite pose, bad window)."""


@dataclass(frozen=True)
class LikelihoodGrid:
    """values[row=y, col=x] in 0..1; the cell (i, j) has its lower-left corner at
    origin + (i, j) * resolution [m]; pyramid[h] is the max over 2^h x 2^h cells (h = 0 is
    values itself)."""

    values: np.ndarray
    origin: tuple[float, float]
    resolution: float
    pyramid: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class CorrelativeMatch:
    """pose: the refined pose (x [m], y [m], theta [rad]); score: mean likelihood of the
    endpoints at the branch-and-bound optimum (0..1); refined_score: the same at the refined
    pose (bilinear); second_score: the best score outside the exclusion neighbourhood of the
    optimum (0 if none reaches the pruning floor); candidates: poses whose bound or score
    was evaluated."""

    pose: tuple[float, float, float]
    score: float
    refined_score: float
    second_score: float
    candidates: int


def build_likelihood_grid(points_world: np.ndarray, resolution: float, sigma: float,
                          margin: float, depth: int) -> LikelihoodGrid:
    """A likelihood grid over the hit points [n, 2] (world frame, metres), padded by margin
    [m]; sigma [m] the falloff; depth: pyramid levels 0..depth."""
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        raise CorrelativeError("likelihood grid: no points")
    if not (resolution > 0.0 and sigma > 0.0 and margin >= 0.0 and depth >= 0):
        raise CorrelativeError(f"likelihood grid: bad resolution {resolution}, sigma {sigma}, "
                               f"margin {margin} or depth {depth}")
    lo = pts.min(axis=0) - margin
    hi = pts.max(axis=0) + margin
    cols = int(math.ceil((hi[0] - lo[0]) / resolution)) + 1
    rows = int(math.ceil((hi[1] - lo[1]) / resolution)) + 1
    # exact distance from each cell centre to the nearest point (a rasterized hit would
    # shift every wall by up to half a cell); beyond 4 sigma the likelihood is 0
    values = np.zeros((rows, cols), dtype=np.float32)
    _splat_likelihood(pts, float(lo[0]), float(lo[1]), float(resolution), float(sigma), values)
    pyramid = [values]
    for h in range(depth):
        pyramid.append(_max_pool_step(pyramid[-1], 1 << h))
    return LikelihoodGrid(values, (float(lo[0]), float(lo[1])), float(resolution),
                          tuple(pyramid))


def angular_step(points: np.ndarray, resolution: float) -> float:
    """The theta step [rad] that moves the farthest point [n, 2] (metres) by about one cell
    (Cartographer's rule: acos(1 - res^2 / (2 r^2)))."""
    r = float(np.max(np.hypot(points[:, 0], points[:, 1]))) if len(points) else 1.0
    r = max(r, resolution)
    return math.acos(max(-1.0, 1.0 - resolution * resolution / (2.0 * r * r)))


def match_correlative(grid: LikelihoodGrid, points: np.ndarray, guess, window_xy: float,
                      window_theta: float, min_score: float, exclude_xy: float,
                      exclude_theta: float, refine_iterations: int = 10,
                      ambiguity_ratio: float = 0.0) -> CorrelativeMatch:
    """The pose of a scan (endpoints [n, 2], robot frame, metres) in the grid, searched
    within guess (x [m], y [m], theta [rad]) +- window_xy [m] and +- window_theta [rad];
    poses scoring below min_score (0..1) are pruned. The second hypothesis is the best pose
    more than exclude_xy [m] or exclude_theta [rad] from the optimum; it is searched only
    above ambiguity_ratio x the best score when that exceeds min_score (a caller that refuses
    a match whose second scores >= that ratio x the best needs no more, and the higher floor
    prunes more bounds; below it second_score is 0). A result with score < min_score found
    nothing (its pose is the guess)."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        raise CorrelativeError("correlative match: no points")
    gx, gy, gt = (float(v) for v in guess)
    if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gt)):
        raise CorrelativeError(f"correlative match: guess {guess!r} is not finite")
    if not (window_xy >= 0.0 and window_theta >= 0.0):
        raise CorrelativeError("correlative match: negative window")
    res = grid.resolution
    step = angular_step(pts, res)
    n_theta = int(math.ceil(window_theta / step))
    thetas = gt + step * np.arange(-n_theta, n_theta + 1, dtype=np.float64)
    rotated = _rotated_cells(pts, thetas, gx, gy, grid.origin[0], grid.origin[1], res)
    n_xy = int(math.ceil(window_xy / res))
    depth = len(grid.pyramid) - 1
    blocks = (2 * n_xy) // (1 << depth) + 1
    stack = np.empty((len(thetas) * blocks * blocks + 4 * depth + 16, 4), dtype=np.int64)
    best, count = _branch_and_bound(grid.pyramid, rotated, n_xy, depth, min_score,
                                    -1, 0, 0, 0, 0, 0, stack)
    if best[0] < min_score:
        return CorrelativeMatch((gx, gy, gt), float(best[0]), 0.0, 0.0, int(count))
    k, ix, iy = int(best[1]), int(best[2]), int(best[3])
    ex_cells = int(math.ceil(exclude_xy / res))
    ex_steps = int(math.ceil(exclude_theta / step))
    # just below the ratio: a second exactly at it must still be found (it is refused)
    floor = max(min_score, float(np.nextafter(ambiguity_ratio * best[0], -np.inf)))
    second, count2 = _branch_and_bound(grid.pyramid, rotated, n_xy, depth, floor,
                                       k, ix, iy, ex_steps, ex_cells, 1, stack)
    coarse = (gx + ix * res, gy + iy * res, float(thetas[k]))
    refined = refine_pose(grid, pts, coarse, refine_iterations)
    refined_score = score_pose(grid, pts, refined)
    if refined_score < score_pose(grid, pts, coarse):
        refined, refined_score = coarse, score_pose(grid, pts, coarse)
    return CorrelativeMatch(refined, float(best[0]), float(refined_score),
                            float(max(second[0], 0.0)), int(count + count2))


def score_pose(grid: LikelihoodGrid, points: np.ndarray, pose) -> float:
    """Mean bilinear likelihood (0..1) of the endpoints [n, 2] (robot frame) at pose."""
    x, y, t = (float(v) for v in pose)
    return float(_score_bilinear(grid.values, grid.origin[0], grid.origin[1], grid.resolution,
                                 np.ascontiguousarray(points, dtype=np.float64), x, y, t))


def refine_pose(grid: LikelihoodGrid, points: np.ndarray, pose, iterations: int):
    """Gauss-Newton on sum (1 - L(T(pose) p))^2 with L the bilinear likelihood (the Hector
    step on the likelihood grid); pose (x [m], y [m], theta [rad])."""
    x, y, t = (float(v) for v in pose)
    out = _refine(grid.values, grid.origin[0], grid.origin[1], grid.resolution,
                  np.ascontiguousarray(points, dtype=np.float64), x, y, t, int(iterations))
    return (float(out[0]), float(out[1]), float(out[2]))


# -- kernels -------------------------------------------------------------------------------

# nogil: the center's loop-closure thread runs these (submaps, the search) beside its writer
# thread; holding the GIL they made every writer batch wait out the kernel call
_KERNEL = dict(cache=True, nogil=True)


@njit(**_KERNEL)
def _splat_likelihood(pts, ox, oy, res, sigma, out):
    """out[r, c] = max over points of exp(-d^2 / (2 sigma^2)), d [m] from the centre of cell
    (c, r) to the point, for the cells within 4 sigma of each point."""
    rows, cols = out.shape
    reach = int(math.ceil(4.0 * sigma / res))
    inv = 1.0 / (2.0 * sigma * sigma)
    for k in range(pts.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        ci = int(math.floor((px - ox) / res))
        cj = int(math.floor((py - oy) / res))
        for r in range(max(cj - reach, 0), min(cj + reach + 1, rows)):
            dy = oy + (r + 0.5) * res - py
            for c in range(max(ci - reach, 0), min(ci + reach + 1, cols)):
                dx = ox + (c + 0.5) * res - px
                v = math.exp(-(dx * dx + dy * dy) * inv)
                if v > out[r, c]:
                    out[r, c] = v


@njit(**_KERNEL)
def _max_pool_step(values, width):
    """out[r, c] = max(values[r..r+width, c..c+width] at the 4 corners (r|r+width, c|c+width)):
    one doubling of the 2^h window to 2^(h+1) (cells past the edge count as 0)."""
    rows, cols = values.shape
    tmp = np.zeros((rows, cols), dtype=np.float32)
    for r in range(rows):
        for c in range(cols):
            a = values[r, c]
            if c + width < cols and values[r, c + width] > a:
                a = values[r, c + width]
            tmp[r, c] = a
    out = np.zeros((rows, cols), dtype=np.float32)
    for r in range(rows):
        for c in range(cols):
            a = tmp[r, c]
            if r + width < rows and tmp[r + width, c] > a:
                a = tmp[r + width, c]
            out[r, c] = a
    return out


@njit(**_KERNEL)
def _rotated_cells(pts, thetas, gx, gy, ox, oy, res):
    """Cell indices [n_theta, n, 2] (col, row) of the endpoints rotated by each theta and
    translated to the guess: a candidate (k, ix, iy) puts point p at cell + (ix, iy)."""
    n = pts.shape[0]
    out = np.empty((thetas.shape[0], n, 2), dtype=np.int64)
    for k in range(thetas.shape[0]):
        c, s = math.cos(thetas[k]), math.sin(thetas[k])
        for i in range(n):
            wx = gx + c * pts[i, 0] - s * pts[i, 1]
            wy = gy + s * pts[i, 0] + c * pts[i, 1]
            out[k, i, 0] = int(math.floor((wx - ox) / res))
            out[k, i, 1] = int(math.floor((wy - oy) / res))
    return out


@njit(**_KERNEL)
def _bound(level, cells, k, ix, iy, width):
    """Mean of level[cell + (ix, iy)] over the endpoints of rotation k. level's cell holds
    the max over the width x width cells above-right of it; a cell left of (below) the grid
    whose window reaches into it takes column (row) 0's value, which covers that window."""
    rows, cols = level.shape
    n = cells.shape[1]
    acc = 0.0
    for i in range(n):
        c = cells[k, i, 0] + ix
        r = cells[k, i, 1] + iy
        if -width < c < 0:
            c = 0
        if -width < r < 0:
            r = 0
        if 0 <= c < cols and 0 <= r < rows:
            acc += level[r, c]
    return acc / n


@njit(**_KERNEL)
def _excluded(k, ix, iy, ek, eix, eiy, ex_steps, ex_cells):
    return (abs(k - ek) <= ex_steps and abs(ix - eix) <= ex_cells
            and abs(iy - eiy) <= ex_cells)


@njit(**_KERNEL)
def _branch_and_bound(pyramid, cells, n_xy, depth, min_score, ek, eix, eiy, ex_steps,
                      ex_cells, exclude, stack):
    """Best (score, k, ix, iy) over rotations k and offsets |ix|, |iy| <= n_xy [cells];
    with exclude=1 the leaves within (ex_steps, ex_cells) of (ek, eix, eiy) are skipped.
    Depth-first, children in order of their bound, pruned at the best score so far (and
    at min_score). Returns it and the number of bounds evaluated."""
    best = np.array([-1.0, 0.0, 0.0, 0.0])
    floor = min_score
    count = 0
    top = 0
    width = 1 << depth
    n_theta = cells.shape[0]
    # root nodes: every rotation x the 2^depth-wide blocks covering the window
    for k in range(n_theta):
        y0 = -n_xy
        while y0 <= n_xy:
            x0 = -n_xy
            while x0 <= n_xy:
                if top >= stack.shape[0]:
                    break
                stack[top, 0] = k
                stack[top, 1] = x0
                stack[top, 2] = y0
                stack[top, 3] = depth
                top += 1
                x0 += width
            y0 += width
    # bounds of the roots; visit best first by sorting them
    bounds = np.empty(top)
    for i in range(top):
        bounds[i] = _bound(pyramid[depth], cells, stack[i, 0], stack[i, 1], stack[i, 2],
                           width)
        count += 1
    order = np.argsort(bounds)  # ascending: the best ends on the top of the stack
    roots = stack[:top].copy()
    for i in range(top):
        stack[i] = roots[order[i]]
    scores = np.empty(stack.shape[0])
    for i in range(top):
        scores[i] = bounds[order[i]]
    child = np.empty((4, 4), dtype=np.int64)
    child_bound = np.empty(4)
    while top > 0:
        top -= 1
        k, x0, y0, h = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3]
        b = scores[top]
        if b <= floor or b <= best[0]:
            continue
        if h == 0:
            if x0 > n_xy or y0 > n_xy:
                continue
            if exclude == 1 and _excluded(k, x0, y0, ek, eix, eiy, ex_steps, ex_cells):
                continue
            best[0] = b
            best[1] = k
            best[2] = x0
            best[3] = y0
            continue
        half = 1 << (h - 1)
        m = 0
        for dy in range(2):
            for dx in range(2):
                cx, cy = x0 + dx * half, y0 + dy * half
                if cx > n_xy or cy > n_xy:
                    continue
                child[m, 0] = k
                child[m, 1] = cx
                child[m, 2] = cy
                child[m, 3] = h - 1
                child_bound[m] = _bound(pyramid[h - 1], cells, k, cx, cy, half)
                count += 1
                m += 1
        # insertion sort ascending, then push in that order: the best child is popped next
        for i in range(1, m):
            j = i
            while j > 0 and child_bound[j - 1] > child_bound[j]:
                child_bound[j - 1], child_bound[j] = child_bound[j], child_bound[j - 1]
                for q in range(4):
                    child[j - 1, q], child[j, q] = child[j, q], child[j - 1, q]
                j -= 1
        for i in range(m):
            if child_bound[i] > floor and child_bound[i] > best[0] and top < stack.shape[0]:
                stack[top] = child[i]
                scores[top] = child_bound[i]
                top += 1
    return best, count


@njit(**_KERNEL)
def _bilinear(values, ox, oy, res, wx, wy):
    """(value, d/dx, d/dy) of the grid at world (wx, wy) [m], cell values at cell centres."""
    rows, cols = values.shape
    u = (wx - ox) / res - 0.5
    v = (wy - oy) / res - 0.5
    i = int(math.floor(u))
    j = int(math.floor(v))
    if i < 0 or j < 0 or i + 1 >= cols or j + 1 >= rows:
        return 0.0, 0.0, 0.0
    fu, fv = u - i, v - j
    m00, m10 = values[j, i], values[j, i + 1]
    m01, m11 = values[j + 1, i], values[j + 1, i + 1]
    val = (1 - fv) * ((1 - fu) * m00 + fu * m10) + fv * ((1 - fu) * m01 + fu * m11)
    du = (1 - fv) * (m10 - m00) + fv * (m11 - m01)
    dv = (1 - fu) * (m01 - m00) + fu * (m11 - m10)
    return val, du / res, dv / res


@njit(**_KERNEL)
def _score_bilinear(values, ox, oy, res, pts, x, y, t):
    c, s = math.cos(t), math.sin(t)
    acc = 0.0
    for i in range(pts.shape[0]):
        wx = x + c * pts[i, 0] - s * pts[i, 1]
        wy = y + s * pts[i, 0] + c * pts[i, 1]
        acc += _bilinear(values, ox, oy, res, wx, wy)[0]
    return acc / max(pts.shape[0], 1)


@njit(**_KERNEL)
def _refine(values, ox, oy, res, pts, x, y, t, iterations):
    """Gauss-Newton steps on sum (1 - L)^2 (steps capped at a cell and 0.02 rad)."""
    out = np.array([x, y, t])
    for _ in range(iterations):
        c, s = math.cos(out[2]), math.sin(out[2])
        h = np.zeros((3, 3))
        g = np.zeros(3)
        for i in range(pts.shape[0]):
            px, py = pts[i, 0], pts[i, 1]
            wx = out[0] + c * px - s * py
            wy = out[1] + s * px + c * py
            val, dx, dy = _bilinear(values, ox, oy, res, wx, wy)
            dth = dx * (-s * px - c * py) + dy * (c * px - s * py)
            a0, a1, a2 = dx, dy, dth
            r = 1.0 - val
            g[0] += a0 * r
            g[1] += a1 * r
            g[2] += a2 * r
            h[0, 0] += a0 * a0
            h[0, 1] += a0 * a1
            h[0, 2] += a0 * a2
            h[1, 1] += a1 * a1
            h[1, 2] += a1 * a2
            h[2, 2] += a2 * a2
        h[1, 0] = h[0, 1]
        h[2, 0] = h[0, 2]
        h[2, 1] = h[1, 2]
        for d in range(3):
            h[d, d] += 1e-6 + 1e-3 * h[d, d]
        step = np.linalg.solve(h, g)
        norm = math.hypot(step[0], step[1])
        if norm > res:
            step[0] *= res / norm
            step[1] *= res / norm
        if abs(step[2]) > 0.02:
            step[2] = 0.02 if step[2] > 0 else -0.02
        out += step
        if norm < 1e-4 and abs(step[2]) < 1e-4:
            break
    return out
