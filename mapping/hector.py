"""Hector's scan matcher: Gauss-Newton on the interpolated occupancy map (Eq. 8-10).

For a pose x the endpoints S_i(x) of the scan should fall on occupied cells, M(S_i(x)) = 1
(Eq. 8). Each Gauss-Newton step solves H dx = sum_i A_i^T [1 - M(S_i(x))] with
A_i = grad M(S_i(x)) dS_i/dx and H = sum_i A_i^T A_i (Eq. 9, 10). It runs coarse to fine over
the store's levels (coarsest first), each level starting from the previous level's result.

Conventions follow hector_slam: the map read is the probability pool (0.5 unknown); a cell's
value sits at its centre, so in level-map units u = x / cell - 0.5 the value of cell i is at
u = i and M is the bilinear interpolation between the four surrounding centres. The whole
coarse-to-fine loop is one numba call; coarse level l uses every 2**l-th endpoint (it only
needs to land the estimate within a cell of the next level).

Odometry prior (HectorConfig.odometry_prior_*, off by default; deploy.replay turns it on for
the real logs): with a prediction x_hat the step solves (H + W) dx = g - W (x - x_hat), i.e.
each matched endpoint also costs ((x - x_hat) / sigma)^2 beside its (1 - M)^2. W scales with
the endpoints used, so the balance does not depend on the beam count or the coarse levels'
decimation. Where the map constrains the pose its H dwarfs W; along a corridor H is ~0 in
one direction and the odometry holds there (without it, hector slid up to 0.5 m per scan
along aces' corridors). W is reweighted per step by a Cauchy factor 1 / (1 + (offset /
scale)^2): odometry that the map puts far off (stale, or read at a jittered stamp while
turning) stops pulling, instead of dragging the match.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.messages import Scan
from mrmap.protocol.se2 import wrap_angle_s

from .config import HectorConfig
from .cycles import cycle_count
from .grid import TileStore
from .matching import MatchResult, matcher_inputs
from .scan_points import endpoints_kernel, hit_limit

_DEFAULTS = HectorConfig()
SCRATCH_ROWS = 10  # float64 scratch per beam: endpoints 2, level points 2, fractions and
# float32 points 2 (as 4 float32), cells 2 (as int64), corners 2 (as 4 float32): _work_views
_SETTLED_CELLS = 0.1  # a finest-level last step below this many cells ...
_SETTLED_ANGLE = 0.005  # [rad] ... and this angle counts as converged


def match_hector(store: TileStore, scan: Scan, guess,
                 params: HectorConfig = _DEFAULTS, prior=None) -> MatchResult:
    """Match a scan against the store's map from an initial guess (x [m], y [m], theta [rad]).

    prior: the odometry prediction x_hat (x [m], y [m], theta [rad]) the odometry prior of
    params (odometry_prior_*) pulls toward, or None for no prior (the plain Eq. 9 step).

    Returns the optimized pose, the covariance (sigma^2 H^-1 of the map term alone, in world
    units [m, rad] at the finest level, sigma^2 the mean squared residual), the score (mean
    interpolated occupancy of the endpoints at the finest level, 0..1), whether the finest
    level converged, and the number of Gauss-Newton steps taken over all levels.
    """
    return HectorMatcher(params).match(store, scan, guess, prior)


class HectorMatcher:
    """`match_hector` with its config resolved to plain numbers once: what a tracker calls
    for every scan (resolving the frozen config per call, i.e. hashing it, costs a few us)."""

    def __init__(self, params: HectorConfig = _DEFAULTS):
        self.params = params
        self._numbers = _numbers(params)
        self._prior_weights = _prior_weights(params)
        self._levels = _LevelArrays()
        # (angle_min, angle_increment, range_min, range_max) of the last scan
        self._scan_layout: tuple = (math.nan,) * 4
        self._scan_numbers: tuple = ()  # ... resolved for the kernel
        self._scratch = np.empty(0)  # the kernel's per-scan scratch (scratch_for)
        # per level (finest first), summed over every match: [0] cycle-counter ticks spent
        # (mapping.cycles), [1] Gauss-Newton steps; what a stage profile reads
        self.level_stats = np.zeros((2, 0), dtype=np.int64)

    def match(self, store: TileStore, scan: Scan, guess, prior=None,
              levels_used: int | None = None) -> MatchResult:
        """See `match_hector`. levels_used: only this many levels from the finest (1: the
        finest alone, a local refinement of the guess); None: all of them."""
        gx, gy, gt, ranges = matcher_inputs(scan, guess, "match_hector")
        if prior is None:
            anchor, weights = (gx, gy, gt), _NO_PRIOR
        else:
            anchor, weights = (float(prior[0]), float(prior[1]), float(prior[2])), \
                self._prior_weights
        indices, pools, origins, tile_size, cell_size = self._levels.of(store)
        if levels_used is not None:
            keep = max(1, levels_used)
            indices, pools, origins = indices[:keep], pools[:keep], origins[:keep]
        if scan.angle_min != self._scan_layout[0] or scan.angle_increment != \
                self._scan_layout[1] or scan.range_min != self._scan_layout[2] or \
                scan.range_max != self._scan_layout[3]:
            self._scan_layout = (scan.angle_min, scan.angle_increment, scan.range_min,
                                 scan.range_max)
            self._scan_numbers = _scan_numbers(scan)
        stats = self.level_stats
        if stats.shape[1] < len(indices):
            stats = self.level_stats = np.zeros((2, len(indices)), dtype=np.int64)
        x, y, t, score, converged, iterations, cov = _match_levels(
            ranges, self._scan_numbers, self._numbers, indices, pools, origins, tile_size,
            cell_size, gx, gy, gt, anchor, weights, stats, self.scratch_for(ranges.shape[0]))
        return MatchResult((x, y, t), cov, score, converged, iterations)

    def scratch_for(self, n_beams: int) -> np.ndarray:
        """The kernel's scratch for a scan of n_beams beams (SCRATCH_ROWS float64 per beam),
        kept between calls: allocating its eight arrays per scan was ~1 us of every match."""
        if self._scratch.shape[0] < SCRATCH_ROWS * n_beams:
            self._scratch = np.empty(SCRATCH_ROWS * n_beams, dtype=np.float64)
        return self._scratch


class _LevelArrays:
    """A store's per-level index, probability pool and origin as the kernel's tuples, rebuilt
    only when the store or a level's arrays change (LevelGrid.layout): building them is a
    few us of the per-scan Python."""

    def __init__(self):
        self._store: TileStore | None = None
        self._layouts: list[int] = []
        self._arrays: tuple = ()

    def of(self, store: TileStore) -> tuple:
        """(indices, pools, origins, tile_size, finest cell size [m]) of the store."""
        levels = store.levels
        layouts = [g.layout for g in levels]
        if store is not self._store or layouts != self._layouts:
            self._store, self._layouts = store, layouts
            self._arrays = (tuple([g.index for g in levels]), tuple([g.prob for g in levels]),
                            tuple([(g.tx0, g.ty0) for g in levels]), levels[0].tile_size,
                            levels[0].cell_size)
        return self._arrays


def _scan_numbers(scan: Scan):
    return (float(scan.angle_min), float(scan.angle_increment), float(scan.range_min),
            hit_limit(scan))


_NO_PRIOR = (0.0, 0.0, 0.0, 0.0)


@functools.lru_cache(maxsize=16)
def _prior_weights(params: HectorConfig) -> tuple[float, float, float, float]:
    """The odometry prior as plain numbers: per-endpoint information of translation [1/m^2]
    and angle [1/rad^2] (0: that part is off), and the inverse squared Cauchy scales
    [1/m^2], [1/rad^2] (0: a plain quadratic prior)."""
    def inv_sq(value: float) -> float:
        return 0.0 if not value > 0.0 else 1.0 / (float(value) * float(value))
    return (inv_sq(params.odometry_prior_translation), inv_sq(params.odometry_prior_angle),
            inv_sq(params.odometry_prior_translation_scale),
            inv_sq(params.odometry_prior_angle_scale))


@functools.lru_cache(maxsize=16)
def _numbers(params: HectorConfig):
    """The config as the plain numbers the kernel takes (resolved once per config)."""
    return (params.iterations_coarse, params.iterations_fine, float(params.max_angle_step),
            float(params.max_translation_step), float(params.convergence_translation),
            float(params.convergence_angle), bool(params.decimate_coarse), params.min_points)


@njit(cache=True)
def _match_levels(ranges, scan_numbers, numbers, indices, pools, origins, tile_size, resolution,
                  gx, gy, gt, prior, prior_weights, level_stats, scratch):
    """The whole coarse-to-fine match (see match_hector); adds each level's cycle-counter
    ticks and steps to level_stats[0, lv], level_stats[1, lv]. scratch: SCRATCH_ROWS float64
    per beam or more (HectorMatcher.scratch_for)."""
    points, n, work = _scan_work(ranges, scan_numbers, scratch)
    cov = np.full((3, 3), np.inf)
    x, y, t, score, converged, steps = _match_points(
        points, n, work, numbers, indices, pools, origins, np.int64(len(indices)), tile_size,
        resolution, gx, gy, gt, prior, prior_weights, level_stats, cov)
    return x, y, t, score, converged, steps, cov


@njit(cache=True)
def _scan_work(ranges, scan_numbers, scratch):
    """(endpoints [n, 2] [m] robot frame, n, the Gauss-Newton scratch for n points), all
    views into scratch (SCRATCH_ROWS float64 per beam or more): what every match of one
    scan shares."""
    angle_min, angle_increment, range_min, range_limit = scan_numbers
    beams = ranges.shape[0]
    points = scratch[:2 * beams].reshape((beams, 2))
    n = endpoints_kernel(ranges, angle_min, angle_increment, range_min, range_limit, points)
    return points, n, _work_views(scratch, beams)


@njit(cache=True)
def _match_points(points, n, work, numbers, indices, pools, origins, n_levels, tile_size,
                  resolution, gx, gy, gt, prior, prior_weights, level_stats, cov):
    """_match_levels on a scan's endpoints points[:n] (see _scan_work) from the guess (gx,
    gy, gt), on the finest n_levels levels of indices / pools / origins (an int64 count, not
    a shorter tuple: a tuple's length is part of its type, so a slice compiled this kernel a
    second time); writes the covariance into cov (left as it is when not computed); returns
    (x, y, theta, score, converged, steps)."""
    (iterations_coarse, iterations_fine, max_angle_step, max_translation_step,
     conv_translation, conv_angle, decimate_coarse, min_points) = numbers
    if n < min_points:
        return gx, gy, gt, 0.0, False, 0
    shift = _log2_or_minus1(tile_size)
    hess = np.zeros(6)  # H00 H01 H02 H11 H12 H22 of the last evaluation, level-map units
    grad = np.zeros(3)
    prior_x, prior_y, prior_t = prior
    info_translation, info_angle, cauchy_translation, cauchy_angle = prior_weights
    x, y, t = gx, gy, gt
    score = rss = 0.0
    used = total_steps = 0
    converged = False
    for lv in range(n_levels - 1, -1, -1):
        level_start = cycle_count()
        steps_before = total_steps
        cell = resolution * (1 << lv)
        m = _level_points(points, n, (1 << lv) if decimate_coarse else 1, 1.0 / cell, work)
        max_iter = iterations_fine if lv == 0 else iterations_coarse
        tx0, ty0 = origins[lv]
        u = x / cell - 0.5  # pose in level-map units (cell centres at integers)
        v = y / cell - 0.5
        # odometry prior in level-map units, per used endpoint (so the balance with the map
        # term does not depend on the beam count or the coarse levels' decimation)
        prior_u = prior_x / cell - 0.5
        prior_v = prior_y / cell - 0.5
        omega_uv0 = m * info_translation * cell * cell
        omega_t0 = m * info_angle
        level_converged = False
        step = math.inf
        dt = math.inf
        pu = pv = pt = 0.0  # previous step
        for _ in range(max_iter):
            _transform(work, m, u, v, t)
            _gather_corners(work, m, indices[lv], tx0, ty0, pools[lv], tile_size, shift)
            m_sum, rss = _accumulate(work, m, t, hess, grad)  # Eq. 9, 10
            used = m
            score = m_sum / m
            off_u, off_v, off_t = u - prior_u, v - prior_v, wrap_angle_s(t - prior_t)
            # Cauchy weights (iteratively reweighted): an odometry prediction the map puts
            # far off (stale or time-shifted odometry) loses its pull; a small offset, as
            # along a corridor, keeps it whole
            omega_uv = omega_uv0 / (1.0 + (off_u * off_u + off_v * off_v) * cell * cell
                                    * cauchy_translation)
            omega_t = omega_t0 / (1.0 + off_t * off_t * cauchy_angle)
            du, dv, dt, ok = _solve_step(hess, grad, omega_uv, omega_t, off_u, off_v,
                                         off_t)  # Eq. 9
            if not ok:
                step = dt = math.inf
                break
            dt = min(max(dt, -max_angle_step), max_angle_step)
            if du * pu + dv * pv + dt * pt * cell < 0.0:
                # reversing: the optimum sits on a kink of the bilinear map (endpoints on
                # cell centres); halve instead of bouncing across it
                du *= 0.5
                dv *= 0.5
                dt *= 0.5
            pu, pv, pt = du, dv, dt
            step = math.hypot(du, dv) * cell
            if step > max_translation_step:
                du *= max_translation_step / step
                dv *= max_translation_step / step
                step = max_translation_step
            u += du
            v += dv
            t += dt
            total_steps += 1
            # coarse levels only need a fraction of their (larger) cell
            if step < conv_translation * (1 << lv) and abs(dt) < conv_angle * (1 << lv):
                level_converged = True
                break
        x = (u + 0.5) * cell
        y = (v + 0.5) * cell
        if lv == 0:
            # settled: stopped on the thresholds, or the last step is small against the cell
            # (on a kink of the bilinear map the steps keep bouncing by ~1/50 of a cell)
            converged = level_converged or (step < _SETTLED_CELLS * cell
                                            and abs(dt) < _SETTLED_ANGLE)
            _covariance(hess, rss, used, cell, cov)
        level_stats[0, lv] += cycle_count() - level_start
        level_stats[1, lv] += total_steps - steps_before
    t = wrap_angle_s(t)
    return x, y, t, score, converged, total_steps


@njit(cache=True)
def _log2_or_minus1(value):
    """log2 of a power of two, else -1 (tile lookups then divide instead of shifting)."""
    if value <= 0 or value & (value - 1) != 0:
        return -1
    shift = 0
    while (1 << shift) < value:
        shift += 1
    return shift


@njit(cache=True)
def _work_views(scratch, beams):
    """Per-scan scratch, structure of arrays, as views into scratch past the endpoints: the
    three passes below each run a simple loop over it (the transform and accumulate loops
    vectorize; one loop doing everything does not, and runs ~2x slower)."""
    # px, py: level-map endpoint coords (robot frame); a, b: bilinear fractions (float32);
    # i, j: lower-left cell (int64); corners: v00, v10, v01, v11 (float32, as the pool);
    # px32, py32: px, py for the float32 accumulation
    b = beams
    fractions = scratch[4 * b:5 * b].view(np.float32)
    points32 = scratch[5 * b:6 * b].view(np.float32)
    return (scratch[2 * b:3 * b], scratch[3 * b:4 * b], fractions[:b], fractions[b:],
            scratch[6 * b:7 * b].view(np.int64), scratch[7 * b:8 * b].view(np.int64),
            scratch[8 * b:10 * b].view(np.float32).reshape((4, b)), points32[:b],
            points32[b:])


@njit(cache=True)
def _level_points(points, n, stride, inv_cell, work):
    px, py, px32, py32 = work[0], work[1], work[7], work[8]
    m = 0
    for k in range(0, n, stride):
        x = points[k, 0] * inv_cell
        y = points[k, 1] * inv_cell
        px[m] = x
        py[m] = y
        px32[m] = x
        py32[m] = y
        m += 1
    return m


@njit(cache=True, fastmath=True)
def _transform(work, m, u, v, t):
    """S_i(x) in level-map units, split into lower-left cell and bilinear fractions."""
    px, py, fa, fb, ci, cj = work[0], work[1], work[2], work[3], work[4], work[5]
    ct = math.cos(t)
    st = math.sin(t)
    for k in range(m):
        mu = u + ct * px[k] - st * py[k]
        mv = v + st * px[k] + ct * py[k]
        fu = np.floor(mu)
        fv = np.floor(mv)
        fa[k] = mu - fu
        fb[k] = mv - fv
        ci[k] = np.int64(fu)
        cj[k] = np.int64(fv)


@njit(cache=True)
def _gather_corners(work, m, index, tx0, ty0, pool, tile_size, shift):
    """The four cell probabilities around each point (0.5 where no tile exists). Written out
    without helper calls (passing arrays to a helper per point costs refcount traffic), on
    flat views with unsigned offsets: a signed index costs a negative-wraparound test per
    read, five reads a point."""
    ci, cj, corners = work[4], work[5], work[6]
    nr = index.shape[0]
    nc = index.shape[1]
    flat_index = index.reshape(index.size)
    flat_pool = pool.reshape(pool.size)
    area = tile_size * tile_size
    last = tile_size - 1
    for k in range(m):
        i0 = ci[k]
        j0 = cj[k]
        if shift >= 0:
            txi = i0 >> shift
            tyi = j0 >> shift
        else:
            txi = i0 // tile_size
            tyi = j0 // tile_size
        li = i0 - txi * tile_size
        lj = j0 - tyi * tile_size
        r = tyi - ty0
        c = txi - tx0
        if li < last and lj < last:  # common case: all four cells in one tile
            s = -1
            if r >= 0 and c >= 0 and r < nr and c < nc:
                s = flat_index[np.uint64(r * nc + c)]
            if s >= 0:
                base = np.uint64(s * area + lj * tile_size + li)
                row = np.uint64(tile_size)
                corners[0, k] = flat_pool[base]
                corners[1, k] = flat_pool[base + np.uint64(1)]
                corners[2, k] = flat_pool[base + row]
                corners[3, k] = flat_pool[base + row + np.uint64(1)]
            else:
                corners[0, k] = corners[1, k] = corners[2, k] = corners[3, k] = 0.5
            continue
        for q in range(4):  # on a tile border: each corner on its own
            i = i0 + (q & 1)
            j = j0 + (q >> 1)
            if shift >= 0:
                txi = i >> shift
                tyi = j >> shift
            else:
                txi = i // tile_size
                tyi = j // tile_size
            r = tyi - ty0
            c = txi - tx0
            val = 0.5
            if r >= 0 and c >= 0 and r < nr and c < nc:
                s = index[r, c]
                if s >= 0:
                    val = pool[s, j - tyi * tile_size, i - txi * tile_size]
            corners[q, k] = val


@njit(cache=True, fastmath=True)
def _accumulate(work, m, t, hess, grad):
    """H = sum A^T A and g = sum A^T (1 - M) with A = grad M dS/dx (Eq. 9, 10), bilinear M
    between cell centres; return (sum of M, sum of (1 - M)^2). Points in missing tiles have
    M = 0.5 and no gradient, so they add nothing to H or g. In float32 (the map's own
    precision; the sums of a few thousand terms keep ~5 digits, the solve is float64):
    twice the SIMD width of float64."""
    fa, fb, corners, px, py = work[2], work[3], work[6], work[7], work[8]
    one = np.float32(1.0)
    zero = np.float32(0.0)
    ct = np.float32(math.cos(t))
    st = np.float32(math.sin(t))
    h00 = h01 = h02 = h11 = h12 = h22 = zero
    g0 = g1 = g2 = zero
    m_sum = zero
    rss = zero
    for k in range(m):
        a = fa[k]
        b = fb[k]
        v00 = corners[0, k]
        v10 = corners[1, k]
        v01 = corners[2, k]
        v11 = corners[3, k]
        val = (v00 * (one - a) + v10 * a) * (one - b) + (v01 * (one - a) + v11 * a) * b
        dmu = (v10 - v00) * (one - b) + (v11 - v01) * b
        dmv = (v01 - v00) * (one - a) + (v11 - v10) * a
        drot = (-st * px[k] - ct * py[k]) * dmu + (ct * px[k] - st * py[k]) * dmv
        r = one - val
        m_sum += val
        rss += r * r
        g0 += dmu * r
        g1 += dmv * r
        g2 += drot * r
        h00 += dmu * dmu
        h01 += dmu * dmv
        h02 += dmu * drot
        h11 += dmv * dmv
        h12 += dmv * drot
        h22 += drot * drot
    hess[0] = h00
    hess[1] = h01
    hess[2] = h02
    hess[3] = h11
    hess[4] = h12
    hess[5] = h22
    grad[0] = g0
    grad[1] = g1
    grad[2] = g2
    return np.float64(m_sum), np.float64(rss)


@njit(cache=True, inline="always")
def _inverse_sym3(a, b, c, d, e, f):
    """Inverse of the symmetric 3x3 given by its 6 unique entries (a b c / d e / f, row by
    row): (ok, i00, i01, i02, i11, i12, i22); ok=False if singular. Scalars, no array: it
    runs on every Gauss-Newton step."""
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    if not (abs(det) > 1e-12 * max(a * d * f, 1e-300)):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / det
    return (True, c00 * inv, c01 * inv, c02 * inv, (a * f - c * c) * inv,
            (b * c - a * e) * inv, (a * d - b * b) * inv)


@njit(cache=True)
def _solve_step(hess, grad, omega_uv, omega_t, off_u, off_v, off_t):
    """dx = (H + W)^-1 (g - W off) (Eq. 9 with the odometry prior: W = diag(omega_uv,
    omega_uv, omega_t), off = x - x_hat, level-map units); without a prior (W = 0) as hector:
    ok=False when H is degenerate (H00 or H11 zero)."""
    with_prior = omega_uv > 0.0 or omega_t > 0.0
    if not with_prior and (hess[0] == 0.0 or hess[3] == 0.0):
        return 0.0, 0.0, 0.0, False
    h0, h1, h2, h3, h4, h5 = hess[0], hess[1], hess[2], hess[3], hess[4], hess[5]
    g0, g1, g2 = grad[0], grad[1], grad[2]
    if with_prior:
        h0 += omega_uv
        h3 += omega_uv
        h5 += omega_t
        g0 -= omega_uv * off_u
        g1 -= omega_uv * off_v
        g2 -= omega_t * off_t
    ok, i00, i01, i02, i11, i12, i22 = _inverse_sym3(h0, h1, h2, h3, h4, h5)
    if not ok:
        return 0.0, 0.0, 0.0, False
    du = i00 * g0 + i01 * g1 + i02 * g2
    dv = i01 * g0 + i11 * g1 + i12 * g2
    dt = i02 * g0 + i12 * g1 + i22 * g2
    return du, dv, dt, True


@njit(cache=True)
def _covariance(hess, rss, used, cell, cov):
    """cov = sigma^2 H^-1 in world units, sigma^2 = rss / (used - 3); H and rss are those of
    the last evaluation (the final step is below the convergence threshold, so close enough)."""
    if used < 4:
        return
    ok, i00, i01, i02, i11, i12, i22 = _inverse_sym3(hess[0], hess[1], hess[2], hess[3],
                                                     hess[4], hess[5])
    if not ok:
        return
    sigma2 = rss / (used - 3)
    inv = (i00, i01, i02, i01, i11, i12, i02, i12, i22)
    # level-map units -> world: the translation derivatives scale by 1/cell
    scale = (cell, cell, 1.0)
    for i in range(3):
        for j in range(3):
            cov[i, j] = sigma2 * inv[3 * i + j] * scale[i] * scale[j]
