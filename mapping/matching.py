"""What every scan matcher returns, and the matcher choice."""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np

from mrmap.protocol.messages import Scan

from .errors import MappingError


class MatcherKind(enum.Enum):
    HECTOR = "hector"
    GMAPPING = "gmapping"


class MatchResult(NamedTuple):
    """Outcome of one Optimization step (Eq. 5).

    pose: (x [m], y [m], theta [rad]) in the map frame.
    covariance: 3x3 [m^2, m*rad, rad^2] (hector: from the inverse Gauss-Newton Hessian;
        gmapping: from the likelihood-weighted spread of the probed moves).
    score: matcher-specific quality, higher is better (hector: mean interpolated occupancy of
        the endpoints, 0..1; gmapping: gmapping's score, sum over beams of exp(-d^2/sigma)).
    converged: the optimizer reached a stable, well-conditioned optimum.
    iterations: Gauss-Newton steps (hector) or score evaluations (gmapping).

    A NamedTuple rather than a dataclass: it is built once per scan on the hot path.
    """

    pose: tuple[float, float, float]
    covariance: np.ndarray
    score: float
    converged: bool
    iterations: int


def matcher_inputs(scan: Scan, guess, matcher: str):
    """A matcher's checked inputs: the guess as finite floats (x [m], y [m], theta [rad]) and
    the ranges as contiguous float32 [m] (a copy only when they are not already)."""
    gx, gy, gt = (float(v) for v in guess)
    if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gt)):
        raise MappingError(f"{matcher}: guess must be finite, got {guess!r}")
    ranges = scan.ranges
    if ranges.dtype != np.float32 or not ranges.flags.c_contiguous:
        ranges = np.ascontiguousarray(ranges, dtype=np.float32)
    return gx, gy, gt, ranges
