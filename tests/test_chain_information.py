"""A chain edge's information from the match quality (mapping.chain_information): the
Registration carries the match's covariance (old payloads still decode), the covariance
propagates through the relative pose as gtsam's BetweenFactorPose2 sees it, it is kept
between the motion sigmas and the caps, and a weak match lets a closure move its edge."""

import math

import gtsam
import numpy as np
import pytest
from loop_world import loop_path, loop_scans

from mrmap.center.corrections import FrameBook
from mrmap.center.loop_closure_thread import CenterLoopCloser
from mrmap.mapping.chain_information import (
    ChainInformation,
    body_covariance,
    chain_edge_covariance,
    match_quality,
    upper_triangle,
)
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.loop_closure import LoopCloser, LoopClosureConfig
from mrmap.mapping.matching import MatchResult
from mrmap.protocol import se2
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Registration, Scan

_SCAN = Scan(0.0, -1.0, 0.5, 0.1, 10.0, np.array([1.0, 2.0, 3.0, 4.0, 5.0], np.float32))
_COV6 = (1.5e-5, -2.5e-6, 1.0e-6, 9.0e-6, 5.0e-7, 1.25e-6)


def _registration(**fields) -> Registration:
    return Registration("r0", "boot1", 3, 12.5, (1.0, 2.0, 0.5), (0.5, 0.25, 0.1), _SCAN,
                        **fields)


def test_the_match_quality_round_trips_and_an_older_payload_decodes_without_it():
    got = decode(encode(_registration(match_cov=_COV6, match_score=0.875)), Registration)
    assert got.match_cov == _COV6 and got.match_score == 0.875
    old = decode(encode(_registration()), Registration)  # what an older sender sends
    assert old.match_cov == () and old.match_score == -1.0
    assert b"match_cov" not in encode(_registration())


@pytest.mark.parametrize("cov, score, what", [
    ((1e-5,) * 5, 0.5, "6 numbers"), ((-1e-5,) + _COV6[1:], 0.5, "negative"),
    ((math.nan,) + _COV6[1:], 0.5, "not finite"), (_COV6, 1.5, "match_score")])
def test_a_bad_match_quality_is_refused_naming_the_field(cov, score, what):
    import msgpack
    body = msgpack.unpackb(encode(_registration(match_cov=_COV6, match_score=0.5)))
    body["match_cov"] = list(cov)
    body["match_score"] = score
    with pytest.raises(DecodeError, match=what):
        decode(msgpack.packb(body), Registration)


def test_match_quality_of_a_match_and_of_none():
    cov = np.array([[_COV6[0], _COV6[1], _COV6[2]], [_COV6[1], _COV6[3], _COV6[4]],
                    [_COV6[2], _COV6[4], _COV6[5]]])
    assert match_quality(MatchResult((0.0, 0.0, 0.0), cov, 0.8, True, 3)) == (_COV6, 0.8)
    assert match_quality(None) == ((), -1.0)
    assert upper_triangle(np.full((3, 3), np.inf)) == ()  # a degenerate Hessian: unknown
    assert body_covariance(0.3, ()) is None


def _random_cov(rng, sd) -> np.ndarray:
    a = rng.normal(size=(3, 3)) * 0.3 + np.eye(3)
    d = np.diag(sd)
    return d @ (a @ a.T) @ d / 2.0


