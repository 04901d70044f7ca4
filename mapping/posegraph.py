"""A 2D pose graph over gtsam: Pose2 nodes, BetweenFactorPose2 edges, iSAM2.

Nodes are registered scans (x [m], y [m], theta [rad], map frame). Edges: each robot's
consecutive registrations (the relative motion its tracker estimated, Gaussian) and loop
closures (a correlative match, behind a Cauchy kernel so that a wrong closure that slipped
past the matcher's checks is down-weighted instead of bending the map). Each robot's first
node is anchored by a tight prior at its known start. iSAM2 (Kaess et al. 2012) keeps the
factorization between updates: adding a chain node is cheap, and an update after a closure
relinearizes only what the closure moved.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from .errors import MappingError

_ANCHOR_SIGMAS = np.array([1e-4, 1e-4, 1e-5])  # [m, m, rad] prior on a robot's start


class PoseGraphError(MappingError):
    """An edge to a node that does not exist, or a bad pose or sigma."""


class PoseGraph:
    """Nodes 0..n-1, added in order. closure_kernel: the Cauchy kernel's width in whitened
    units (a closure off by this many sigmas weighs half)."""

    def __init__(self, closure_kernel: float = 1.0, relinearize_threshold: float = 0.05):
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(float(closure_kernel))
        self._params = params
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._all_factors = gtsam.NonlinearFactorGraph()  # every edge and prior, as iSAM2 has them
        # ... as batch_optimize solves them (an edge may have a noise of its own there)
        self._batch_factors = gtsam.NonlinearFactorGraph()
        self._odometry_edges: dict[int, tuple] = {}  # batch factor index -> (i, j, relative)
        self._batch_result = None  # batch_solve's gtsam.Values, until restart_incremental
        self._poses = np.zeros((64, 3))  # latest estimates, rows 0..n-1
        self._n = 0
        self.closures = 0

    def __len__(self) -> int:
        return self._n

    def add_node(self, guess, anchored: bool = False) -> int:
        """A new node at the pose guess; anchored: a robot's first node (fixed at guess)."""
        x, y, t = _pose_tuple(guess)
        i = self._n
        if i == len(self._poses):
            self._poses = np.concatenate([self._poses, np.zeros_like(self._poses)])
        self._poses[i] = (x, y, t)
        self._n += 1
        self._pending_values.insert(i, gtsam.Pose2(x, y, t))
        if anchored:
            prior = gtsam.PriorFactorPose2(
                i, gtsam.Pose2(x, y, t), gtsam.noiseModel.Diagonal.Sigmas(_ANCHOR_SIGMAS))
            self._pending_factors.add(prior)
            self._all_factors.add(prior)
            self._batch_factors.add(prior)
        return i

    def add_odometry(self, i: int, j: int, relative, sigmas, covariance=None,
                     batch_covariance=None) -> int:
        """Edge i -> j: pose j seen from pose i (x [m], y [m], theta [rad]), Gaussian with
        sigmas (x [m], y [m], theta [rad]), or with the full covariance [3, 3] (gtsam's
        tangent of the relative pose) when one is given; batch_covariance: the edge's
        covariance in batch_optimize alone (None: the same as in iSAM2). Returns the edge's
        index among the batch's edges (batch_solve's `covariances`)."""
        self._add(i, j, relative, _noise(sigmas) if covariance is None
                  else _full_noise(covariance),
                  None if batch_covariance is None else _full_noise(batch_covariance))
        index = self._batch_factors.size() - 1
        self._odometry_edges[index] = (i, j, _pose_tuple(relative))
        return index

    def add_closure(self, i: int, j: int, relative, sigmas, batch_sigmas=None) -> None:
        """A loop-closure edge i -> j, robust (Cauchy) with sigmas (x [m], y [m], theta
        [rad]); batch_sigmas: the edge's sigmas in batch_optimize alone (None: the same)."""
        self._add(i, j, relative, gtsam.noiseModel.Robust.Create(self._kernel, _noise(sigmas)),
                  None if batch_sigmas is None else
                  gtsam.noiseModel.Robust.Create(self._kernel, _noise(batch_sigmas)))
        self.closures += 1

    def pose(self, i: int) -> tuple[float, float, float]:
        """The latest estimate of node i (the guess until an optimization moved it)."""
        x, y, t = self._poses[i].tolist()
        return (x, y, t)

    def poses(self) -> np.ndarray:
        """Every node's latest estimate [n, 3] (a view: do not write into it)."""
        return self._poses[:self._n]

    def optimize(self, extra_iterations: int = 1) -> np.ndarray:
        """Hand the pending nodes and edges to iSAM2, run extra_iterations more updates (the
        robust kernel's weights settle over relinearizations); returns every node's
        estimate [n, 3]."""
        self._isam.update(self._pending_factors, self._pending_values)
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        for _ in range(max(0, int(extra_iterations))):
            self._isam.update()
        est = np.asarray(gtsam.utilities.extractPose2(self._isam.calculateEstimate()),
                         dtype=np.float64).reshape(-1, 3)
        self._poses[:len(est)] = est
        return self._poses[:self._n].copy()

    def batch_optimize(self, max_iterations: int = 100) -> np.ndarray:
        """Levenberg-Marquardt over every node and edge at once, from the latest estimate
        (iSAM2 relinearizes only what moved past its threshold, so its estimate can stop
        short of the optimum); iSAM2 restarts from the result, so the graph stays
        incremental. Returns every node's estimate [n, 3]."""
        poses = self.batch_solve(max_iterations=max_iterations)
        self.restart_incremental()
        return poses

    def batch_solve(self, covariances: dict | None = None, max_iterations: int = 100,
                    from_incremental: bool = True) -> np.ndarray:
        """batch_optimize's Levenberg-Marquardt, with the odometry edges at the indices of
        `covariances` (add_odometry's) Gaussian with the covariance [3, 3] given there
        instead, and without restarting iSAM2 (restart_incremental does). from_incremental:
        from iSAM2's estimate with the pending nodes and edges in (False: from the latest
        estimate as it is, a previous batch_solve's). Returns every node's estimate [n, 3]."""
        if from_incremental:
            self.optimize(extra_iterations=0)  # pending nodes and edges in first
        if self._n == 0:
            return self._poses[:0].copy()
        factors = self._batch_factors
        if covariances:
            factors = gtsam.NonlinearFactorGraph(self._batch_factors)
            for index, covariance in covariances.items():
                i, j, relative = self._odometry_edges[index]
                factors.replace(index, gtsam.BetweenFactorPose2(
                    i, j, gtsam.Pose2(*relative), _full_noise(covariance)))
        values = gtsam.Values()
        for i in range(self._n):
            x, y, t = self._poses[i].tolist()
            values.insert(i, gtsam.Pose2(x, y, t))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(int(max_iterations))
        result = gtsam.LevenbergMarquardtOptimizer(factors, values, params).optimize()
        self._batch_result = result
        est = np.asarray(gtsam.utilities.extractPose2(result), dtype=np.float64).reshape(-1, 3)
        self._poses[:len(est)] = est
        return self._poses[:self._n].copy()

    def checkpoint(self) -> tuple:
        """The latest estimate and the last batch_solve's result, for restore."""
        return self._poses[:self._n].copy(), self._batch_result

    def restore(self, checkpoint: tuple) -> None:
        """Back to a checkpoint's estimate (no node added since)."""
        poses, self._batch_result = checkpoint
        self._poses[:len(poses)] = poses

    def restart_incremental(self) -> None:
        """iSAM2 anew over every edge from the last batch_solve's estimate, so the graph
        stays incremental from there (what was pending is in both: handed over with them)."""
        if self._batch_result is None:
            return
        self._isam = gtsam.ISAM2(self._params)
        self._isam.update(self._all_factors, self._batch_result)
        self._pending_factors = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._batch_result = None

    def set_guess(self, i: int, guess) -> None:
        """Replace the guess of a node not yet handed to the solver (after a correction of
        the frame it was estimated in)."""
        x, y, t = _pose_tuple(guess)
        if not self._pending_values.exists(i):
            raise PoseGraphError(f"pose graph: node {i} is already in the solver")
        self._pending_values.update(i, gtsam.Pose2(x, y, t))
        self._poses[i] = (x, y, t)

    def _add(self, i: int, j: int, relative, noise, batch_noise=None) -> None:
        n = self._n
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise PoseGraphError(f"pose graph: edge {i} -> {j} with {n} nodes")
        x, y, t = _pose_tuple(relative)
        factor = gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(x, y, t), noise)
        self._pending_factors.add(factor)
        self._all_factors.add(factor)
        self._batch_factors.add(factor if batch_noise is None else
                                gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(x, y, t),
                                                         batch_noise))


def _pose_tuple(p) -> tuple[float, float, float]:
    v = tuple(float(a) for a in p)
    if len(v) != 3 or not all(math.isfinite(a) for a in v):
        raise PoseGraphError(f"pose graph: {p!r} is not 3 finite numbers")
    return v


def _noise(sigmas):
    s = np.asarray(sigmas, dtype=np.float64).reshape(-1)
    if s.shape != (3,) or not np.all(s > 0.0):
        raise PoseGraphError(f"pose graph: sigmas {sigmas!r} must be 3 positive numbers")
    return gtsam.noiseModel.Diagonal.Sigmas(s)


def _full_noise(covariance):
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)) or not np.allclose(c, c.T) or \
            np.linalg.eigvalsh(c).min() <= 0.0:
        raise PoseGraphError(f"pose graph: covariance {covariance!r} must be symmetric "
                             "positive definite 3x3")
    return gtsam.noiseModel.Gaussian.Covariance(c)
