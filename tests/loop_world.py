"""A synthetic corridor loop for the loop-closure tests and benchmark: a rectangular ring
corridor 3 m wide with notches and pillars along its walls (so a place is recognizable
along the corridor), a robot driving once around it and on, and a drifting pose estimate
(a heading bias per metre) of the kind a scan matcher accumulates."""

from __future__ import annotations

import math

import numpy as np
from synthetic_world import raycast

from mrmap.protocol import se2


def _box(x0, y0, x1, y1):
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


LOOP_SEGMENTS = np.array(
    _box(0.0, 0.0, 20.0, 12.0) + _box(3.0, 3.0, 17.0, 9.0)
    # pillars and notches at irregular places along the corridor
    + _box(6.0, 0.0, 6.4, 0.5) + _box(11.3, 2.5, 12.1, 3.0) + _box(19.4, 4.2, 20.0, 5.1)
    + _box(17.0, 7.0, 17.6, 7.3) + _box(9.0, 11.2, 9.3, 12.0) + _box(4.4, 9.0, 5.6, 9.4)
    + _box(0.0, 7.7, 0.7, 8.0) + _box(2.5, 4.6, 3.0, 5.6) + _box(14.5, 1.1, 14.9, 1.5)
    + _box(2.0, 10.0, 2.3, 10.3),
    dtype=np.float64)

# the corridor's centre line, counter-clockwise from the lower-left corner
_CORNERS = [(1.5, 1.5), (18.5, 1.5), (18.5, 10.5), (1.5, 10.5), (1.5, 1.5), (10.0, 1.5)]


def loop_path(step: float = 0.25) -> np.ndarray:
    """True poses [n, 3] every `step` metres along the centre line: once around and 8.5 m on
    (turning on the spot at each corner in 4 steps)."""
    poses = []
    for (x0, y0), (x1, y1) in zip(_CORNERS[:-1], _CORNERS[1:], strict=True):
        heading = math.atan2(y1 - y0, x1 - x0)
        if poses:
            start = poses[-1][2]
            turn = (heading - start + math.pi) % (2 * math.pi) - math.pi
            for k in range(1, 5):
                poses.append((x0, y0, start + turn * k / 4))
        n = int(round(math.hypot(x1 - x0, y1 - y0) / step))
        for k in range(n):
            poses.append((x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n, heading))
    return np.asarray(poses)


def drifted(truth: np.ndarray, bias_per_m: float, rng: np.random.Generator,
            noise_xy: float = 0.002, noise_theta: float = 0.001) -> np.ndarray:
    """The truth's relative motions re-composed with a heading error of bias_per_m [rad/m]
    plus small noise: a drifting estimate that starts at the truth."""
    out = [tuple(truth[0])]
    for a, b in zip(truth[:-1], truth[1:], strict=True):
        rel = se2.between(tuple(a), tuple(b))
        dist = math.hypot(rel[0], rel[1])
        noisy = (rel[0] + rng.normal(0, noise_xy), rel[1] + rng.normal(0, noise_xy),
                 rel[2] + bias_per_m * dist + rng.normal(0, noise_theta))
        out.append(se2.compose(out[-1], noisy))
    return np.asarray(out)


def loop_scans(truth: np.ndarray, rng: np.random.Generator, noise: float = 0.01):
    """A 360-beam, 360-degree, 12 m scan from every true pose."""
    return [raycast(tuple(p), LOOP_SEGMENTS, n_beams=360, fov=math.radians(359.0),
                    range_max=12.0, noise=noise, rng=rng, stamp=0.1 * k)
            for k, p in enumerate(truth)]
