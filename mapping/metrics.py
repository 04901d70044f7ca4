"""Map and trajectory accuracy: the paper's average grid distance, ATE, coverage.

Pure functions over arrays. Grids are [rows = y, cols = x] with row 0 the LOWEST y (the
TileStore / map_server-array convention); a grid's ``origin`` is the world (x, y) [m] of
the lower-left corner of cell [0, 0].

Average grid distance (docs/design.md, Evaluation): every occupied cell of a *source* grid is
paired with the nearest occupied cell of a *target* grid; the figure is the mean Euclidean
distance of those pairs, in cells and in metres. Computed with an exact Euclidean distance
transform (Felzenszwalb & Huttenlocher's 1-D squared EDT applied per axis), so it is exact,
not a kernel search. Both directions are reported:

* truth -> map (the paper's): how far each ground-truth wall is from the mapped one;
* map -> truth: how far each mapped wall is from a real one, so spurious walls count.

Which ground-truth cells count (truth -> map): walls that no robot ever saw would dominate
the figure without saying anything about the mapper, so the headline figure counts only the
ground-truth occupied cells within ``reach_cells`` (default 2 cells, Euclidean) of a cell
the result knows as FREE -- a wall is observed exactly when beams ended on it, which makes
the cells in front of it free. The unrestricted figure (every ground-truth occupied cell)
is reported beside it.

Different origins: both grids must have the same resolution. Their origins are brought onto
one lattice by rounding the origin offset to whole cells; the sub-cell remainder (0 when
both are anchored on the same lattice, e.g. at world 0) is ignored and reported as
``snap_residual_m``.

Cell classes of a result: map_server's thresholds on the occupancy probability p --
occupied p > 0.65, free p < 0.196, anything else unknown (what the saved map.pgm holds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.mapserver import SAVE_FREE_THRESH, SAVE_OCCUPIED_THRESH

from .errors import MappingError

TRI_UNKNOWN, TRI_FREE, TRI_OCCUPIED = -1, 0, 100
DEFAULT_REACH_CELLS = 2.0


class MetricsError(MappingError):
    """Bad input to a metric (shapes, resolutions, empty trajectories)."""


# ---------------------------------------------------------------------------------------
# classification


def trinary_from_logodds(logodds: np.ndarray, occupied_thresh: float = SAVE_OCCUPIED_THRESH,
                         free_thresh: float = SAVE_FREE_THRESH) -> np.ndarray:
    """Log-odds grid -> int8 trinary (-1 unknown / 0 free / 100 occupied) by map_server's
    thresholds on p: occupied p > occupied_thresh, free p < free_thresh."""
    lo = np.asarray(logodds, dtype=np.float64)
    occ_lo = math.log(occupied_thresh / (1.0 - occupied_thresh))
    free_lo = math.log(free_thresh / (1.0 - free_thresh))
    out = np.full(lo.shape, TRI_UNKNOWN, dtype=np.int8)
    out[lo < free_lo] = TRI_FREE
    out[lo > occ_lo] = TRI_OCCUPIED
    return out


# ---------------------------------------------------------------------------------------
# exact Euclidean distance transform


@njit(cache=True)
def _edt_1d(f, n, d, v, z):
    """Squared distance d[q] = min_p (q - p)^2 + f[p] over the finite f (Felzenszwalb &
    Huttenlocher 2012, lower envelope of parabolas); all +inf when no f is finite."""
    k = -1
    for q in range(n):
        if not math.isfinite(f[q]):
            continue
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -np.inf
            z[1] = np.inf
            continue
        p = v[k]
        s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * q - 2.0 * p)
        while s <= z[k]:  # z[0] = -inf stops this at k = 0
            k -= 1
            p = v[k]
            s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * q - 2.0 * p)
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf
    if k < 0:
        for q in range(n):
            d[q] = np.inf
        return
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        p = v[k]
        d[q] = (q - p) * (q - p) + f[p]


@njit(cache=True)
def _edt_2d(feature):
    rows, cols = feature.shape
    n = max(rows, cols)
    f = np.empty(n)
    d = np.empty(n)
    v = np.empty(n, dtype=np.int64)
    z = np.empty(n + 1)
    out = np.empty((rows, cols))
    for c in range(cols):  # along y
        for r in range(rows):
            f[r] = 0.0 if feature[r, c] else np.inf
        _edt_1d(f, rows, d, v, z)
        for r in range(rows):
            out[r, c] = d[r]
    for r in range(rows):  # along x
        for c in range(cols):
            f[c] = out[r, c]
        _edt_1d(f, cols, d, v, z)
        for c in range(cols):
            out[r, c] = d[c]
    return out


def squared_distance_transform(feature: np.ndarray) -> np.ndarray:
    """For every cell, the squared Euclidean distance [cells^2] to the nearest True cell of
    ``feature`` (bool [rows, cols]); +inf everywhere if there is none. Exact."""
    feature = np.ascontiguousarray(np.asarray(feature, dtype=np.bool_))
    if feature.ndim != 2:
        raise MetricsError(f"distance transform: need a 2-D mask, got shape {feature.shape}")
    if feature.size == 0:
        return np.zeros(feature.shape)
    return _edt_2d(feature)


# ---------------------------------------------------------------------------------------
# aligning two grids


@dataclass(frozen=True)
class CommonFrame:
    """Two grids placed in one array frame: grid k occupies rows [r_k, r_k + h_k) and cols
    [c_k, c_k + w_k) of a (rows, cols) canvas whose cell [0, 0] has world corner ``origin``."""

    shape: tuple[int, int]
    origin: tuple[float, float]
    offsets: tuple[tuple[int, int], tuple[int, int]]  # (row, col) of each grid
    snap_residual_m: float

    def place(self, k: int, grid: np.ndarray, fill) -> np.ndarray:
        out = np.full(self.shape, fill, dtype=grid.dtype)
        r, c = self.offsets[k]
        out[r:r + grid.shape[0], c:c + grid.shape[1]] = grid
        return out


def common_frame(shape_a, origin_a, shape_b, origin_b, resolution: float) -> CommonFrame:
    """Place grid b beside grid a on a's lattice; b's origin offset is rounded to cells."""
    if not (math.isfinite(resolution) and resolution > 0):
        raise MetricsError(f"resolution must be > 0, got {resolution!r}")
    fx = (origin_b[0] - origin_a[0]) / resolution
    fy = (origin_b[1] - origin_a[1]) / resolution
    dc, dr = round(fx), round(fy)
    residual = math.hypot(fx - dc, fy - dr) * resolution
    r0, c0 = min(0, dr), min(0, dc)
    r1 = max(shape_a[0], dr + shape_b[0])
    c1 = max(shape_a[1], dc + shape_b[1])
    return CommonFrame(shape=(r1 - r0, c1 - c0),
                       origin=(origin_a[0] + c0 * resolution, origin_a[1] + r0 * resolution),
                       offsets=((-r0, -c0), (dr - r0, dc - c0)), snap_residual_m=residual)


# ---------------------------------------------------------------------------------------
# average grid distance


def mean_nearest_distance(source: np.ndarray, target: np.ndarray) -> tuple[float, int]:
    """Mean Euclidean distance [cells] from each True cell of ``source`` to the nearest True
    cell of ``target`` (same-shape bool arrays), and the number of source cells. NaN when
    either is empty."""
    source = np.asarray(source, dtype=bool)
    n = int(source.sum())
    if n == 0 or not np.any(target):
        return float("nan"), n
    d2 = squared_distance_transform(target)
    return float(np.sqrt(d2[source]).mean()), n


@dataclass(frozen=True)
class MapAccuracy:
    """Average grid distances [cells] and coverage of a result against ground truth."""

    resolution: float
    truth_to_map_cells: float  # observed ground-truth walls only (the headline figure)
    truth_to_map_all_cells: float  # every ground-truth occupied cell
    map_to_truth_cells: float  # every occupied cell of the result
    truth_cells_counted: int
    truth_cells_all: int
    map_cells: int
    coverage: float  # fraction of ground-truth free cells known free in the result (or NaN)
    snap_residual_m: float

    def as_dict(self) -> dict:
        r = self.resolution
        return {
            "avg_grid_distance_m": self.truth_to_map_cells * r,
            "avg_grid_distance_cells": self.truth_to_map_cells,
            "avg_grid_distance_map_to_truth_m": self.map_to_truth_cells * r,
            "avg_grid_distance_map_to_truth_cells": self.map_to_truth_cells,
            "avg_grid_distance_all_truth_m": self.truth_to_map_all_cells * r,
            "avg_grid_distance_all_truth_cells": self.truth_to_map_all_cells,
            "truth_occupied_cells_counted": self.truth_cells_counted,
            "truth_occupied_cells": self.truth_cells_all,
            "map_occupied_cells": self.map_cells,
            "coverage": self.coverage,
            "snap_residual_m": self.snap_residual_m,
        }


def map_accuracy(truth: np.ndarray, truth_origin, result: np.ndarray, result_origin,
                 resolution: float, *, reach_cells: float = DEFAULT_REACH_CELLS) -> MapAccuracy:
    """Score a result grid against ground truth.

    truth: int8 trinary (-1 / 0 free / 100 occupied; its free cells are the reachable
        interior used for coverage) or a bool occupancy mask (then coverage is NaN).
    result: int8 trinary of the map (see ``trinary_from_logodds``).
    origins: world (x, y) [m] of each grid's cell [0, 0] corner; resolution [m/cell].
    reach_cells: a ground-truth occupied cell counts in the headline truth -> map figure
        when a result-free cell lies within this Euclidean distance [cells].
    """
    truth = np.asarray(truth)
    result = np.asarray(result)
    if truth.ndim != 2 or result.ndim != 2:
        raise MetricsError(f"map_accuracy: grids must be 2-D, got {truth.shape}, {result.shape}")
    if truth.dtype == np.bool_:
        truth_occ, truth_free = truth, None
    else:
        truth_occ, truth_free = truth == TRI_OCCUPIED, truth == TRI_FREE
    frame = common_frame(truth.shape, truth_origin, result.shape, result_origin, resolution)
    t_occ = frame.place(0, truth_occ, False)
    m_occ = frame.place(1, result == TRI_OCCUPIED, False)
    m_free = frame.place(1, result == TRI_FREE, False)

    observed = squared_distance_transform(m_free) <= reach_cells * reach_cells
    t_counted = t_occ & observed
    t2m, n_counted = mean_nearest_distance(t_counted, m_occ)
    t2m_all, n_all = mean_nearest_distance(t_occ, m_occ)
    m2t, n_map = mean_nearest_distance(m_occ, t_occ)
    coverage = float("nan")
    if truth_free is not None:
        t_free = frame.place(0, truth_free, False)
        total = int(t_free.sum())
        coverage = float((t_free & m_free).sum() / total) if total else float("nan")
    return MapAccuracy(resolution=float(resolution), truth_to_map_cells=t2m,
                       truth_to_map_all_cells=t2m_all, map_to_truth_cells=m2t,
                       truth_cells_counted=n_counted, truth_cells_all=n_all, map_cells=n_map,
                       coverage=coverage, snap_residual_m=frame.snap_residual_m)


# ---------------------------------------------------------------------------------------
# trajectories


def associate_stamps(stamps_a, stamps_b, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (ia, ib) matching each stamp of a to the nearest stamp of b within
    ``max_dt`` [s] (exact when 0). Pairs are one-to-one in a's order."""
    a = np.asarray(stamps_a, dtype=np.float64)
    b = np.asarray(stamps_b, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.argsort(b, kind="stable")
    bs = b[order]
    k = np.clip(np.searchsorted(bs, a), 1, bs.size - 1) if bs.size > 1 else np.zeros(
        a.size, dtype=np.int64)
    if bs.size > 1:
        left = np.abs(a - bs[k - 1]) <= np.abs(bs[k] - a)
        k = np.where(left, k - 1, k)
    ok = np.abs(bs[k] - a) <= max_dt + 1e-12
    return np.flatnonzero(ok), order[k[ok]]


def align_se2(src_xy: np.ndarray, dst_xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares rotation angle [rad] and translation [m] with dst ~ R src + t
    (Umeyama 1991 without scale)."""
    src = np.asarray(src_xy, dtype=np.float64)
    dst = np.asarray(dst_xy, dtype=np.float64)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    # for 2-D rotations the optimum has a closed form
    theta = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
                       float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    return theta, md - rot @ ms


@dataclass(frozen=True)
class TrajectoryError:
    """Translational errors [m] of associated poses."""

    errors: np.ndarray  # per associated pose [m]
    n_unmatched: int

    @property
    def n(self) -> int:
        return int(self.errors.size)

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.errors ** 2))) if self.n else float("nan")

    def as_dict(self) -> dict:
        e = self.errors
        nan = float("nan")
        return {"ate_rmse_m": self.rmse, "ate_mean_m": float(e.mean()) if self.n else nan,
                "ate_max_m": float(e.max()) if self.n else nan, "n": self.n,
                "unmatched": self.n_unmatched}


def absolute_trajectory_error(est_stamps, est_poses, true_stamps, true_poses, *,
                              max_dt: float = 1e-3, align: bool = False) -> TrajectoryError:
    """ATE: translational distance [m] between each estimated pose and the true pose at the
    nearest stamp (within max_dt [s]). No alignment by default -- initial poses are known,
    so the estimate lives in the truth's frame; ``align`` fits an SE(2) transform first."""
    ep = np.asarray(est_poses, dtype=np.float64).reshape(-1, 3)
    tp = np.asarray(true_poses, dtype=np.float64).reshape(-1, 3)
    if len(est_stamps) != len(ep) or len(true_stamps) != len(tp):
        raise MetricsError("ATE: stamps and poses differ in length")
    ie, it = associate_stamps(est_stamps, true_stamps, max_dt)
    e_xy, t_xy = ep[ie, :2], tp[it, :2]
    if align and len(ie) >= 2:
        theta, t = align_se2(e_xy, t_xy)
        c, s = math.cos(theta), math.sin(theta)
        e_xy = e_xy @ np.array([[c, s], [-s, c]]) + t
    err = np.linalg.norm(e_xy - t_xy, axis=1) if len(ie) else np.zeros(0)
    return TrajectoryError(errors=err, n_unmatched=len(ep) - len(ie))


def ate_report(estimates: dict, truths: dict, *, max_dt: float = 1e-3,
               align: bool = False) -> dict:
    """ATE per robot and over all robots' poses pooled.

    estimates / truths: robot_id -> (stamps [n], poses [n, 3]). Returns
    {"ate_rmse_m": overall, "per_robot": {id: {...TrajectoryError.as_dict()}}}."""
    per, pooled = {}, []
    for rid, (stamps, poses) in estimates.items():
        if rid not in truths:
            continue
        ts, tp = truths[rid]
        err = absolute_trajectory_error(stamps, poses, ts, tp, max_dt=max_dt, align=align)
        per[str(rid)] = err.as_dict()
        pooled.append(err.errors)
    allerr = np.concatenate(pooled) if pooled else np.zeros(0)
    overall = TrajectoryError(errors=allerr, n_unmatched=0)
    return {"ate_rmse_m": overall.rmse, "ate_max_m": overall.as_dict()["ate_max_m"],
            "per_robot": per}