def test_the_edge_covariance_is_the_relative_pose_s_as_gtsam_whitens_it():
    """Monte Carlo: both poses perturbed by their map-frame covariances; the spread of
    Logmap(measured^-1 (a^-1 b)) is the edge covariance (no floor, no cap)."""
    rng = np.random.default_rng(3)
    a, b = (1.0, -2.0, 0.7), (1.4, -1.7, 1.1)
    cov_a, cov_b = _random_cov(rng, [0.01, 0.02, 0.01]), _random_cov(rng, [0.02, 0.01, 0.02])
    rel = se2.between(a, b)
    info = ChainInformation(scale=1.0, cap_xy=10.0, cap_theta=10.0, max_correlation=1.0)
    got = chain_edge_covariance(body_covariance(a[2], cov_a), body_covariance(b[2], cov_b),
                                rel, (1e-9, 1e-9, 1e-9), info)
    n = 20000
    da = rng.multivariate_normal(np.zeros(3), cov_a, n)
    db = rng.multivariate_normal(np.zeros(3), cov_b, n)
    measured = gtsam.Pose2(*rel)
    errs = np.empty((n, 3))
    for k in range(n):
        pa = gtsam.Pose2(*(np.asarray(a) + da[k]))
        pb = gtsam.Pose2(*(np.asarray(b) + db[k]))
        errs[k] = gtsam.Pose2.Logmap(measured.between(pa.between(pb)))
    sample = np.cov(errs.T)
    assert np.allclose(got, sample, atol=0.06 * np.sqrt(np.outer(np.diag(sample),
                                                                 np.diag(sample))).max())
    assert np.allclose(np.sqrt(np.diag(got)), np.sqrt(np.diag(sample)), rtol=0.05)


def test_the_edge_covariance_does_not_depend_on_the_map_frame():
    rng = np.random.default_rng(4)
    a, b = (1.0, -2.0, 0.7), (1.4, -1.7, 1.1)
    cov_a, cov_b = _random_cov(rng, [0.01, 0.02, 0.01]), _random_cov(rng, [0.02, 0.01, 0.02])
    info = ChainInformation(scale=1.0, cap_xy=10.0, cap_theta=10.0)
    floor = (1e-9, 1e-9, 1e-9)
    want = chain_edge_covariance(body_covariance(a[2], cov_a), body_covariance(b[2], cov_b),
                                 se2.between(a, b), floor, info)
    frame = (3.0, -1.0, 2.1)  # the whole map turned and moved
    r = np.eye(3)
    r[:2, :2] = [[math.cos(frame[2]), -math.sin(frame[2])],
                 [math.sin(frame[2]), math.cos(frame[2])]]
    a2, b2 = se2.compose(frame, a), se2.compose(frame, b)
    got = chain_edge_covariance(body_covariance(a2[2], r @ cov_a @ r.T),
                                body_covariance(b2[2], r @ cov_b @ r.T),
                                se2.between(a2, b2), floor, info)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-15)


def test_one_bad_hessian_neither_pins_nor_frees_the_edge():
    info = ChainInformation(scale=3.0, cap_xy=0.2, cap_theta=0.1)
    motion = (0.012, 0.012, 0.006)
    tiny, huge = np.eye(3) * 1e-14, np.eye(3) * 1e3
    pinned = chain_edge_covariance(tiny, tiny, (0.1, 0.0, 0.05), motion, info)
    assert np.allclose(np.sqrt(np.diag(pinned)), motion)  # the motion sigmas are the floor
    freed = chain_edge_covariance(huge, tiny, (0.1, 0.0, 0.05), motion, info)
    assert np.allclose(np.sqrt(np.diag(freed)), (0.2, 0.2, 0.1))  # the caps
    assert np.linalg.eigvalsh(freed).min() > 0.0



@pytest.mark.parametrize("cov6", [
    (1.0, 1.0, -1.0, 1.0, 1.0, 1.0),  # finite, variances >= 0, not a covariance
    (1e-5, 9e-6, -9e-6, 1e-5, 9e-6, 1e-5),
    (1.0, -1e308, 0.0, 1.0, 0.0, 1.0),
    (1e308,) * 6,
])
def test_absurd_match_numbers_never_reach_the_graph_as_a_bad_noise(cov6):
    """A decodable registration's match_cov that is no covariance, or overflows, is taken
    as unknown or as the loosest edge, never as a noise gtsam refuses (the loop thread)."""
    closer = LoopCloser(LoopClosureConfig(search_every=1000))
    points = np.array([[1.0, 0.0], [0.0, 1.0]])
    for k in range(3):
        closer.add_node("r0", (0.5 * k, 0.0, 0.0), points,
                        match_cov=body_covariance(0.3, cov6))
    closer.graph.batch_optimize()
    assert np.all(np.isfinite(closer.graph.poses()[:3]))


