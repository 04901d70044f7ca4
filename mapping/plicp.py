"""Scan-to-scan point-to-line ICP (after Censi's PLICP, ICRA 2008): fake odometry (paper 4.2).

Each iteration pairs every current point, moved by the current estimate, with its nearest
reference point j1 and the closer of j1's scan neighbours j2 (so the reference points must be
in beam order), and minimises the squared distances to the lines (j1, j2). Censi solves that
step exactly with a Lagrange multiplier; here it is linearized in the angle and iterated
(Gauss-Newton), which reaches the same minimum for the small steps ICP takes once the
correspondences settle. Correspondences farther than max_correspondence_dist and the worst
(1 - keep_fraction) of the rest are dropped as outliers. Nearest neighbours come from a
uniform grid over the reference points (cell = max_correspondence_dist), O(n) per iteration.
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.se2 import wrap_angle_s

_MIN_PAIRS = 6


def plicp(ref_points: np.ndarray, cur_points: np.ndarray, guess=(0.0, 0.0, 0.0),
          max_iterations: int = 30, max_correspondence_dist: float = 0.3,
          keep_fraction: float = 0.9, epsilon_xy: float = 1e-5, epsilon_theta: float = 1e-6):
    """Pose T (x [m], y [m], theta [rad]) of the current scan's frame in the reference scan's
    frame, such that ref ~ T (+) cur; points are [n, 2] metres in their own sensor frames,
    the reference in beam order. Returns (T, converged, n_inliers, rms [m] point-to-line).
    converged: the step fell below epsilon_xy / epsilon_theta within max_iterations with at
    least 6 inlier pairs."""
    ref = np.ascontiguousarray(ref_points, dtype=np.float64).reshape(-1, 2)
    cur = np.ascontiguousarray(cur_points, dtype=np.float64).reshape(-1, 2)
    x, y, t, converged, n_in, rms = _plicp(
        ref, cur, float(guess[0]), float(guess[1]), float(guess[2]), int(max_iterations),
        float(max_correspondence_dist), float(keep_fraction), float(epsilon_xy),
        float(epsilon_theta))
    return (x, y, t), converged, n_in, rms


@njit(cache=True)
def _plicp(ref, cur, x, y, t, max_iterations, max_dist, keep_fraction, eps_xy, eps_t):
    n_ref = ref.shape[0]
    n_cur = cur.shape[0]
    if n_ref < 2 or n_cur < _MIN_PAIRS:
        return x, y, t, False, 0, math.inf
    order, starts, gx0, gy0, nx, ny = _build_grid(ref, max_dist)
    normals = np.empty((n_cur, 2))
    anchors = np.empty((n_cur, 2))
    errors = np.empty(n_cur)
    ok = np.zeros(n_cur, dtype=np.bool_)
    converged = False
    n_in = 0
    rms = math.inf
    for _ in range(max_iterations):
        c, s = math.cos(t), math.sin(t)
        n_pairs = 0
        for k in range(n_cur):
            qx = x + c * cur[k, 0] - s * cur[k, 1]
            qy = y + s * cur[k, 0] + c * cur[k, 1]
            ok[k] = False
            j1 = _nearest(ref, order, starts, gx0, gy0, nx, ny, max_dist, qx, qy)
            if j1 < 0:
                continue
            j2 = _line_partner(ref, j1, qx, qy, max_dist)
            if j2 < 0:
                continue
            lx = ref[j2, 0] - ref[j1, 0]
            ly = ref[j2, 1] - ref[j1, 1]
            ln = math.hypot(lx, ly)
            normals[k, 0] = -ly / ln
            normals[k, 1] = lx / ln
            anchors[k, 0] = ref[j1, 0]
            anchors[k, 1] = ref[j1, 1]
            errors[k] = abs(normals[k, 0] * (qx - ref[j1, 0]) + normals[k, 1] * (qy - ref[j1, 1]))
            ok[k] = True
            n_pairs += 1
        if n_pairs < _MIN_PAIRS:
            return x, y, t, False, n_pairs, math.inf
        limit = _trim_limit(errors, ok, n_pairs, keep_fraction)
        # Gauss-Newton on e_k = n_k . (R p_k + t - a_k), linearized in theta
        h = np.zeros((3, 3))
        g = np.zeros(3)
        n_in = 0
        sse = 0.0
        for k in range(n_cur):
            if not ok[k] or errors[k] > limit:
                continue
            px = c * cur[k, 0] - s * cur[k, 1]
            py = s * cur[k, 0] + c * cur[k, 1]
            nx_, ny_ = normals[k, 0], normals[k, 1]
            e = nx_ * (x + px - anchors[k, 0]) + ny_ * (y + py - anchors[k, 1])
            jac = (nx_, ny_, nx_ * -py + ny_ * px)
            for a in range(3):
                g[a] += jac[a] * e
                for b in range(3):
                    h[a, b] += jac[a] * jac[b]
            sse += e * e
            n_in += 1
        rms = math.sqrt(sse / max(n_in, 1))
        if n_in < _MIN_PAIRS:
            return x, y, t, False, n_in, rms
        for a in range(3):
            h[a, a] += 1e-9  # keeps a corridor (unconstrained along it) solvable
        solved, sx, sy, st = _solve3(h, g)
        if not solved:
            return x, y, t, False, n_in, rms
        x += sx
        y += sy
        t += st
        if math.hypot(sx, sy) < eps_xy and abs(st) < eps_t:
            converged = True
            break
    t = wrap_angle_s(t)
    return x, y, t, converged, n_in, rms


@njit(cache=True)
def _solve3(h, g):
    """(ok, x) with h x = -g for a symmetric 3x3 h (Cramer; np.linalg would cost ~15 s of
    compile time for this one call)."""
    a, b, c = h[0, 0], h[0, 1], h[0, 2]
    d, e, f = h[1, 1], h[1, 2], h[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    if not (abs(det) > 1e-300):
        return False, 0.0, 0.0, 0.0
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    r0, r1, r2 = -g[0] / det, -g[1] / det, -g[2] / det
    return (True, c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
            c02 * r0 + c12 * r1 + c22 * r2)


@njit(cache=True)
def _build_grid(ref, cell):
    """Counting-sort the reference points into a uniform grid: order[starts[c]:starts[c+1]]
    are the points of cell c = cy * nx + cx."""
    n = ref.shape[0]
    gx0 = ref[:, 0].min()
    gy0 = ref[:, 1].min()
    nx = int((ref[:, 0].max() - gx0) / cell) + 1
    ny = int((ref[:, 1].max() - gy0) / cell) + 1
    keys = np.empty(n, dtype=np.int64)
    counts = np.zeros(nx * ny + 1, dtype=np.int64)
    for k in range(n):
        keys[k] = int((ref[k, 1] - gy0) / cell) * nx + int((ref[k, 0] - gx0) / cell)
        counts[keys[k] + 1] += 1
    starts = np.cumsum(counts)
    fill = starts[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for k in range(n):
        order[fill[keys[k]]] = k
        fill[keys[k]] += 1
    return order, starts, gx0, gy0, nx, ny


@njit(cache=True)
def _nearest(ref, order, starts, gx0, gy0, nx, ny, max_dist, qx, qy):
    """Index of the reference point nearest to (qx, qy) within max_dist, or -1."""
    cx = int(math.floor((qx - gx0) / max_dist))
    cy = int(math.floor((qy - gy0) / max_dist))
    best = max_dist * max_dist
    found = -1
    for yy in range(max(cy - 1, 0), min(cy + 2, ny)):
        for xx in range(max(cx - 1, 0), min(cx + 2, nx)):
            c = yy * nx + xx
            for m in range(starts[c], starts[c + 1]):
                j = order[m]
                d = (ref[j, 0] - qx) ** 2 + (ref[j, 1] - qy) ** 2
                if d < best:
                    best = d
                    found = j
    return found


@njit(cache=True)
def _line_partner(ref, j1, qx, qy, max_gap):
    """The scan neighbour of j1 (j1 - 1 or j1 + 1) closer to q, if within max_gap of j1."""
    best = math.inf
    partner = -1
    for j in (j1 - 1, j1 + 1):
        if j < 0 or j >= ref.shape[0]:
            continue
        if (ref[j, 0] - ref[j1, 0]) ** 2 + (ref[j, 1] - ref[j1, 1]) ** 2 > max_gap * max_gap:
            continue
        d = (ref[j, 0] - qx) ** 2 + (ref[j, 1] - qy) ** 2
        if d < best:
            best = d
            partner = j
    return partner


@njit(cache=True)
def _trim_limit(errors, ok, n_pairs, keep_fraction):
    """The point-to-line error below which keep_fraction of the pairs lie."""
    vals = np.empty(n_pairs)
    m = 0
    for k in range(errors.shape[0]):
        if ok[k]:
            vals[m] = errors[k]
            m += 1
    vals.sort()
    idx = min(max(int(keep_fraction * n_pairs) - 1, 0), n_pairs - 1)
    return vals[idx] + 1e-12
