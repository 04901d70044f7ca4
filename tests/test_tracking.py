import math

import numpy as np
import pytest
from synthetic_world import paint_store, raycast

from mrmap.mapping.config import GatingConfig, GMappingConfig
from mrmap.mapping.errors import MappingError
from mrmap.mapping.gating import RegistrationGate
from mrmap.mapping.grid import TileStore
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.tracking import RobotTracker
from mrmap.protocol import se2


def test_gate_first_then_distance_or_angle():
    gate = RegistrationGate(0.1, 0.05)
    assert gate.should_register((0.0, 0.0, 0.0))
    assert not gate.should_register((0.05, 0.0, 0.0))
    assert not gate.should_register((0.09, 0.0, 0.04))
    assert gate.should_register((0.1, 0.0, 0.0))  # distance since the last registered
    assert not gate.should_register((0.15, 0.0, 0.0))
    assert gate.should_register((0.15, 0.0, 0.06))  # angle
    assert not gate.should_register((0.15, 0.0, 0.06 + 2 * math.pi))  # wrapped
    assert gate.should_register((0.15, 0.0, 0.06 - 0.051))
    with pytest.raises(MappingError):
        RegistrationGate(-1.0, 0.1)


def test_gating_config_per_matcher():
    g = GatingConfig(min_distance=0.2, min_angle=0.1, gmapping_min_distance=0.3,
                     gmapping_min_angle=None)
    assert g.thresholds(MatcherKind.HECTOR) == (0.2, 0.1)
    assert g.thresholds(MatcherKind.GMAPPING) == (0.3, 0.1)
    assert g.thresholds("gmapping") == (0.3, 0.1)
    assert GatingConfig(hector_min_distance=None).thresholds(MatcherKind.HECTOR)[0] == 0.1


def trajectory(n=30):
    # a gentle arc through the synthetic room
    return [(0.3 + 0.03 * k, 0.2 + 0.01 * k, 0.4 + 0.01 * k) for k in range(n)]


def noisy_odometry(truth, rng):
    odom = [(5.0, -3.0, 1.0)]  # arbitrary odometry frame
    for a, b in zip(truth, truth[1:], strict=False):
        d = se2.between(a, b)
        d = (d[0] + rng.normal(0, 0.004), d[1] + rng.normal(0, 0.004), d[2] + rng.normal(0, 0.004))
        odom.append(se2.compose(odom[-1], d))
    return odom


def test_first_scan_is_registered_at_the_initial_pose_without_matching():
    tracker = RobotTracker((1.0, 2.0, 0.5), MatcherKind.HECTOR, True)
    step = tracker.step(TileStore(), raycast((1.0, 2.0, 0.5)), (0.0, 0.0, 0.0))
    assert step.pose == (1.0, 2.0, 0.5)
    assert step.register
    assert step.match is None


@pytest.mark.parametrize("matcher, use_odometry, gmapping", [
    (MatcherKind.HECTOR, True, GMappingConfig()),
    (MatcherKind.HECTOR, False, GMappingConfig()),
    (MatcherKind.GMAPPING, True, GMappingConfig()),
    (MatcherKind.GMAPPING, False, GMappingConfig(use_plicp=True)),
])
def test_tracks_a_trajectory_and_gates(matcher, use_odometry, gmapping):
    store = paint_store()
    truth = trajectory()
    odom = noisy_odometry(truth, np.random.default_rng(7))
    tracker = RobotTracker(truth[0], matcher, use_odometry, gmapping=gmapping,
                           gating=GatingConfig(0.1, 0.05, None, None, None, None))
    registered = []
    for k, (t, o) in enumerate(zip(truth, odom, strict=True)):
        step = tracker.step(store, raycast(t, stamp=0.025 * k), o)
        err = math.hypot(step.pose[0] - t[0], step.pose[1] - t[1])
        assert err < 0.04, (k, step.pose, t)
        if step.register:
            registered.append(step.pose)
    assert registered[0] == truth[0]
    # registered poses are >= one threshold apart, and no stretch of >= 0.1 m goes without
    for a, b in zip(registered, registered[1:], strict=False):
        d = se2.between(a, b)
        assert math.hypot(d[0], d[1]) >= 0.1 or abs(d[2]) >= 0.05
    assert 5 <= len(registered) <= 12  # ~0.95 m and 0.29 rad travelled
    if gmapping.use_plicp:
        assert tracker.plicp_used > 0


def test_without_odometry_the_guess_is_the_last_pose():
    store = paint_store()
    truth = trajectory(3)
    tracker = RobotTracker(truth[0], MatcherKind.HECTOR, use_odometry=False)
    tracker.step(store, raycast(truth[0]), None)
    step = tracker.step(store, raycast(truth[1]), None)
    assert math.hypot(step.pose[0] - truth[1][0], step.pose[1] - truth[1][1]) < 0.01


