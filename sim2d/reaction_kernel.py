"""The route follower's reaction to its latest scan (`RouteFollower._react`) as one compiled
call, with numpy's own summation order (`pairwise_sum`), so commands are bit for bit the
ones of the numpy expressions it replaces.

Why: the reaction's ~15 numpy temporaries over 541 beams were a large share of an agent's
sim frame; compiled, the reaction is a small fraction of it.
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.kernel_cache import njit

BLOCKED_HEADING = math.radians(60.0)  # blocked ahead within this heading error: turn away
FRONT_MARGIN = 0.08  # [m] beside the body's half width, what counts as in front
BESIDE_MARGIN = 0.1  # [m] beyond the body's half length, what counts as beside it
# numpy's pairwise summation: blocks of this many elements are summed with 8 accumulators
_PAIRWISE_BLOCK = 128


@njit(cache=True)
def _block_sum(a, lo, n):
    # numpy's pairwise_sum for n <= _PAIRWISE_BLOCK: 8 accumulators, then the tail
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - n % 8
    while i < end:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(a, lo, n):
    """The sum of a[lo:lo + n] (float64) in numpy's pairwise order (numpy's
    `pairwise_sum` for a contiguous float64 array: halves, rounded down to a multiple of 8,
    until a block is at most 128 long), so it equals numpy's to the bit. Iterative: a
    recursive kernel loaded from numba's cache crashed."""
    if n <= _PAIRWISE_BLOCK:
        return _block_sum(a, lo, n)
    depth = 64  # halving: far more levels than any array has
    los = np.empty(depth, np.int64)
    ns = np.empty(depth, np.int64)
    stage = np.zeros(depth, np.int64)  # 0: left half next, 1: right half next, 2: add them
    sums = np.empty(depth + 1)
    top, held = 0, 0
    los[0], ns[0], stage[0] = lo, n, 0
    top = 1
    while top > 0:
        k = top - 1
        m = ns[k]
        if m <= _PAIRWISE_BLOCK:
            sums[held] = _block_sum(a, los[k], m)
            held += 1
            top -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage[k] == 0:
            stage[k] = 1
            los[top], ns[top], stage[top] = los[k], half, 0
            top += 1
        elif stage[k] == 1:
            stage[k] = 2
            los[top], ns[top], stage[top] = los[k] + half, m - half, 0
            top += 1
        else:
            sums[held - 2] = sums[held - 2] + sums[held - 1]
            held -= 1
            top -= 1
    return sums[0]


@njit(cache=True)
def array_sum(a, n):
    """numpy's `a[:n].sum()` of a contiguous float64 array, to the bit (its add.reduce sums
    the whole run pairwise; 0.0 for n == 0)."""
    if n == 0:
        return 0.0
    return pairwise_sum(a, np.int64(0), n)  # a literal 0 would be a signature of its own


def react(ranges: np.ndarray, range_max: float, cos_beam: np.ndarray, sin_beam: np.ndarray,
          half_length: float, half_width: float, v_max: float, w_max: float,
          slow_clearance: float, stop_clearance: float, side_clearance: float,
          v: float, w: float, heading_error: float) -> tuple[float, float]:
    """(v [m/s], w [rad/s]) after reacting to a scan: ranges [m] float32 [beams] (>= range_max
    [m]: no hit), the beams' cos and sin in the robot frame; the body's half length and half
    width [m]; the speed limit v_max [m/s], turn limit w_max [rad/s]; clearances [m]; the
    command before the reaction and the heading error to the waypoint [rad]. Slows down and
    stops before obstacles in front, turns towards the freer side when blocked, and pushes
    away from side obstacles closer than side_clearance."""
    out = _react(np.ascontiguousarray(ranges), float(range_max), cos_beam,
                 sin_beam, float(half_length), float(half_width), float(v_max), float(w_max),
                 float(slow_clearance), float(stop_clearance), float(side_clearance),
                 float(v), float(w), float(heading_error))
    return float(out[0]), float(out[1])


@njit(cache=True)
def _react(ranges, range_max, cos_beam, sin_beam, hl, hw, v_max, w_max, slow, stop, side,
           v, w, err):
    n = ranges.shape[0]
    r = np.empty(n)
    px = np.empty(n)
    py = np.empty(n)
    valid = np.empty(n, np.bool_)
    front_width = hw + FRONT_MARGIN
    gap = np.inf
    found = False
    for i in range(n):
        ri = np.float64(ranges[i])
        r[i] = ri
        valid[i] = ri < range_max
        px[i] = ri * cos_beam[i]
        py[i] = ri * sin_beam[i]
        if valid[i] and px[i] > 0.0 and abs(py[i]) < front_width:
            if not found or px[i] < gap:
                gap = px[i]
            found = True
    if found:
        gap = gap - hl
    if gap < slow:
        scale = (gap - stop) / (slow - stop)
        v = min(v, max(0.0, v_max * scale))
    if gap < stop and abs(err) < BLOCKED_HEADING:
        left = np.empty(n)
        right = np.empty(n)
        for i in range(n):
            side_ok = valid[i] and px[i] > -hl
            left[i] = r[i] if side_ok and py[i] > 0 else range_max
            right[i] = r[i] if side_ok and py[i] < 0 else range_max
        turn = 1.0 if array_sum(left, n) / n > array_sum(right, n) / n + 0.2 else -1.0
        w = turn * 0.8 * w_max
    pushes = np.empty(n)
    # int64 from the start: a literal 0 let numba's type inference compile array_sum for
    # Literal[int](0) on its way, a second signature of it and of what it calls
    near = np.int64(0)
    beside_length = hl + BESIDE_MARGIN
    for i in range(n):
        if valid[i] and abs(px[i]) < beside_length:
            side_gap = abs(py[i]) - hw
            if side_gap < side:
                pushes[near] = -np.sign(py[i]) * (side - side_gap)
                near += 1
    if near > 0:
        push = array_sum(pushes, near)
        w += 3.0 * push / max(1, near) * (1.0 if v >= 0 else -1.0)
    out = np.empty(2)
    out[0] = v
    out[1] = w
    return out
