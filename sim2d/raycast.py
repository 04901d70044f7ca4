"""A fast 2-D ray caster over line segments: a uniform grid of segment buckets walked with a
DDA (Amanatides & Woo), plus a short list of moving segments (the robots' outlines).

It casts against exactly the geometry pymunk collides with (static wall edges and robot box
edges); pymunk's ``segment_query_first`` is the reference it is tested against, ~30x slower.
Units: metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mrmap.protocol.kernel_cache import njit

NO_HIT = np.inf


@dataclass(frozen=True)
class SegmentGrid:
    """Static segments [n, 4] (x0, y0, x1, y1) [m] bucketed into square cells of ``cell`` [m].

    Bucket (cx, cy) covers x in x0 + [cx, cx+1) * cell, y likewise; its segment indices are
    ``index[start[cy * ncols + cx] : start[cy * ncols + cx + 1]]``.
    """

    segments: np.ndarray
    x0: float
    y0: float
    cell: float
    ncols: int
    nrows: int
    start: np.ndarray
    index: np.ndarray

    @classmethod
    def build(cls, segments: np.ndarray, cell: float = 0.5) -> SegmentGrid:
        segs = np.ascontiguousarray(np.asarray(segments, dtype=np.float64).reshape(-1, 4))
        if len(segs):
            lo = np.minimum(segs[:, :2], segs[:, 2:]).min(axis=0) - cell
            hi = np.maximum(segs[:, :2], segs[:, 2:]).max(axis=0) + cell
        else:
            lo, hi = np.zeros(2), np.full(2, cell)
        ncols = max(1, int(math.ceil((hi[0] - lo[0]) / cell)))
        nrows = max(1, int(math.ceil((hi[1] - lo[1]) / cell)))
        start, index = _bucket(segs, float(lo[0]), float(lo[1]), float(cell), ncols, nrows)
        return cls(segs, float(lo[0]), float(lo[1]), float(cell), ncols, nrows, start, index)


@njit(cache=True)
def _bucket(segs, x0, y0, cell, ncols, nrows):
    # each segment goes into every bucket its bounding box touches (conservative)
    counts = np.zeros(ncols * nrows + 1, dtype=np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            for k in range(ncols * nrows):
                counts[k + 1] += counts[k]
            index = np.empty(counts[-1], dtype=np.int32)
            fill = counts[:-1].copy()
        for s in range(segs.shape[0]):
            ax, ay, bx, by = segs[s, 0], segs[s, 1], segs[s, 2], segs[s, 3]
            c0 = min(max(int(math.floor((min(ax, bx) - x0) / cell)), 0), ncols - 1)
            c1 = min(max(int(math.floor((max(ax, bx) - x0) / cell)), 0), ncols - 1)
            r0 = min(max(int(math.floor((min(ay, by) - y0) / cell)), 0), nrows - 1)
            r1 = min(max(int(math.floor((max(ay, by) - y0) / cell)), 0), nrows - 1)
            for r in range(r0, r1 + 1):
                for c in range(c0, c1 + 1):
                    if pass_ == 0:
                        counts[r * ncols + c + 1] += 1
                    else:
                        index[fill[r * ncols + c]] = s
                        fill[r * ncols + c] += 1
    return counts, index


@njit(cache=True, inline="always")
def _hit(ox, oy, dx, dy, ax, ay, bx, by):
    # ray o + t d against segment a + s (b - a), s in [0, 1]: t, or inf
    ex = bx - ax
    ey = by - ay
    denom = dx * ey - dy * ex
    if denom == 0.0:
        return np.inf  # parallel: a grazing ray does not hit
    wx = ax - ox
    wy = ay - oy
    t = (wx * ey - wy * ex) / denom
    s = (wx * dy - wy * dx) / denom
    if t >= 0.0 and s >= 0.0 and s <= 1.0:
        return t
    return np.inf


@njit(cache=True)
def _cast_static(ox, oy, dx, dy, max_range, segs, gx0, gy0, cell, ncols, nrows, start, index):
    # slab clip of the ray to the grid box
    t0 = 0.0
    t1 = max_range
    gx1 = gx0 + ncols * cell
    gy1 = gy0 + nrows * cell
    if dx != 0.0:
        ta = (gx0 - ox) / dx
        tb = (gx1 - ox) / dx
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif ox < gx0 or ox >= gx1:
        return np.inf
    if dy != 0.0:
        ta = (gy0 - oy) / dy
        tb = (gy1 - oy) / dy
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif oy < gy0 or oy >= gy1:
        return np.inf
    if t0 > t1:
        return np.inf
    px = ox + t0 * dx
    py = oy + t0 * dy
    cx = min(max(int(math.floor((px - gx0) / cell)), 0), ncols - 1)
    cy = min(max(int(math.floor((py - gy0) / cell)), 0), nrows - 1)
    if dx > 0.0:
        stepx = 1
        tmaxx = (gx0 + (cx + 1) * cell - ox) / dx
        tdx = cell / dx
    elif dx < 0.0:
        stepx = -1
        tmaxx = (gx0 + cx * cell - ox) / dx
        tdx = -cell / dx
    else:
        stepx = 0
        tmaxx = np.inf
        tdx = np.inf
    if dy > 0.0:
        stepy = 1
        tmaxy = (gy0 + (cy + 1) * cell - oy) / dy
        tdy = cell / dy
    elif dy < 0.0:
        stepy = -1
        tmaxy = (gy0 + cy * cell - oy) / dy
        tdy = -cell / dy
    else:
        stepy = 0
        tmaxy = np.inf
        tdy = np.inf
    best = np.inf
    while True:
        b = cy * ncols + cx
        for k in range(start[b], start[b + 1]):
            s = index[k]
            t = _hit(ox, oy, dx, dy, segs[s, 0], segs[s, 1], segs[s, 2], segs[s, 3])
            if t < best:
                best = t
        t_exit = min(tmaxx, tmaxy)
        if best <= t_exit or t_exit > t1:
            break  # nothing nearer can lie in a later bucket
        if tmaxx < tmaxy:
            cx += stepx
            tmaxx += tdx
            if cx < 0 or cx >= ncols:
                break
        else:
            cy += stepy
            tmaxy += tdy
            if cy < 0 or cy >= nrows:
                break
    return best


@njit(cache=True)
def _dynamic_groups(dyn, dyn_owner, exclude_owner, ox, oy, max_range):
    # runs of consecutive segments with the same owner -> bounding circles (cx, cy, r),
    # dropping the excluded owner and anything beyond max_range
    m = dyn.shape[0]
    bounds = np.empty((m, 5))  # start, end, cx, cy, r
    n = 0
    i = 0
    while i < m:
        j = i
        while j < m and dyn_owner[j] == dyn_owner[i]:
            j += 1
        if dyn_owner[i] != exclude_owner:
            cx = 0.0
            cy = 0.0
            for k in range(i, j):
                cx += dyn[k, 0] + dyn[k, 2]
                cy += dyn[k, 1] + dyn[k, 3]
            cx /= 2 * (j - i)
            cy /= 2 * (j - i)
            r = 0.0
            for k in range(i, j):
                r = max(r, math.hypot(dyn[k, 0] - cx, dyn[k, 1] - cy),
                        math.hypot(dyn[k, 2] - cx, dyn[k, 3] - cy))
            if math.hypot(cx - ox, cy - oy) - r <= max_range:
                bounds[n, 0] = i
                bounds[n, 1] = j
                bounds[n, 2] = cx
                bounds[n, 3] = cy
                bounds[n, 4] = r
                n += 1
        i = j
    return bounds[:n]


@njit(cache=True)
def _cast_rays(ox, oy, angles, max_range, segs, gx0, gy0, cell, ncols, nrows, start, index,
               dyn, dyn_owner, exclude_owner, out):
    groups = _dynamic_groups(dyn, dyn_owner, exclude_owner, ox, oy, max_range)
    for i in range(angles.shape[0]):
        dx = math.cos(angles[i])
        dy = math.sin(angles[i])
        best = _cast_static(ox, oy, dx, dy, max_range, segs, gx0, gy0, cell, ncols, nrows,
                            start, index)
        for g in range(groups.shape[0]):
            wx = groups[g, 2] - ox
            wy = groups[g, 3] - oy
            r = groups[g, 4]
            along = wx * dx + wy * dy
            if along < -r or along - r > best or abs(wx * dy - wy * dx) > r:
                continue  # the ray misses this robot's bounding circle (or hits nearer)
            for k in range(int(groups[g, 0]), int(groups[g, 1])):
                t = _hit(ox, oy, dx, dy, dyn[k, 0], dyn[k, 1], dyn[k, 2], dyn[k, 3])
                if t < best:
                    best = t
        out[i] = best if best <= max_range else np.inf


_NO_DYNAMIC = np.zeros((0, 4))
_NO_OWNER = np.zeros(0, dtype=np.int64)


def cast_rays(grid: SegmentGrid, origin, angles, max_range: float,
              dynamic: np.ndarray = _NO_DYNAMIC, dynamic_owner: np.ndarray = _NO_OWNER,
              exclude_owner: int = -1) -> np.ndarray:
    """Distance [m] from origin (x, y) [m] along each world-frame angle [rad] to the first
    segment (static grid, or a dynamic segment [m, 4] whose owner != exclude_owner); inf where
    nothing is hit within max_range [m]. Returns float64 [len(angles)]."""
    angles = np.ascontiguousarray(angles, dtype=np.float64)
    out = np.empty(angles.shape[0])
    _cast_rays(float(origin[0]), float(origin[1]), angles, float(max_range), grid.segments,
               grid.x0, grid.y0, grid.cell, grid.ncols, grid.nrows, grid.start, grid.index,
               np.ascontiguousarray(dynamic, dtype=np.float64),
               np.ascontiguousarray(dynamic_owner, dtype=np.int64), int(exclude_owner), out)
    return out
