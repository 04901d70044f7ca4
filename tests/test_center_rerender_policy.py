"""The center's re-render jobs only once mapping.rerender_policy says one is due: driven on
this thread (the loop thread's `_add`, the writer's `install_due`) by a drifting robot on the
corridor loop, against the same run with a job after every optimization (both correction
thresholds 0). Between jobs every robot's correction not yet sent stays within the policy's
thresholds, the robot ends on the loop as before, and the map holds every scan within
moved_xy / moved_theta of its optimized pose after the last job."""

import math
from dataclasses import replace

import numpy as np
import pytest
from loop_world import drifted, loop_path, loop_scans

from mrmap.center import loop_closure_thread
from mrmap.center.corrections import FrameBook
from mrmap.center.loop_closure_thread import CenterLoopCloser
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.loop_closure import LoopClosureConfig
from mrmap.mapping.register import register_scans
from mrmap.protocol import se2
from mrmap.protocol.codec import decode
from mrmap.protocol.messages import Correction, Registration


def _drive(config: LoopClosureConfig, truth, estimate, scans):
    """The robot applies each correction as it comes (the next registration is in its
    frame); the writer draws each registration, then installs the jobs rendered. Returns
    (the loop closer, the map, the largest pending correction seen between jobs)."""
    published: list[Correction] = []
    loops = CenterLoopCloser(config, RegisterConfig(), TileStore().geometry, math.inf,
                             FrameBook(None), lambda rid, p: published.append(decode(p)))
    store = TileStore()
    frame, correction, applied = 0, (0.0, 0.0, 0.0), 0
    worst = (0.0, 0.0)
    for k, (est, scan) in enumerate(zip(estimate, scans, strict=True)):
        for c in published[applied:]:
            correction, frame = se2.compose(c.transform, correction), c.generation
        applied = len(published)
        reg = Registration("r0", "boot1", k, float(scan.stamp),
                           se2.compose(correction, tuple(est)), tuple(est), scan, frame=frame)
        register_scans(store, [reg.pose], [reg.scan], RegisterConfig())  # the writer
        loops.offer(reg)
        loops._inbox.get_nowait()  # taken by this thread, as the loop thread takes it
        loops._taken += 1
        loops._add(reg, live=True)
        loops.install_due(store)
        for t in loops._pending.values():
            worst = (max(worst[0], math.hypot(t[0], t[1])), max(worst[1], abs(t[2])))
    loops._stop.set()  # the end of the run: the last search, batch and forced job
    loops._finish()
    loops.install_due(store)
    return loops, store, worst


@pytest.fixture()
def no_render_period(monkeypatch):
    """Every due job made at once (the 1 s between jobs is wall time, not what is tested)."""
    monkeypatch.setattr(loop_closure_thread, "RENDER_MIN_PERIOD_S", 0.0)
    monkeypatch.setattr(loop_closure_thread, "RENDER_DUTY", 0.0)


def test_jobs_wait_for_a_large_correction_and_the_loop_closes_as_before(no_render_period):
    rng = np.random.default_rng(7)
    truth = loop_path()
    estimate, scans = drifted(truth, 0.004, rng), loop_scans(truth, rng)
    # closures searched and optimized often, so that most optimizations move little
    config = LoopClosureConfig(search_every=2, optimize_every_nodes=6,
                               optimize_every_closures=2)
    policy, _, worst = _drive(config, truth, estimate, scans)
    always, _, _ = _drive(replace(config, rerender_correction_xy=0.0,
                                  rerender_correction_theta=0.0), truth, estimate, scans)
    assert policy.rerenders < always.rerenders
    assert policy.rerenders_deferred > always.rerenders_deferred
    # between jobs no robot is off the graph by more than the policy lets it be
    assert worst[0] <= config.rerender_correction_xy + 1e-9
    assert worst[1] <= config.rerender_correction_theta + 1e-9
    assert policy.corrections_sent >= 1
    for loops in (policy, always):
        poses = loops.closer.graph.poses()
        err = np.hypot(*(poses[:, :2] - truth[:, :2]).T)
        assert err[-1] < 0.1 and err.max() < 0.3
    # after the last job the map holds every scan near its optimized pose
    poses = policy.closer.graph.poses()
    d = se2.between(policy._rendered[:len(poses)], poses)
    assert np.hypot(d[:, 0], d[:, 1]).max() <= config.moved_xy + 1e-9
    assert np.abs(d[:, 2]).max() <= config.moved_theta + 1e-9
