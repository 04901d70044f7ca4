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
    if len(guess) != 3:
        raise MappingError(f"{matcher}: guess must be (x, y, theta), got {guess!r}")
    gx, gy, gt = float(guess[0]), float(guess[1]), float(guess[2])
    if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gt)):
        raise MappingError(f"{matcher}: guess must be finite, got {guess!r}")
    return gx, gy, gt, kernel_ranges(scan.ranges)


def kernel_ranges(ranges: np.ndarray) -> np.ndarray:
    """Ranges [m] as the kernels take them: one-dimensional, contiguous, writable float32 (a
    copy only when they are not). Writable because numba types a read-only array (a decoded
    scan's view of its message) apart: every kernel would compile and load twice."""
    if ranges.dtype is not _FLOAT32 or not ranges.flags.c_contiguous or ranges.ndim != 1 \
            or not ranges.flags.writeable:
        ranges = np.array(ranges, dtype=np.float32, order="C").ravel()
    return ranges


_FLOAT32 = np.dtype(np.float32)
