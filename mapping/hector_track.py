"""One Hector tracking step in one compiled call: PositionUpdate (Eq. 4) -> Optimization
(Eq. 5, coarse to fine, the slide check and the rescue) -> the registration gate.

The same computation as RobotTracker's staged Python path (`position_update`, `optimize`,
`_check_slide`, `_rescue`, `_stale`, RegistrationGate.should_register), written out in numba
so that a scan costs one dispatch instead of ~1.3 matcher calls plus ~20 us of Python around
them (issue 19's profile). The staged path stays the readable reference, what the stage
profile times and what tests patch; tests/test_hector_track.py checks that both give the
same poses scan by scan. The state (pose, previous pose, odometry, the gate's last
registered pose) stays in the tracker: the kernel reads it and returns the new values.
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.messages import Scan
from mrmap.protocol.se2 import between_s, compose_s, wrap_angle_s

from .config import HectorConfig
from .gating import RegistrationGate
from .grid import TileStore
from .hector import HectorMatcher, _match_points, _scan_numbers, _scan_work
from .matching import MatchResult, kernel_ranges

# out[] slots of the kernel
_OK, _X, _Y, _T, _SCORE, _CONVERGED, _ITERATIONS, _REGISTER, _RESCUED, _SLIDE_REFUSED = \
    range(10)
_N_OUT = 10


class HectorTrackKernel:
    """The fused step for one tracker: its HectorMatcher's level arrays and scratch, and the
    whole config (matcher numbers, odometry prior, slide / rescue thresholds, the gate's,
    the scan's beam layout) as one float64 array built once (the `config[]` slots below):
    one argument instead of six tuples, whose dispatch was ~0.1 us an element every scan."""

    def __init__(self, matcher: HectorMatcher, params: HectorConfig):
        self._matcher = matcher
        checks = (float(params.slide_check_distance), float(params.rescue_below_score),
                  float(params.rescue_margin), float(params.rescue_max_shift),
                  float(params.odometry_prior_stale_move))
        angles = np.asarray(params.rescue_angles, dtype=np.float64).reshape(-1)
        self._config = np.concatenate([
            np.full(_SCAN_SLOTS, np.nan), np.asarray(matcher._numbers, dtype=np.float64),
            np.asarray(matcher._prior_weights, dtype=np.float64), np.asarray(checks),
            np.full(_GATE_SLOTS, np.nan), angles])
        self._out = np.zeros(_N_OUT, dtype=np.float64)
        self._scan_layout: tuple = (math.nan,) * 4  # the beam layout config[:4] is for
        self._gate: tuple = (math.nan, math.nan)  # the gate thresholds config holds

    def step(self, store: TileStore, scan: Scan, pose, previous, odom_prev, odom_now,
             gate: RegistrationGate) -> tuple | None:
        """One scan from `pose` (the last optimized pose, finite), `previous` (the one before
        it), the odometry poses at the last and this scan (None: no increment measured) and
        the tracker's gate (read, not changed). (pose, register, match, rescued,
        slide_refused), or None when the prediction is not finite: the staged path then
        raises the error it raises."""
        m = self._matcher
        ranges = kernel_ranges(scan.ranges)
        config, indices, pools, origins, cell_size, stats = self.map_args(store, scan, gate)
        has_odom = odom_prev is not None and odom_now is not None
        if not has_odom:
            odom_prev = odom_now = _ZERO
        last = gate.last_registered
        has_last = last is not None
        if not has_last:
            last = _ZERO
        cov = np.empty((3, 3))  # the kernel fills it; a fresh one per step (callers keep it)
        out = self._out
        _track_step(ranges, config, indices, pools, origins, cell_size, pose, previous,
                    odom_prev, odom_now, has_odom, has_last, last, stats, out, cov,
                    m.scratch_for(ranges.shape[0]))
        (ok, x, y, t, score, converged, iterations, register, rescued,
         refused) = out.tolist()
        if not ok:
            return None
        pose = (x, y, t)
        return (pose, register != 0.0,
                MatchResult(pose, cov, score, converged != 0.0, int(iterations)),
                rescued != 0.0, refused != 0.0)

    def map_args(self, store: TileStore, scan: Scan, gate: RegistrationGate) -> tuple:
        """_track_step's (config, indices, pools, origins, cell_size, level_stats) for a
        scan of this beam layout against `store` behind `gate` (the config's scan and gate
        slots refreshed when they changed); also what mapping.serial_run hands its loop."""
        m = self._matcher
        indices, pools, origins, _tile_size, cell_size = m._levels.of(store)
        config = self._config
        layout = (scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max)
        if layout != self._scan_layout:
            self._scan_layout = layout
            config[:_SCAN_SLOTS] = _scan_numbers(scan)
        thresholds = (gate.min_distance, gate.min_angle)
        if thresholds != self._gate:
            self._gate = thresholds
            config[_GATE:_GATE + _GATE_SLOTS] = thresholds
        stats = m.level_stats
        if stats.shape[1] < len(indices):
            stats = m.level_stats = np.zeros((2, len(indices)), dtype=np.int64)
        return config, indices, pools, origins, cell_size, stats

    def scratch_for(self, n_beams: int) -> np.ndarray:
        """The matcher's Gauss-Newton scratch for a scan of n_beams beams."""
        return self._matcher.scratch_for(n_beams)