def _chain_with_a_contradicting_closure(weak_at: int | None) -> np.ndarray:
    """A straight chain of 11 nodes 0.5 m apart; a closure says node 10 is 0.1 m to the
    left of where the chain puts it; the match at node weak_at (if any) was weak."""
    closer = LoopCloser(LoopClosureConfig(search_every=1000, closure_kernel=100.0,
                                          chain_match_scale=3.0))
    good = np.diag([1e-6, 1e-6, 1e-7])  # Hector's ~1 mm: every edge at its motion floor
    weak = np.diag([1e-3, 1e-3, 1e-6])  # 3 cm: x the scale, its edges' x, y sigma >= 9 cm
    points = np.array([[1.0, 0.0], [0.0, 1.0]])
    anchor = closer.add_node("r0", (0.0, 0.0, 0.0), points, match_cov=good)[0]
    for k in range(1, 11):
        closer.add_node("r0", (0.5 * k, 0.0, 0.0), points,
                        match_cov=weak if k == weak_at else good)
    # a second robot's node, anchored at the truth, sees node 10 0.1 m to its left
    other = closer.add_node("r1", (5.0, 1.0, 0.0), points, match_cov=good)[0]
    closer.add_closure(other, 10, (0.0, -0.9, 0.0))
    closer.graph.batch_optimize()
    poses = closer.graph.poses()
    assert anchor == 0
    return poses[:11]


def test_a_weak_match_lets_a_closure_move_its_own_edge():
    """Equal matches spread the closure's 0.1 m over all ten edges; a weak match at node 6
    frees its two edges (5 -> 6, 6 -> 7): they take most of it, the rest keeps its shape."""
    even = np.diff(_chain_with_a_contradicting_closure(None)[:, 1])
    weak = np.diff(_chain_with_a_contradicting_closure(6)[:, 1])
    assert np.ptp(even) < 0.35 * np.abs(even).max()  # spread over them all (bent, not sheared)
    assert weak[5] + weak[6] > 0.5 * weak.sum() > 0.0  # node 6's edges take most of it
    assert min(weak[5], weak[6]) > 3 * max(even[5], even[6])
    assert max(np.delete(weak, [5, 6])) < min(even)  # the others less than evenly


def test_the_center_weighs_a_registration_s_chain_edge_by_its_match(tmp_path):
    """The center's loop closer (its thread's _add, run here): a registration that carries
    a weak match gets a chain edge with larger sigmas than one with a good match, in the
    final batch; the live graph keeps the motion sigmas."""
    rng = np.random.default_rng(5)
    truth = loop_path()[:4]
    scans = loop_scans(truth, rng)
    loops = CenterLoopCloser(LoopClosureConfig(), RegisterConfig(), TileStore().geometry,
                             math.inf, FrameBook(tmp_path / "corrections.jsonl"),
                             lambda rid, payload: None)
    good, weak = (1e-6, 0.0, 0.0, 1e-6, 0.0, 1e-7), (1e-3, 0.0, 0.0, 1e-3, 0.0, 1e-4)
    for k, (pose, scan) in enumerate(zip(truth, scans, strict=True)):
        reg = Registration("r0", "boot1", k, float(scan.stamp), tuple(pose), tuple(pose),
                           scan, match_cov=weak if k == 3 else good)
        loops.offer(reg)
        loops._inbox.get_nowait()
        loops._taken += 1
        loops._add(reg, live=True)
    def chain_sigmas(graph):
        return [np.sqrt(np.diag(graph.at(k).noiseModel().covariance()))
                for k in range(graph.size()) if isinstance(graph.at(k), gtsam.BetweenFactorPose2)]

    final = chain_sigmas(loops.closer.graph._batch_factors)  # the final batch's
    assert len(final) == 3
    assert final[2][0] > 3 * final[1][0] and final[2][2] > 3 * final[1][2]
    # the live graph keeps the motion sigmas (LoopClosureConfig.chain_match_live=False)
    live = chain_sigmas(loops.closer.graph._all_factors)
    assert np.allclose(live[2], live[1], rtol=0.5) and live[2][0] < final[2][0] / 3