def test_odometry_prior_only_toward_measured_fresh_odometry(monkeypatch):
    # the prior anchors at the odometry prediction; not without odometry, and not for a
    # repeated (stale) odometry pose while the robot moves, but again once it stops
    from mrmap.mapping.config import HectorConfig
    from mrmap.mapping.hector import HectorMatcher

    priors = []
    real_match = HectorMatcher.match

    def spy(self, store, scan, guess, prior=None):
        priors.append(prior)
        return real_match(self, store, scan, guess, prior)

    monkeypatch.setattr(HectorMatcher, "match", spy)
    monkeypatch.setattr(RobotTracker, "fused_hector", False)  # the staged path calls match
    store = paint_store()
    truth = trajectory(6)
    odom = list(truth)
    odom[3] = odom[2]  # stale: the pose of the previous scan repeated while moving
    tracker = RobotTracker(truth[0], MatcherKind.HECTOR, True,
                           hector=HectorConfig(odometry_prior_translation=1.0))
    for t, o in zip(truth, odom, strict=True):
        tracker.step(store, raycast(t), o)
    assert [p is None for p in priors] == [False, False, True, False, False]
    assert priors[0] == pytest.approx(truth[1], abs=1e-6)  # the prediction (= the guess)
    still = RobotTracker(truth[0], MatcherKind.HECTOR, True)
    priors.clear()
    for o in (truth[0], truth[0], truth[0]):  # standing still: zero increments are fresh
        still.step(store, raycast(truth[0]), o)
    assert [p is None for p in priors] == [False, False]
    no_odometry = RobotTracker(truth[0], MatcherKind.HECTOR, False)
    priors.clear()
    for t in truth[:3]:
        no_odometry.step(store, raycast(t), None)
    assert priors == [None, None]


def test_unmatched_steps_follow_the_odometry_prediction():
    """match=False (an agent whose own first registration is not back yet): the pose is
    Eq. 4's prediction, the matcher is not consulted, and matching resumes from there."""
    from mrmap.mapping.grid import TileStore
    from mrmap.mapping.tracking import RobotTracker
    from mrmap.protocol.messages import Scan

    scan = Scan(0.0, -1.0, 0.01, 0.1, 30.0, np.full(201, 3.0, dtype=np.float32))
    tracker = RobotTracker((1.0, 2.0, 0.0))
    tracker.step(TileStore(), scan, (0.0, 0.0, 0.0))
    step = tracker.step(TileStore(), scan, (0.3, 0.1, 0.2), match=False)
    assert step.match is None
    assert np.allclose(step.pose, (1.3, 2.1, 0.2))
    step = tracker.step(TileStore(), scan, (0.4, 0.1, 0.2), match=True)
    assert step.match is not None


def test_a_guessed_initial_pose_is_matched_at_the_first_scan():
    """initial_pose_known=False (a restarted agent's resumed pose): the first scan is matched
    from the guess, so a 0.1 m / 3 deg error is not written into the map as the truth."""
    store = paint_store()
    truth = (1.0, 2.0, 0.5)
    guess = (1.1, 1.95, 0.55)
    known = RobotTracker(guess).step(store, raycast(truth), (0.0, 0.0, 0.0))
    assert known.match is None and known.pose == guess
    step = RobotTracker(guess, initial_pose_known=False).step(store, raycast(truth),
                                                              (0.0, 0.0, 0.0))
    assert step.match is not None and step.register
    assert math.hypot(step.pose[0] - truth[0], step.pose[1] - truth[1]) < 0.02


def _slid_primary(monkeypatch, score):
    """HectorMatcher.match returning, for a full coarse-to-fine match, the result thrown
    0.5 m along x with `score`; a finest-level-only match runs for real."""
    from mrmap.mapping.hector import HectorMatcher
    from mrmap.mapping.matching import MatchResult

    real_match = HectorMatcher.match
    calls = []

    def slid(self, store, scan, guess, prior=None, levels_used=None):
        calls.append(levels_used)
        found = real_match(self, store, scan, guess, prior, levels_used)
        if levels_used is not None:
            return found
        return MatchResult((found.pose[0] + 0.5, found.pose[1], found.pose[2]),
                           found.covariance, score, True, found.iterations)

    monkeypatch.setattr(HectorMatcher, "match", slid)
    monkeypatch.setattr(RobotTracker, "fused_hector", False)  # the staged path calls match
    return calls


def test_a_match_slid_far_from_measured_odometry_loses_to_a_local_refinement(monkeypatch):
    calls = _slid_primary(monkeypatch, score=0.5)
    store = paint_store()
    truth = trajectory(3)
    tracker = RobotTracker(truth[0], MatcherKind.HECTOR, True)
    for t in truth:
        step = tracker.step(store, raycast(t), t)
    assert math.hypot(step.pose[0] - truth[2][0], step.pose[1] - truth[2][1]) < 0.02
    assert tracker.slides_refused == 2
    assert calls == [None, 1, None, 1]


def test_a_far_match_scoring_better_stays_and_no_check_without_odometry(monkeypatch):
    from mrmap.mapping.config import HectorConfig

    calls = _slid_primary(monkeypatch, score=2.0)  # beats any real score
    store = paint_store()
    truth = trajectory(2)
    tracker = RobotTracker(truth[0], MatcherKind.HECTOR, True)
    for t in truth:
        step = tracker.step(store, raycast(t), t)
    assert step.pose[0] == pytest.approx(truth[1][0] + 0.5, abs=0.02)
    assert tracker.slides_refused == 0 and calls == [None, 1]
    calls.clear()
    for tracker in (RobotTracker(truth[0], MatcherKind.HECTOR, False),  # nothing measured
                    RobotTracker(truth[0], MatcherKind.HECTOR, True,
                                 hector=HectorConfig(slide_check_distance=0.0))):
        for t in truth:
            tracker.step(store, raycast(t), t)
        assert tracker.slides_refused == 0
    assert calls == [None, None]
