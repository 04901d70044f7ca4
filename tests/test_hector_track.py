"""The fused Hector step (mapping.hector_track) computes what the staged tracker computes:
the same poses scan by scan, the same registrations, rescues and refused slides, the same
map, on synthetic scans (stale odometry, no odometry, poor matches) and on a real log."""

import math

import numpy as np
import pytest
from conftest import dataset_file
from synthetic_world import paint_store, raycast

from mrmap.mapping.config import HectorConfig, MappingConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.pipeline import SerialMapper
from mrmap.mapping.tracking import RobotTracker
from mrmap.protocol.geometry import TileGeometry


class StagedTracker(RobotTracker):
    fused_hector = False


def _track_both(store, truth, odom, **kwargs):
    """Fused and staged trackers over the same scans; their steps."""
    fused, staged = RobotTracker(truth[0], **kwargs), StagedTracker(truth[0], **kwargs)
    steps = []
    for t, o in zip(truth, odom, strict=True):
        scan = raycast(t)
        steps.append((fused.step(store, scan, o), staged.step(store, scan, o)))
    return fused, staged, steps


def _same(steps, fused, staged):
    for a, b in steps:
        assert a.pose == b.pose and a.register == b.register
        assert (a.match is None) == (b.match is None)
        if a.match is not None:
            assert a.match.score == b.match.score
            assert a.match.converged == b.match.converged
            assert a.match.iterations == b.match.iterations
            assert np.array_equal(a.match.covariance, b.match.covariance)
    assert fused.rescued == staged.rescued and fused.slides_refused == staged.slides_refused
    assert np.array_equal(fused._hector.level_stats[1], staged._hector.level_stats[1])


def _trajectory(n, step=0.05, turn=0.02):
    return [(1.0 + step * k, 2.0 + 0.3 * step * k, 0.5 + turn * k) for k in range(n)]


@pytest.mark.parametrize("case", ["odometry", "stale", "none", "poor"])
def test_the_fused_step_equals_the_staged_one(case):
    store = paint_store()
    truth = _trajectory(12)
    odom = list(truth)
    kwargs = {"matcher": MatcherKind.HECTOR, "use_odometry": True,
              "hector": HectorConfig(odometry_prior_translation=0.5,
                                     odometry_prior_angle=0.2)}
    if case == "stale":
        odom[4] = odom[3]
        odom[5] = odom[3]
    elif case == "none":
        odom = [None] * len(truth)
    elif case == "poor":
        # odometry turned 0.5 rad off every third scan: poor matches, the rescue runs
        odom = [(x, y, t + (0.5 if k % 3 == 2 else 0.0))
                for k, (x, y, t) in enumerate(truth)]
    fused, staged, steps = _track_both(store, truth, odom, **kwargs)
    _same(steps, fused, staged)
    assert all(a.match is not None for a, _b in steps[1:])
    if case == "poor":
        assert staged.rescued > 0 or any(b.match.score < 0.6 for _a, b in steps[1:])


def test_a_far_off_prediction_slides_back_the_same_way():
    """A prediction 0.3 m off the truth (the slide check's distance is 0.15 m): both paths
    take the same branch."""
    store = paint_store()
    truth = _trajectory(6)
    odom = [(x + (0.3 if k == 3 else 0.0), y, t) for k, (x, y, t) in enumerate(truth)]
    fused, staged, steps = _track_both(store, truth, odom, matcher=MatcherKind.HECTOR,
                                       use_odometry=True)
    _same(steps, fused, staged)


def test_a_non_finite_odometry_pose_is_refused_as_before():
    from mrmap.mapping.errors import MappingError

    store = paint_store()
    truth = _trajectory(2)
    tracker = RobotTracker(truth[0])
    tracker.step(store, raycast(truth[0]), truth[0])
    with pytest.raises(MappingError, match="finite"):
        tracker.step(store, raycast(truth[1]), (math.inf, 0.0, 0.0))


