"""One robot's per-scan loop: PositionUpdate (Eq. 4) -> Optimization (Eq. 5) -> the gate.

What the robot agent and the serial pipeline both call for every scan. The map is read, never
written: registering a scan the gate passes is the caller's job (the center's, or the serial
pipeline's).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from protocol.messages import Scan

from .config import GatingConfig, GMappingConfig, HectorConfig
from .errors import MappingError
from .gating import RegistrationGate
from .gmapping import match_gmapping
from .grid import TileStore
from .hector import match_hector
from .matching import MatcherKind, MatchResult
from .plicp import plicp
from .scan_points import scan_endpoints
from .se2 import between, compose


class TrackStep(NamedTuple):
    """pose: the optimized pose (x [m], y [m], theta [rad]); register: the gate passed it;
    match: the matcher's result, None for the robot's first scan (not matched)."""

    pose: tuple[float, float, float]
    register: bool
    match: MatchResult | None


class RobotTracker:
    """Tracks one robot against a (shared) map.

    initial_pose: the known pose of the first scan (map frame). use_odometry: seed each
    match with x_{t-1} (+) (u_t (-) u_{t-1}) (the paper's improvement) instead of x_{t-1}
    (the original Hector). With the gMapping matcher and gmapping.use_plicp, scan-to-scan
    PLICP supplies the increment when there is no wheel odometry, or replaces the wheel
    increment when the two disagree by more than plicp_disagree_* (a slip).
    """

    def __init__(self, initial_pose, matcher: MatcherKind = MatcherKind.HECTOR,
                 use_odometry: bool = True, hector: HectorConfig | None = None,
                 gmapping: GMappingConfig | None = None, gating: GatingConfig | None = None):
        pose = tuple(float(v) for v in initial_pose)
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise MappingError(f"tracker: initial_pose must be 3 finite numbers, got "
                               f"{initial_pose!r}")
        self.matcher = MatcherKind(matcher)
        self.use_odometry = bool(use_odometry)
        self.hector = hector or HectorConfig()
        self.gmapping = gmapping or GMappingConfig()
        self.gate = RegistrationGate(*(gating or GatingConfig()).thresholds(self.matcher))
        self.pose = pose
        self._started = False
        self._odom: tuple | None = None
        self._points: np.ndarray | None = None  # previous scan's endpoints (PLICP)
        self._points_of: Scan | None = None  # the scan _cur belongs to
        self._cur: np.ndarray | None = None
        self.plicp_used = 0  # scans whose increment came from PLICP
        self.rescued = 0  # poor hector matches replaced by a retry (HectorConfig.rescue_*)
        self._velocity = (0.0, 0.0, 0.0)  # last estimated increment (map frame, robot axes)

    def step(self, store: TileStore, scan: Scan, odom_pose=None) -> TrackStep:
        """One scan: predict, match against `store`, gate. odom_pose: the odometry pose at
        the scan (x [m], y [m], theta [rad], odometry frame), or None."""
        odom = None if odom_pose is None else tuple(float(v) for v in odom_pose)
        if not self._started:
            # first scan: known initial pose, nothing to match against yet
            self._started = True
            self._remember(scan, odom)
            return TrackStep(self.pose, self.gate.should_register(self.pose), None)
        guess = compose(self.pose, self._increment(scan, odom))  # Eq. 4
        if self.matcher is MatcherKind.HECTOR:
            match = match_hector(store, scan, guess, self.hector)
            if match.score < self.hector.rescue_below_score:
                match = self._rescue(store, scan, guess, match)
        else:
            match = match_gmapping(store, scan, guess, self.gmapping)
        self._velocity = between(self.pose, match.pose)
        self.pose = match.pose
        self._remember(scan, odom)
        return TrackStep(self.pose, self.gate.should_register(self.pose), match)

    def _rescue(self, store: TileStore, scan: Scan, guess, match: MatchResult) -> MatchResult:
        """Retry a poor hector match from other guesses (see HectorConfig.rescue_*); the
        best-scoring one wins if it beats the first by the margin."""
        h = self.hector
        candidates = [(guess[0], guess[1], guess[2] + a) for a in h.rescue_angles]
        candidates += [compose(self.pose, self._velocity), self.pose]
        best = match
        for candidate in candidates:
            retry = match_hector(store, scan, candidate, h)
            # a retry that slid far from where it started ran along a corridor: not a rescue
            slid = math.hypot(retry.pose[0] - candidate[0], retry.pose[1] - candidate[1])
            if retry.score > best.score + h.rescue_margin and slid <= h.rescue_max_shift:
                best = retry
        if best is not match:
            self.rescued += 1
        return best

    def _increment(self, scan: Scan, odom) -> tuple[float, float, float]:
        """u_t (-) u_{t-1} (robot frame): wheel odometry, PLICP, or zero."""
        wheel = None
        if self.use_odometry and odom is not None and self._odom is not None:
            wheel = between(self._odom, odom)
        g = self.gmapping
        if self.matcher is MatcherKind.GMAPPING and g.use_plicp and self._points is not None:
            cur = self._scan_points(scan)
            icp, converged, inliers, _ = plicp(
                self._points, cur, wheel or (0.0, 0.0, 0.0), g.plicp_max_iterations,
                g.plicp_max_correspondence_dist)
            if converged and inliers >= g.plicp_min_inliers:
                if wheel is None or _disagree(wheel, icp, g.plicp_disagree_distance,
                                              g.plicp_disagree_angle):
                    self.plicp_used += 1
                    return icp
        return wheel or (0.0, 0.0, 0.0)

    def _remember(self, scan: Scan, odom) -> None:
        self._odom = odom
        if self.matcher is MatcherKind.GMAPPING and self.gmapping.use_plicp:
            self._points = self._scan_points(scan)

    def _scan_points(self, scan: Scan) -> np.ndarray:
        """Endpoints of this scan, computed once per scan (PLICP and _remember both ask)."""
        if self._points_of is not scan:
            self._points_of = scan
            self._cur = scan_endpoints(scan, self.gmapping.usable_range)
        return self._cur


def _disagree(a, b, distance: float, angle: float) -> bool:
    d = between(a, b)
    return math.hypot(d[0], d[1]) > distance or abs(d[2]) > angle
