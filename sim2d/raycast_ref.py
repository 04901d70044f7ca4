"""pymunk's own segment query as the reference ray caster (slow: ~8 µs a ray)."""

from __future__ import annotations

import math

import numpy as np
import pymunk


def pymunk_cast(space: pymunk.Space, origin, angles, max_range: float,
                exclude_group: int = 0) -> np.ndarray:
    """Distance [m] from origin along each world-frame angle [rad] to the first shape of the
    space (ignoring shapes of ``exclude_group``); inf where nothing is hit within max_range."""
    ox, oy = float(origin[0]), float(origin[1])
    filt = pymunk.ShapeFilter(group=exclude_group) if exclude_group else pymunk.ShapeFilter()
    out = np.full(len(angles), np.inf)
    for i, a in enumerate(np.asarray(angles, dtype=np.float64)):
        end = (ox + max_range * math.cos(a), oy + max_range * math.sin(a))
        hit = space.segment_query_first((ox, oy), end, 0.0, filt)
        if hit is not None:
            out[i] = hit.alpha * max_range
    return out
