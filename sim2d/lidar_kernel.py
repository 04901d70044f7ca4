"""One compiled call per lidar scan: the ray cast, the range noise and the clipping that
`Lidar.scan` does, fused, with the same float64 arithmetic in the same order as the numpy
expressions they replace (so scans are bit for bit the same).

Why: an agent simulating its own body spent a sixth of its sim frame on the numpy
temporaries around the cast (angles, noise, `where`, `maximum`, `astype`).
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.kernel_cache import njit

from .raycast import SegmentGrid, _cast_rays


def noisy_ranges(grid: SegmentGrid, pose, beam_angles: np.ndarray, noise: np.ndarray,
                 noise_sigma: float, range_min: float, range_max: float,
                 dynamic: np.ndarray, dynamic_owner: np.ndarray, exclude_owner: int
                 ) -> np.ndarray:
    """The ranges [m] float32 [beams] a lidar at pose (x [m], y [m], theta [rad]) reports
    along beam_angles (robot frame [rad]): the true distance to the first segment (static or
    a dynamic one whose owner != exclude_owner) plus noise_sigma [m] times noise (standard
    normal draws, one per beam); a beam with no hit within range_max, or a noisy range at or
    beyond it, reports exactly range_max; hits are clipped below at range_min."""
    return _noisy_ranges(float(pose[0]), float(pose[1]), float(pose[2]),
                         np.ascontiguousarray(beam_angles, dtype=np.float64),
                         float(range_max), grid.segments, grid.x0, grid.y0, grid.cell,
                         grid.ncols, grid.nrows, grid.start, grid.index,
                         np.ascontiguousarray(dynamic, dtype=np.float64),
                         np.ascontiguousarray(dynamic_owner, dtype=np.int64),
                         int(exclude_owner), np.ascontiguousarray(noise, dtype=np.float64),
                         float(noise_sigma), float(range_min))


@njit(cache=True)
def _noisy_ranges(ox, oy, theta, beam_angles, max_range, segs, gx0, gy0, cell, ncols, nrows,
                  start, index, dyn, dyn_owner, exclude_owner, noise, sigma, range_min):
    n = beam_angles.shape[0]
    angles = beam_angles + theta  # as numpy's `beam_angles + pose[2]`
    d = np.empty(n)
    _cast_rays(ox, oy, angles, max_range, segs, gx0, gy0, cell, ncols, nrows, start, index,
               dyn, dyn_owner, exclude_owner, d)
    out = np.empty(n, np.float32)
    for i in range(n):
        noisy = d[i] + sigma * noise[i]  # numpy: d + (sigma * noise)
        if math.isfinite(d[i]) and noisy < max_range:
            out[i] = np.float32(max(noisy, range_min))
        else:
            out[i] = np.float32(max_range)
    return out
