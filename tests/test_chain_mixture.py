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
              batch_deadline: float | None = None, closures_off: float = 0.0):
    """r0 drives 5 m along x (11 nodes, 0.5 m apart); between nodes 5 and 6 its tracker
    steps `tracker_jump` sideways and its odometry `odometry_jump`. r1, anchored at y = 1,
    sees nodes 6..10 of r0 at their true place (y = 0; + closures_off) by closures. Returns
    the closer after
    its final batch (LoopCloser.finish with batch_deadline)."""
    closer = LoopCloser(LoopClosureConfig(search_every=1000, final_search_every=0,
                                          jump_rounds=jump_rounds))
    for k in range(11):
        y = tracker_jump if k >= 6 else 0.0
        odom = (0.5 * k, odometry_jump if k >= 6 else 0.0, 0.0)
        closer.add_node("r0", (0.5 * k, y, 0.0), _POINTS, odom=odom)
    for k in range(6, 11):
        other = closer.add_node("r1", (0.5 * k, 1.0, 0.0), _POINTS, odom=(0.5 * k, 1.0, 0.0))[0]
        closer.add_closure(other, k, (0.0, -1.0 + closures_off, 0.0), score=0.95)
    closer.finish(batch_deadline=batch_deadline)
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


def test_a_finish_out_of_time_keeps_the_plain_batch():
    """A deadline already past: the plain batch alone (one solve), no edge loose, its result
    the same as with the mixture off; in time, the jump takes the plain solve, the all-loose
    one, and stops there (its edge stays loose); the glitch one more, back to tight."""
    late = _corridor(3, 0.15, 0.0, batch_deadline=0.0)
    assert (late.counters.batch_solves, late.counters.jump_loose) == (1, 0)
    np.testing.assert_allclose(late.graph.poses(), _corridor(0, 0.15, 0.0).graph.poses(),
                               atol=1e-9)
    assert _corridor(3, 0.15, 0.0).counters.batch_solves == 2
    assert _corridor(3, 0.0, 0.15).counters.batch_solves == 3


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


def test_a_mixture_cut_after_its_all_loose_solve_gives_back_the_plain_batch():
    """One mixture solve allowed (jump_rounds 1): the glitch's edge would go back to tight
    (the closures 1 cm off the tracker pull it a little), but there is no solve left for it,
    so the all-loose result is not kept: the plain batch's is; the jump's edge, loose and
    staying loose, keeps its solve."""
    cut = _corridor(1, 0.0, 0.15, closures_off=0.01)
    assert (cut.counters.batch_solves, cut.counters.jump_loose) == (2, 0)
    np.testing.assert_allclose(cut.graph.poses(),
                               _corridor(0, 0.0, 0.15, closures_off=0.01).graph.poses(),
                               atol=1e-12)
    kept = _corridor(1, 0.15, 0.0)
    assert kept.counters.jump_loose == 1
    assert np.abs(kept.graph.poses()[:11, 1]).max() < 0.015
