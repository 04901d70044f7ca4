"""A simple reference occupancy mapper: log-odds ray tracing of scans at given poses into one
fixed grid. Used for the paper's Figure 1 (scans placed at the noisy odometry poses) and for
coverage figures; the mapping core's RegisterScan is the real thing.

Grid [row = y, col = x], row 0 the lowest y, cells of ``resolution`` [m] from ``origin``.
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol import mapserver
from mrmap.protocol.kernel_cache import njit

LOGODDS_FREE = -0.4
LOGODDS_OCCUPIED = 0.9
LOGODDS_CLAMP = 10.0


@njit(cache=True)
def _trace(logodds, ox, oy, res, x, y, th, ranges, angle_min, angle_inc, range_min, range_max,
           l_free, l_occ, clamp):
    rows, cols = logodds.shape
    c0 = int(math.floor((x - ox) / res))
    r0 = int(math.floor((y - oy) / res))
    for k in range(ranges.shape[0]):
        rng = ranges[k]
        if not (rng >= range_min):
            continue
        hit = rng < range_max
        a = th + angle_min + k * angle_inc
        ex = x + rng * math.cos(a)
        ey = y + rng * math.sin(a)
        c1 = int(math.floor((ex - ox) / res))
        r1 = int(math.floor((ey - oy) / res))
        # Bresenham from the robot's cell to the end cell (end cell excluded)
        dc = abs(c1 - c0)
        dr = abs(r1 - r0)
        sc = 1 if c1 > c0 else -1
        sr = 1 if r1 > r0 else -1
        err = dc - dr
        c, r = c0, r0
        while c != c1 or r != r1:
            if 0 <= r < rows and 0 <= c < cols:
                logodds[r, c] = max(logodds[r, c] + l_free, -clamp)
            e2 = 2 * err
            if e2 > -dr:
                err -= dr
                c += sc
            if e2 < dc:
                err += dc
                r += sr
        if hit and 0 <= r1 < rows and 0 <= c1 < cols:
            logodds[r1, c1] = min(logodds[r1, c1] + l_occ, clamp)


class ReferenceMap:
    """Accumulates scans into a log-odds grid; ``trinary()`` gives the map_server view."""

    def __init__(self, resolution: float, origin_xy, shape):
        self.resolution = float(resolution)
        self.origin = (float(origin_xy[0]), float(origin_xy[1]))
        self.logodds = np.zeros(shape, dtype=np.float32)

    @classmethod
    def covering(cls, bounds, resolution: float, margin: float = 2.0) -> ReferenceMap:
        """A grid over bounds (xmin, ymin, xmax, ymax) [m] plus a margin [m]."""
        x0 = math.floor((bounds[0] - margin) / resolution) * resolution
        y0 = math.floor((bounds[1] - margin) / resolution) * resolution
        cols = math.ceil((bounds[2] + margin - x0) / resolution)
        rows = math.ceil((bounds[3] + margin - y0) / resolution)
        return cls(resolution, (x0, y0), (rows, cols))

    def add_scan(self, pose, ranges, angle_min: float, angle_increment: float,
                 range_min: float, range_max: float) -> None:
        """Ray-trace one scan (ranges [m], beams from angle_min by angle_increment [rad] in the
        robot frame) from pose (x [m], y [m], theta [rad])."""
        _trace(self.logodds, self.origin[0], self.origin[1], self.resolution,
               float(pose[0]), float(pose[1]), float(pose[2]),
               np.ascontiguousarray(ranges, dtype=np.float32), float(angle_min),
               float(angle_increment), float(range_min), float(range_max),
               LOGODDS_FREE, LOGODDS_OCCUPIED, LOGODDS_CLAMP)

    def trinary(self, threshold: float = 0.5) -> np.ndarray:
        """int8 [rows, cols]: 100 where log-odds > threshold, 0 where < -threshold, else -1."""
        out = np.full(self.logodds.shape, mapserver.UNKNOWN, dtype=np.int8)
        out[self.logodds < -threshold] = mapserver.FREE
        out[self.logodds > threshold] = mapserver.OCCUPIED
        return out
