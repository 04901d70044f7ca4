"""mapping.chain_mixture in the loop closer's final batch: a tracker's jump that the closures
contradict is undone, an odometry glitch the closures do not contradict changes nothing."""

import numpy as np
import pytest

from mrmap.mapping.chain_mixture import (
    JumpRule,
    is_candidate,
    loose_covariance,
    odometry_disagreement,
    prefers_loose,
)
from mrmap.mapping.loop_closure import LoopCloser, LoopClosureConfig

_POINTS = np.array([[1.0, 0.0], [0.0, 1.0]])


def _corridor(jump_rounds: int, tracker_jump: float, odometry_jump: float,
              budget_s: float | None = None):
    """r0 drives 5 m along x (11 nodes, 0.5 m apart); between nodes 5 and 6 its tracker
    steps `tracker_jump` sideways and its odometry `odometry_jump`. r1, anchored at y = 1,
    sees nodes 6..10 of r0 at their true place (y = 0) by closures. Returns the closer after
    its final batch (LoopCloser.finish with budget_s)."""
    closer = LoopCloser(LoopClosureConfig(search_every=1000, final_search_every=0,
                                          jump_rounds=jump_rounds))
    for k in range(11):
        y = tracker_jump if k >= 6 else 0.0
        odom = (0.5 * k, odometry_jump if k >= 6 else 0.0, 0.0)
        closer.add_node("r0", (0.5 * k, y, 0.0), _POINTS, odom=odom)
    for k in range(6, 11):
        other = closer.add_node("r1", (0.5 * k, 1.0, 0.0), _POINTS, odom=(0.5 * k, 1.0, 0.0))[0]
        closer.add_closure(other, k, (0.0, -1.0, 0.0), score=0.95)
    closer.finish(budget_s=budget_s)
    return closer


def test_a_jump_the_closures_contradict_is_undone():
    """Without the mixture the stiff chain edge keeps the 15 cm jump and the closures bend
    the whole chain around it (nodes before the jump 9 cm off, after it 2-4 cm); with it
    the jump's edge stays loose and every node of r0 is within 1.5 cm of the truth."""
    kept = _corridor(0, 0.15, 0.0).graph.poses()[:11, 1]
    mixed = _corridor(3, 0.15, 0.0)
    assert np.abs(kept).max() > 0.08
    assert np.abs(mixed.graph.poses()[:11, 1]).max() < 0.015
    assert (mixed.counters.jump_candidates, mixed.counters.jump_loose) == (1, 1)


def test_an_odometry_glitch_the_closures_agree_with_changes_nothing():
    """The odometry steps 15 cm sideways, the tracker and the closures do not: the edge is a
    candidate, goes back to its own covariance, and the result is the plain batch's."""
    plain = _corridor(0, 0.0, 0.15)
    mixed = _corridor(3, 0.0, 0.15)
    assert (mixed.counters.jump_candidates, mixed.counters.jump_loose) == (1, 0)
    np.testing.assert_allclose(mixed.graph.poses(), plain.graph.poses(), atol=1e-6)


def test_a_bounded_finish_stops_the_mixture_after_its_first_solve():
    """No time left after the first solve (budget 0): its result stays, every candidate
    loose; unbounded, the glitch's edge goes back to its own covariance in a second."""
    bounded = _corridor(3, 0.0, 0.15, budget_s=0.0).counters
    assert (bounded.jump_rounds, bounded.jump_loose) == (1, 1)
    unbounded = _corridor(3, 0.0, 0.15).counters
    assert unbounded.jump_rounds == 2 and unbounded.jump_loose == 0


def test_the_loose_component_wins_only_for_a_residual_far_beyond_the_edge_sigmas():
    tight = np.diag([0.02, 0.02, 0.01]) ** 2
    loose = loose_covariance(tight, np.array([0.15, 0.0, 0.0]))
    assert loose[0, 0] == pytest.approx(0.02 ** 2 + 0.15 ** 2)
    assert not prefers_loose(np.array([0.01, 0.0, 0.0]), tight, loose, 0.1)
    assert prefers_loose(np.array([0.12, 0.0, 0.0]), tight, loose, 0.1)
    rule = JumpRule()
    assert is_candidate(odometry_disagreement((0.5, 0.15, 0.0), (0.5, 0.0, 0.0)), rule)
    assert not is_candidate(odometry_disagreement((0.5, 0.05, 0.05), (0.5, 0.0, 0.0)), rule)
    assert not is_candidate(np.array([1.0, 0.0, 1.0]), JumpRule(rounds=0))
