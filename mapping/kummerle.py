"""The relative-pose metric of Kümmerle et al. 2009 ("On measuring the accuracy of SLAM
algorithms", Autonomous Robots 27(4)), exactly as in ../shared/datasets/README.md.

For every relation (t_i, t_j, δ*_ij), with x̂(t) the estimated pose at a stamp:

    δ_ij = x̂(t_i)⁻¹ ⊕ x̂(t_j)                       (in the frame of the pose at t_i)
    e_ij = (δ*_ij)⁻¹ ⊕ δ_ij
    ε_t  = ‖(e_x, e_y)‖ = ‖t(δ_ij) − t(δ*_ij)‖       [m]
    ε_r  = |wrap(θ(δ_ij) − θ(δ*_ij))|                [deg in the report]

Reported: mean ± std (population) of the absolute and of the squared errors, and the
maximum. Poses are looked up at the relation stamps: an exact stamp match (within
``exact_dt``), else linear interpolation between the two bracketing poses (angle along the
short arc) when they are at most ``max_gap`` apart; a relation whose stamps are not covered
is skipped and counted.
"""

from __future__ import annotations

import numpy as np

from mrmap.protocol.se2 import wrap_angle

from .errors import MappingError


class KummerleError(MappingError):
    """Bad input to the relative-pose metric (shapes, unsorted stamps)."""


def poses_at(stamps, poses, query, *, exact_dt: float = 1e-6,
             max_gap: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Poses [k, 3] at the query stamps and a bool mask of the ones covered.

    stamps [n] (any order), poses [n, 3] (x [m], y [m], θ [rad]); query [k] [s]."""
    s = np.asarray(stamps, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(query, dtype=np.float64)
    if s.size != p.shape[0]:
        raise KummerleError(f"poses_at: {s.size} stamps but {p.shape[0]} poses")
    out = np.zeros((q.size, 3))
    if s.size == 0:
        return out, np.zeros(q.size, dtype=bool)
    order = np.argsort(s, kind="stable")
    s, p = s[order], p[order]
    hi = np.clip(np.searchsorted(s, q), 0, s.size - 1)
    lo = np.clip(hi - 1, 0, s.size - 1)
    exact_hi = np.abs(s[hi] - q) <= exact_dt
    exact_lo = np.abs(s[lo] - q) <= exact_dt
    inside = (q > s[0]) & (q < s[-1]) & (s[hi] - s[lo] <= max_gap) & (hi > lo)
    gap = np.where(hi > lo, s[hi] - s[lo], 1.0)
    w = np.clip((q - s[lo]) / gap, 0.0, 1.0)
    out[:, :2] = p[lo, :2] + w[:, None] * (p[hi, :2] - p[lo, :2])
    out[:, 2] = wrap_angle(p[lo, 2] + w * wrap_angle(p[hi, 2] - p[lo, 2]))
    out[exact_lo] = p[lo[exact_lo]]
    out[exact_hi] = p[hi[exact_hi]]
    return out, exact_lo | exact_hi | inside


def relative_errors(pose_i: np.ndarray, pose_j: np.ndarray, reference: np.ndarray):
    """(ε_t [m], ε_r [rad]) per relation, from estimated poses at t_i and t_j ([k, 3] each)
    and the reference relative poses δ*_ij ([k, 3]: dx, dy in frame i, dθ)."""
    pi = np.asarray(pose_i, dtype=np.float64).reshape(-1, 3)
    pj = np.asarray(pose_j, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    c, s = np.cos(pi[:, 2]), np.sin(pi[:, 2])
    dx, dy = pj[:, 0] - pi[:, 0], pj[:, 1] - pi[:, 1]
    # δ = x_i⁻¹ ⊕ x_j: the translation rotated into frame i
    delta_x = c * dx + s * dy
    delta_y = -s * dx + c * dy
    delta_t = wrap_angle(pj[:, 2] - pi[:, 2])
    eps_t = np.hypot(delta_x - ref[:, 0], delta_y - ref[:, 1])
    eps_r = np.abs(wrap_angle(delta_t - ref[:, 2]))
    return eps_t, eps_r


def _relations_array(relations) -> np.ndarray:
    rel = np.asarray(relations, dtype=np.float64)
    if rel.ndim != 2 or rel.shape[1] not in (5, 8):
        raise KummerleError(f"relations: need [k, 5] (t_i, t_j, dx, dy, dyaw) or [k, 8] "
                            f"(the file's columns), got shape {rel.shape}")
    if rel.shape[1] == 8:  # t_i t_j dx dy dz droll dpitch dyaw
        rel = rel[:, [0, 1, 2, 3, 7]]
    return rel


def _stats(values: np.ndarray) -> tuple[float, float, float]:
    if values.size == 0:
        return float("nan"), float("nan"), float("nan")
    return float(values.mean()), float(values.std()), float(values.max())


def kummerle_metric(stamps, poses, relations, *, exact_dt: float = 1e-6,
                    max_gap: float = 1.0) -> dict:
    """The metric over a trajectory (stamps [n] [s], poses [n, 3]) and relations ([k, 5] or
    the file's [k, 8] columns). Returns the report's ``kummerle`` dict: trans_mean_m,
    trans_std_m, trans_max_m, rot_mean_deg, rot_std_deg, rot_max_deg, trans_sq_mean_m2,
    trans_sq_std_m2, rot_sq_mean_deg2, rot_sq_std_deg2, n (relations scored), skipped."""
    rel = _relations_array(relations)
    pi, ok_i = poses_at(stamps, poses, rel[:, 0], exact_dt=exact_dt, max_gap=max_gap)
    pj, ok_j = poses_at(stamps, poses, rel[:, 1], exact_dt=exact_dt, max_gap=max_gap)
    ok = ok_i & ok_j
    eps_t, eps_r = relative_errors(pi[ok], pj[ok], rel[ok, 2:5])
    eps_r = np.degrees(eps_r)
    t_mean, t_std, t_max = _stats(eps_t)
    r_mean, r_std, r_max = _stats(eps_r)
    t2_mean, t2_std, _ = _stats(eps_t ** 2)
    r2_mean, r2_std, _ = _stats(eps_r ** 2)
    return {"trans_mean_m": t_mean, "trans_std_m": t_std, "trans_max_m": t_max,
            "rot_mean_deg": r_mean, "rot_std_deg": r_std, "rot_max_deg": r_max,
            "trans_sq_mean_m2": t2_mean, "trans_sq_std_m2": t2_std,
            "rot_sq_mean_deg2": r2_mean, "rot_sq_std_deg2": r2_std,
            "n": int(ok.sum()), "skipped": int((~ok).sum())}