_ZERO = (0.0, 0.0, 0.0)
# config[] slots: the scan's numbers (hector._scan_numbers), the matcher's (hector._numbers),
# the prior weights (hector._prior_weights), the checks, the gate, then the rescue angles
_SCAN_SLOTS, _NUMBER_SLOTS, _WEIGHT_SLOTS, _CHECK_SLOTS, _GATE_SLOTS = 4, 8, 4, 5, 2
_NUMBERS = _SCAN_SLOTS
_WEIGHTS = _NUMBERS + _NUMBER_SLOTS
_CHECKS = _WEIGHTS + _WEIGHT_SLOTS
_GATE = _CHECKS + _CHECK_SLOTS
_ANGLES = _GATE + _GATE_SLOTS


@njit(cache=True)
def _track_step(ranges, config, indices, pools, origins, cell_size, pose, previous, odom_prev,
                odom_now, has_odom, has_last, last, level_stats, out, cov_out, scratch):
    """See HectorTrackKernel.step: writes out[_OK.._SLIDE_REFUSED] and the match's
    covariance [m^2, m*rad, rad^2] into cov_out. Poses (x [m], y [m], theta [rad]); config:
    the `config[]` slots; scratch: hector.SCRATCH_ROWS float64 per beam or more."""
    scan_numbers = (config[0], config[1], config[2], config[3])
    c = config[_NUMBERS:]
    numbers = (np.int64(c[0]), np.int64(c[1]), c[2], c[3], c[4], c[5], c[6] != 0.0,
               np.int64(c[7]))
    prior_weights = (config[_WEIGHTS], config[_WEIGHTS + 1], config[_WEIGHTS + 2],
                     config[_WEIGHTS + 3])
    slide_limit, rescue_below, rescue_margin, rescue_max_shift, stale_move = (
        config[_CHECKS], config[_CHECKS + 1], config[_CHECKS + 2], config[_CHECKS + 3],
        config[_CHECKS + 4])
    min_distance, min_angle = config[_GATE], config[_GATE + 1]
    rescue_angles = config[_ANGLES:]
    tile_size = pools[0].shape[1]
    out[:] = 0.0
    px, py, pt = pose
    # PositionUpdate (Eq. 4): the odometry increment u_t (-) u_{t-1}, robot frame
    if has_odom:
        ix, iy, it = between_s(odom_prev[0], odom_prev[1], odom_prev[2], odom_now[0],
                               odom_now[1], odom_now[2])
    else:
        ix = iy = it = 0.0
    gx, gy, gt = compose_s(px, py, pt, ix, iy, it)
    if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gt)):
        return
    # the odometry prior only toward a measured, fresh increment (RobotTracker._stale)
    use_prior = has_odom
    if has_odom and ix == 0.0 and iy == 0.0 and it == 0.0:
        vx, vy, _vt = between_s(previous[0], previous[1], previous[2], px, py, pt)
        if math.hypot(vx, vy) > stale_move:
            use_prior = False
    no_weights = (0.0, 0.0, 0.0, 0.0)
    weights = prior_weights if use_prior else no_weights
    anchor = (gx, gy, gt)
    points, n, work = _scan_work(ranges, scan_numbers, scratch)  # shared by every match below
    cov_out[:, :] = np.inf
    all_levels, finest_only = np.int64(len(indices)), np.int64(1)
    x, y, t, score, converged, steps = _match_points(
        points, n, work, numbers, indices, pools, origins, all_levels, tile_size, cell_size,
        gx, gy, gt, anchor, weights, level_stats, cov_out)
    cov_try = np.empty((3, 3))
    # the slide check (RobotTracker._check_slide): a far match against the prediction
    # refined on the finest level alone
    if has_odom and slide_limit > 0.0 and math.hypot(x - gx, y - gy) > slide_limit:
        cov_try[:, :] = np.inf
        lx, ly, lt, ls, lc, lsteps = _match_points(
            points, n, work, numbers, indices, pools, origins, finest_only, tile_size,
            cell_size, gx, gy, gt, anchor, weights, level_stats, cov_try)
        if ls >= score:
            x, y, t, score, converged, steps = lx, ly, lt, ls, lc, lsteps
            for a in range(9):  # not cov_out[:, :] = cov_try: that compiles numba's
                cov_out[a // 3, a % 3] = cov_try[a // 3, a % 3]  # shape-error path (3.5 s)
            out[_SLIDE_REFUSED] = 1.0
    # the rescue of a poor match (RobotTracker._rescue): retries from turned guesses, the
    # constant-velocity guess and the last pose; the best beating it by the margin wins
    if score < rescue_below:
        vx, vy, vt = between_s(previous[0], previous[1], previous[2], px, py, pt)
        cvx, cvy, cvt = compose_s(px, py, pt, vx, vy, vt)
        n_angles = rescue_angles.shape[0]
        best_score = score
        replaced = False
        for k in range(n_angles + 2):
            if k < n_angles:
                cx, cy, ct = gx, gy, gt + rescue_angles[k]
            elif k == n_angles:
                cx, cy, ct = cvx, cvy, cvt
            else:
                cx, cy, ct = px, py, pt
            if cx == gx and cy == gy and ct == gt:
                continue  # the first match again (a zero increment): it cannot beat itself
            retry_anchor = anchor if use_prior else (cx, cy, ct)
            cov_try[:, :] = np.inf
            rx, ry, rt, rs, rc, rsteps = _match_points(
                points, n, work, numbers, indices, pools, origins, all_levels, tile_size,
                cell_size, cx, cy, ct, retry_anchor, weights, level_stats, cov_try)
            slid = math.hypot(rx - cx, ry - cy)
            if rs > best_score + rescue_margin and slid <= rescue_max_shift:
                x, y, t, score, converged, steps = rx, ry, rt, rs, rc, rsteps
                for a in range(9):
                    cov_out[a // 3, a % 3] = cov_try[a // 3, a % 3]
                best_score = rs
                replaced = True
        if replaced:
            out[_RESCUED] = 1.0
    # the gate (RegistrationGate.should_register)
    register = True
    if has_last and math.hypot(x - last[0], y - last[1]) < min_distance \
            and abs(wrap_angle_s(t - last[2])) < min_angle:
        register = False
    out[_OK] = 1.0
    out[_X] = x
    out[_Y] = y
    out[_T] = t
    out[_SCORE] = score
    out[_CONVERGED] = 1.0 if converged else 0.0
    out[_ITERATIONS] = steps
    out[_REGISTER] = 1.0 if register else 0.0