def test_intel_fused_and_staged_give_the_same_trajectory_and_map():
    """The real log's first 1,200 scans through the serial pipeline (real_logs preset, the
    odometry prior on): identical poses, counters and map."""
    from mrmap.deploy.replay import ReplayOptions, load_span, replay_config

    log = dataset_file("intel", "intel.recon.clf.gz")
    opts = ReplayOptions(log=log, serial=True, progress=False, max_scans=1200)
    config: MappingConfig = replay_config(opts)
    span = load_span(opts)
    start = tuple(float(v) for v in span.log.scan_odom[span.first])
    g = config.grid
    mappers = {}
    for name, cls in (("fused", RobotTracker), ("staged", StagedTracker)):
        store = TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))
        mapper = SerialMapper(store, {"r0": start}, MatcherKind.HECTOR, True, config,
                              tracker_class=cls)
        for k in range(span.first, span.stop):
            mapper.process("r0", span.log.scans[k], tuple(span.log.scan_odom[k].tolist()))
        mappers[name] = mapper
    a, b = mappers["fused"], mappers["staged"]
    assert np.array_equal(a.trajectory("r0")[1], b.trajectory("r0")[1])
    assert a.counters["r0"] == b.counters["r0"]
    ta, tb = a.tracker("r0"), b.tracker("r0")
    assert (ta.rescued, ta.slides_refused) == (tb.rescued, tb.slides_refused)
    assert tb.rescued + tb.slides_refused > 0  # the log exercises both extra branches
    for la, lb in zip(a.store.levels, b.store.levels, strict=True):
        assert la.n == lb.n and np.array_equal(la.index, lb.index)
        assert np.array_equal(la.logodds[: la.n], lb.logodds[: lb.n])


def test_the_fused_path_runs_without_the_python_matcher(monkeypatch):
    """The equivalence above compares two paths, not one path with itself: a fused tracker
    never calls HectorMatcher.match, a staged one does for every matched scan."""
    from mrmap.mapping.hector import HectorMatcher

    calls = []
    real_match = HectorMatcher.match

    def counted(self, *args, **kwargs):
        calls.append(1)
        return real_match(self, *args, **kwargs)

    monkeypatch.setattr(HectorMatcher, "match", counted)
    store = paint_store()
    truth = _trajectory(5)
    fused, staged, steps = _track_both(store, truth, truth, matcher=MatcherKind.HECTOR,
                                       use_odometry=True)
    assert len(calls) >= len(truth) - 1  # all of them the staged tracker's
    calls.clear()
    for t in truth:
        fused.step(store, raycast(t), t)
    assert calls == []


def test_a_rescue_does_not_retry_from_the_first_guess(monkeypatch):
    """Without odometry the last pose is the guess: the rescue skips that retry (it would
    repeat the first match exactly), on both paths, with the same poses; every other
    candidate is still tried."""
    from mrmap.mapping.hector import HectorMatcher

    guesses = []
    real_match = HectorMatcher.match

    def recorded(self, store, scan, guess, prior=None, levels_used=None):
        guesses.append(tuple(guess))
        return real_match(self, store, scan, guess, prior, levels_used)

    store = paint_store()
    truth = _trajectory(6)
    hector = HectorConfig(rescue_below_score=1.0)  # every match is poor: the rescue always runs
    kwargs = {"matcher": MatcherKind.HECTOR, "use_odometry": False, "hector": hector}
    fused, staged, steps = _track_both(store, truth, [None] * len(truth), **kwargs)
    _same(steps, fused, staged)
    monkeypatch.setattr(HectorMatcher, "match", recorded)
    tracker = StagedTracker(truth[0], **kwargs)
    tracker.step(store, raycast(truth[0]))
    guesses.clear()
    tracker.step(store, raycast(truth[1]))
    first, retries = guesses[0], guesses[1:]
    assert first == truth[0]  # no odometry: the guess is the last pose
    assert first not in retries
    # the turned guesses and the constant-velocity one (here the guess too: no motion yet)
    assert len(retries) == len(hector.rescue_angles)
