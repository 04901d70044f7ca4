"""Scan -> beam endpoints in the robot frame, the matchers' input.

A beam counts as a hit when range_min <= r < min(range_max, usable_range) and r is finite;
no-hit beams carry no endpoint (they only clear free space, which RegisterScan handles).
The sensor's usable range is put into the scan once where it enters the mapping
(`within_usable_range`), so the stages read range_max alone.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.messages import Scan

from .matching import kernel_ranges


def scan_endpoints(scan: Scan, usable_range: float = math.inf) -> np.ndarray:
    """Endpoints [n, 2] (float64, metres, robot frame) of the hit beams of a scan, in beam
    order. usable_range [m] caps the ranges that count as hits."""
    ranges = kernel_ranges(scan.ranges)
    out = np.empty((ranges.shape[0], 2), dtype=np.float64)
    n = endpoints_kernel(ranges, float(scan.angle_min), float(scan.angle_increment),
                         float(scan.range_min), hit_limit(scan, usable_range), out)
    return out[:n]


def within_usable_range(scan: Scan, usable_range: float) -> Scan:
    """The scan with range_max lowered to the usable range [m] (mapping.config.SensorConfig),
    the same object when it is not above it."""
    if scan.range_max <= usable_range:
        return scan
    return dataclasses.replace(scan, range_max=float(usable_range))


def hit_limit(scan: Scan, usable_range: float = math.inf) -> float:
    """Ranges strictly below this [m] are hits."""
    return float(min(scan.range_max, usable_range))


@njit(cache=True)
def endpoints_kernel(ranges, angle_min, angle_increment, range_min, range_limit, out):
    """Fill out[:n] with the hit endpoints; return n. cos/sin by rotation recurrence (one
    trig pair per scan, not per beam); the drift over 1,000 beams is ~1e-13."""
    c, s = math.cos(angle_min), math.sin(angle_min)
    ci, si = math.cos(angle_increment), math.sin(angle_increment)
    n = 0
    for k in range(ranges.shape[0]):
        r = ranges[k]
        if r >= range_min and r < range_limit:  # NaN fails both
            out[n, 0] = r * c
            out[n, 1] = r * s
            n += 1
        c, s = c * ci - s * si, s * ci + c * si
    return n
