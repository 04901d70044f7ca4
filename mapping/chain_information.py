"""A chain edge's covariance from the match quality of the two scans it joins.

A robot's consecutive pose-graph nodes k, k+1 are joined by the relative motion its tracker
estimated. Each node's pose came from a scan match whose covariance Sigma (Hector:
sigma^2 H^-1 of the finest level, mapping.hector) says how well the map pinned it. The
edge's covariance is the first-order propagation of both through the relative pose
a^-1 b, in the tangent space gtsam's BetweenFactorPose2 whitens its error in:

    Sigma_edge = Ad(rel^-1) Sigma_a,body Ad(rel^-1)^T + Sigma_b,body

(Sigma_body = B^T Sigma B, B = diag(R(theta), 1): each match's map-frame covariance turned
into its own robot frame, so the result does not depend on the map frame). Hector's
covariance treats every endpoint's residual as independent and is several times too small
(`scale` multiplies its sigmas), and one bad Hessian must neither pin the chain nor free it:
each sigma is kept between the edge's motion-only sigmas (the floor: a good match never
makes the chain stiffer than the motion model) and `cap`, and the correlations at most
`max_correlation` (positive definite). The loop closer uses it in its final batch
(LoopClosureConfig.chain_match_live=False): the live graph keeps the motion sigmas, since
chain edges loosened live made the live trajectories, and the fleet's final one, worse
(docs/results.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ChainInformation:
    """How a match covariance becomes a chain edge's (see the module docstring).
    scale 0: the motion-only sigmas (no match covariance used)."""

    scale: float = 2.0  # Hector's sigmas x this
    cap_xy: float = 0.2  # [m] largest sigma of the edge's x, y
    cap_theta: float = 0.1  # [rad]
    max_correlation: float = 0.9


def body_covariance(theta: float, covariance) -> np.ndarray | None:
    """A pose covariance [3, 3] (x [m], y [m], theta [rad]) in the map frame turned into the
    robot frame at heading theta [rad]; None when it is missing or not finite."""
    if covariance is None:
        return None
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape == (6,):
        c = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
    if c.shape != (3, 3) or not np.all(np.isfinite(c)) or np.any(np.diag(c) < 0.0):
        return None
    with np.errstate(all="ignore"):  # a sender's absurd numbers: not a covariance, unknown
        scale = float(np.max(np.abs(c)))
        if scale > 0.0 and np.linalg.eigvalsh(c / scale).min() < -1e-9:
            return None
    co, si = math.cos(theta), math.sin(theta)
    b = np.array([[co, -si, 0.0], [si, co, 0.0], [0.0, 0.0, 1.0]])
    return b.T @ c @ b


def upper_triangle(covariance) -> tuple[float, ...]:
    """A 3x3 covariance as Registration.match_cov's 6 numbers (xx, xy, xt, yy, yt, tt);
    () when it is not finite (an unmatched scan, a degenerate Hessian)."""
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)) or np.any(np.diag(c) < 0.0):
        return ()
    return (float(c[0, 0]), float(c[0, 1]), float(c[0, 2]), float(c[1, 1]), float(c[1, 2]),
            float(c[2, 2]))


def chain_edge_covariance(body_a: np.ndarray, body_b: np.ndarray, relative, motion_sigmas,
                          info: ChainInformation) -> np.ndarray:
    """The covariance [3, 3] of the chain edge a -> b (relative: b seen from a, x [m], y [m],
    theta [rad]) from both nodes' robot-frame match covariances (body_covariance), each
    sigma kept between motion_sigmas (x [m], y [m], theta [rad]) and the caps."""
    x, y, t = (float(v) for v in relative)
    co, si = math.cos(t), math.sin(t)
    # rel^-1 = (-R^T p, -t); Ad(T) = [[R(t_T), (y_T, -x_T)], [0, 0, 1]]
    ix, iy = -(co * x + si * y), -(-si * x + co * y)
    ad = np.array([[co, si, iy], [-si, co, -ix], [0.0, 0.0, 1.0]])
    floor = np.asarray(motion_sigmas, dtype=np.float64)
    cap = np.maximum(np.array([info.cap_xy, info.cap_xy, info.cap_theta]), floor)
    with np.errstate(all="ignore"):  # overflow: an edge as loose as the caps allow
        s = ad @ body_a @ ad.T + body_b
        s = 0.5 * (s + s.T) * info.scale ** 2
        if not np.all(np.isfinite(s)):
            return np.diag(cap ** 2)
        sd = np.sqrt(np.maximum(np.diag(s), 1e-30))
        corr = np.clip(s / np.outer(sd, sd), -info.max_correlation, info.max_correlation)
    np.fill_diagonal(corr, 1.0)
    sd = np.clip(sd, floor, cap)
    edge = np.outer(sd, sd) * corr
    # clipped correlations need not form a positive definite matrix: then the sigmas alone
    if np.linalg.eigvalsh(corr).min() <= 1e-6:
        return np.diag(sd ** 2)
    return edge


def match_quality(match) -> tuple[tuple[float, ...], float]:
    """(Registration.match_cov, Registration.match_score) of a tracker's MatchResult, or
    ((), -1.0) for none (a scan not matched: the first, or before the map was ready)."""
    if match is None:
        return (), -1.0
    score = float(match.score)
    return upper_triangle(match.covariance), score if 0.0 <= score <= 1.0 else -1.0
