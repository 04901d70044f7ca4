"""One robot's per-scan loop: PositionUpdate (Eq. 4) -> Optimization (Eq. 5) -> the gate.

What the robot agent and the serial pipeline both call for every scan. The map is read, never
written: registering a scan the gate passes is the caller's job (the center's, or the serial
pipeline's).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mrmap.protocol.messages import Scan
from mrmap.protocol.se2 import between, compose

from .config import GatingConfig, GMappingConfig, HectorConfig
from .errors import MappingError
from .gating import RegistrationGate
from .grid import TileStore
from .hector import HectorMatcher
from .hector_track import HectorTrackKernel
from .matching import MatcherKind, MatchResult
from .motion import odometry_increment, predict_pose
from .scan_points import scan_endpoints


class TrackStep(NamedTuple):
    """pose: the optimized pose (x [m], y [m], theta [rad]); register: the gate passed it;
    match: the matcher's result, None for a scan not matched (the first, or match=False)."""

    pose: tuple[float, float, float]
    register: bool
    match: MatchResult | None


class RobotTracker:
    """Tracks one robot against a (shared) map.

    fused_hector: a Hector scan after the first goes through one compiled call
    (mapping.hector_track, the same computation) instead of the staged methods below; False
    (a class or instance attribute) runs the staged path, what the stage profile times and
    what tests that patch the matcher need. A subclass overriding a staged method
    (position_update, optimize, _increment) must set it False, or its override is skipped.

    initial_pose: the known pose of the first scan (map frame). use_odometry: seed each
    match with x_{t-1} (+) (u_t (-) u_{t-1}) (the paper's improvement) instead of x_{t-1}
    (the original Hector). With the gMapping matcher and gmapping.use_plicp, scan-to-scan
    PLICP supplies the increment when there is no wheel odometry, or replaces the wheel
    increment when the two disagree by more than plicp_disagree_* (a slip).
    """

    fused_hector = True

    def __init__(self, initial_pose, matcher: MatcherKind = MatcherKind.HECTOR,
                 use_odometry: bool = True, hector: HectorConfig | None = None,
                 gmapping: GMappingConfig | None = None, gating: GatingConfig | None = None,
                 initial_pose_known: bool = True):
        """initial_pose_known=False: the initial pose is only a guess (a restarted agent's
        resumed pose, odometry since its last registration): the first scan is matched
        from it instead of being taken as the truth."""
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
        self._initial_pose_known = bool(initial_pose_known)
        self._odom: tuple | None = None
        self._points: np.ndarray | None = None  # previous scan's endpoints (PLICP)
        self._points_of: Scan | None = None  # the scan _cur belongs to
        self._cur: np.ndarray | None = None
        self.plicp_used = 0  # scans whose increment came from PLICP
        self.rescued = 0  # poor hector matches replaced by a retry (HectorConfig.rescue_*)
        self.slides_refused = 0  # far matches a local refinement beat (slide_check_distance)
        self._previous = pose  # the pose before the last step (the rescue's velocity guess)
        self._hector = HectorMatcher(self.hector)
        self._fused = HectorTrackKernel(self._hector, self.hector)

    def step(self, store: TileStore, scan: Scan, odom_pose=None,
             match: bool = True) -> TrackStep:
        """One scan: PositionUpdate -> Optimization against `store` -> the gate. odom_pose:
        the odometry pose at the scan (x [m], y [m], theta [rad], odometry frame), or None.
        match=False: the prediction is the pose (a map not yet worth matching against, e.g.
        an agent whose own first registration is not back from the center)."""
        odom = None if odom_pose is None else (float(odom_pose[0]), float(odom_pose[1]),
                                              float(odom_pose[2]))
        if not self._started:
            self._started = True
            if self._initial_pose_known or not match:
                # first scan: known initial pose, nothing to match against yet
                self._remember(scan, odom)
                return TrackStep(self.pose, self.gate.should_register(self.pose), None)
            # a guessed initial pose: the first scan is matched from it
            increment, measured = (0.0, 0.0, 0.0), False
        elif match and self.fused_hector and self.matcher is MatcherKind.HECTOR \
                and type(self.gate) is RegistrationGate:
            step = self._fused_step(store, scan, odom)
            if step is not None:
                return step
            increment, measured = self._increment(scan, odom)
        else:
            increment, measured = self._increment(scan, odom)
        prediction = self.position_update(increment)  # Eq. 4
        result = self.optimize(store, scan, prediction, increment, measured) if match \
            else None  # Eq. 5
        self._previous = self.pose
        self.pose = prediction if result is None else result.pose
        self._remember(scan, odom)
        return TrackStep(self.pose, self.gate.should_register(self.pose), result)

    def _fused_step(self, store: TileStore, scan: Scan, odom) -> TrackStep | None:
        """step() for a Hector scan after the first in one compiled call; None when the
        prediction is not finite (the staged path then raises its error)."""
        odom_prev = self._odom if self.use_odometry and odom is not None else None
        fused = self._fused.step(store, scan, self.pose, self._previous, odom_prev, odom,
                                 self.gate)
        if fused is None:
            return None
        pose, register, match, rescued, slide_refused = fused
        if rescued:
            self.rescued += 1
        if slide_refused:
            self.slides_refused += 1
        self._previous = self.pose
        self.pose = pose
        self._odom = odom
        if register:
            self.gate.last_registered = pose
        return TrackStep(pose, register, match)

    def position_update(self, increment) -> tuple[float, float, float]:
        """PositionUpdate (Eq. 4): the last pose moved by the robot-frame increment."""
        return predict_pose(self.pose, increment)

    def optimize(self, store: TileStore, scan: Scan, prediction, increment,
                 measured: bool) -> MatchResult:
        """Optimization (Eq. 5): the scan matched against the map from the prediction.
        Hector: coarse to fine, then the slide check (a measured prediction only) and the
        rescue of a poor match; gMapping: hill climbing."""
        if self.matcher is not MatcherKind.HECTOR:
            from .gmapping import match_gmapping  # here: a Hector process never loads it

            return match_gmapping(store, scan, prediction, self.gmapping)
        # the odometry prior pulls toward the prediction only when there is a measured
        # increment (wheel odometry or PLICP), never toward a constant-position guess
        prior = prediction if measured and not self._stale(increment) else None
        result = self._hector.match(store, scan, prediction, prior)
        if measured:
            result = self._check_slide(store, scan, prediction, result, prior)
        if result.score < self.hector.rescue_below_score:
            result = self._rescue(store, scan, prediction, result, prior)
        return result

    def reframe(self, correction) -> None:
        """Move the tracker into a corrected map frame: correction (x [m], y [m], theta
        [rad]) maps an old-frame pose p to correction (+) p (a loop closure moved the map).
        The odometry reference stays: it lives in the odometry frame."""
        self.pose = compose(correction, self.pose)
        self._previous = compose(correction, self._previous)
        last = self.gate.last_registered
        if last is not None:
            self.gate.last_registered = compose(correction, last)

    def _check_slide(self, store: TileStore, scan: Scan, guess, match: MatchResult,
                     prior) -> MatchResult:
        """A match far from a measured prediction against the prediction refined on the
        finest level alone (see HectorConfig.slide_check_distance): the better score wins."""
        limit = self.hector.slide_check_distance
        if not limit > 0.0 or math.hypot(match.pose[0] - guess[0],
                                         match.pose[1] - guess[1]) <= limit:
            return match
        local = self._hector.match(store, scan, guess, prior, levels_used=1)
        if local.score >= match.score:
            self.slides_refused += 1
            return local
        return match

    def _rescue(self, store: TileStore, scan: Scan, guess, match: MatchResult,
                prior) -> MatchResult:
        """Retry a poor hector match from other guesses (see HectorConfig.rescue_*); the
        best-scoring one wins if it beats the first by the margin."""
        h = self.hector
        candidates = [(guess[0], guess[1], guess[2] + a) for a in h.rescue_angles]
        velocity = between(self._previous, self.pose)  # the last estimated increment
        candidates += [compose(self.pose, velocity), self.pose]
        best = match
        guess = tuple(guess)
        for candidate in candidates:
            if tuple(candidate) == guess:
                continue  # the first match again (a zero increment): it cannot beat itself
            retry = self._hector.match(store, scan, candidate, prior)
            # a retry that slid far from where it started ran along a corridor: not a rescue
            slid = math.hypot(retry.pose[0] - candidate[0], retry.pose[1] - candidate[1])
            if retry.score > best.score + h.rescue_margin and slid <= h.rescue_max_shift:
                best = retry
        if best is not match:
            self.rescued += 1
        return best

    def _stale(self, increment) -> bool:
        """An odometry increment of exactly zero while the estimate moves: stale odometry
        (mit-csail repeats a pose for several scans, then jumps), not a stop."""
        if increment[0] != 0.0 or increment[1] != 0.0 or increment[2] != 0.0:
            return False
        v = between(self._previous, self.pose)
        return math.hypot(v[0], v[1]) > self.hector.odometry_prior_stale_move

    def _increment(self, scan: Scan, odom) -> tuple[tuple[float, float, float], bool]:
        """(u_t (-) u_{t-1} (robot frame), measured): wheel odometry or PLICP (measured), or
        zero (not measured)."""
        wheel = None
        if self.use_odometry and odom is not None and self._odom is not None:
            wheel = odometry_increment(self._odom, odom)
        g = self.gmapping
        if self.matcher is MatcherKind.GMAPPING and g.use_plicp and self._points is not None:
            from .plicp import plicp  # here: a Hector process never loads it

            cur = self._scan_points(scan)
            icp, converged, inliers, _ = plicp(
                self._points, cur, wheel or (0.0, 0.0, 0.0), g.plicp_max_iterations,
                g.plicp_max_correspondence_dist)
            if converged and inliers >= g.plicp_min_inliers:
                if wheel is None or _disagree(wheel, icp, g.plicp_disagree_distance,
                                              g.plicp_disagree_angle):
                    self.plicp_used += 1
                    return icp, True
        if wheel is None:
            return (0.0, 0.0, 0.0), False
        return wheel, True

    def _remember(self, scan: Scan, odom) -> None:
        self._odom = odom
        if self.matcher is MatcherKind.GMAPPING and self.gmapping.use_plicp:
            self._points = self._scan_points(scan)

    def _scan_points(self, scan: Scan) -> np.ndarray:
        """Endpoints of this scan, computed once per scan (PLICP and _remember both ask)."""
        if self._points_of is not scan:
            self._points_of = scan
            self._cur = scan_endpoints(scan)
        return self._cur


def _disagree(a, b, distance: float, angle: float) -> bool:
    d = between(a, b)
    return math.hypot(d[0], d[1]) > distance or abs(d[2]) > angle
