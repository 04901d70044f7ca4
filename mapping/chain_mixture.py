"""A chain edge that may be a tracker's jump: two noise components, chosen at the estimate.

A robot's chain edge says how its tracker moved between two registrations. Where that step
disagrees with the robot's odometry by more than `min_xy` or `min_theta`, either the tracker
jumped (it locked onto another robot's pass drawn from a drifted map) or the odometry
glitched; neither the match's covariance nor its score tells which. Such an edge gets two
components in the final batch: its own covariance, and a loose one (that covariance plus the
disagreement squared on its diagonal). Every such edge starts loose; after each optimization
each keeps the component under which its residual is the more likely (weights 1 -
`loose_weight` and `loose_weight`: a max-mixture, Olson and Agarwal 2012), and the graph is
optimized again, at most `rounds` times. A jump that the closures contradict stays loose and
they undo it; where they agree with the tracker (the odometry glitched) the edge goes back
to its own covariance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mrmap.protocol import se2


@dataclass(frozen=True)
class JumpRule:
    """Which chain edges get the loose component and how likely it is (module docstring).
    rounds 0: none (every edge its own covariance)."""

    min_xy: float = 0.1  # [m] step against odometry, either axis's share of the distance
    min_theta: float = 0.1  # [rad]
    loose_weight: float = 0.1
    rounds: int = 3


def odometry_disagreement(step, odom_step) -> np.ndarray:
    """|the tracker's step (x [m], y [m], theta [rad], robot frame) seen from the odometry's|
    per axis [3]."""
    return np.abs(np.asarray(se2.between(tuple(odom_step), tuple(step)), dtype=np.float64))


def is_candidate(disagreement: np.ndarray, rule: JumpRule) -> bool:
    """Whether a chain edge with this odometry disagreement gets the loose component."""
    return rule.rounds > 0 and (math.hypot(disagreement[0], disagreement[1]) > rule.min_xy
                                or disagreement[2] > rule.min_theta)


def loose_covariance(covariance: np.ndarray, disagreement: np.ndarray) -> np.ndarray:
    """The loose component [3, 3]: the edge's covariance plus the disagreement squared."""
    return np.asarray(covariance, dtype=np.float64) + np.diag(np.square(disagreement))


def prefers_loose(residual: np.ndarray, tight: np.ndarray, loose: np.ndarray,
                  loose_weight: float) -> bool:
    """Whether the edge's residual (x [m], y [m], theta [rad]) is more likely under the
    loose component (each a zero-mean Gaussian with its weight) than under the tight one."""
    def cost(cov: np.ndarray, weight: float) -> float:
        return float(0.5 * residual @ np.linalg.solve(cov, residual)
                     + 0.5 * math.log(np.linalg.det(cov)) - math.log(weight))
    return cost(loose, loose_weight) < cost(tight, 1.0 - loose_weight)


def edge_residual(relative, pose_i, pose_j) -> np.ndarray:
    """The edge i -> j's measured relative pose against the estimates' (x [m], y [m], theta
    [rad], in the measurement's frame)."""
    return np.asarray(se2.between(tuple(relative), se2.between(tuple(pose_i), tuple(pose_j))),
                      dtype=np.float64)
