"""Loop closure: the correlative matcher, the pose graph, the closer on a synthetic corridor
loop, wrong closures, and the re-render of moved scans."""

import math

import numpy as np
import pytest
from loop_world import drifted, loop_path, loop_scans
from synthetic_world import ROOM_SEGMENTS, raycast

from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.correlative import (
    _branch_and_bound,
    _rotated_cells,
    angular_step,
    build_likelihood_grid,
    match_correlative,
)
from mrmap.mapping.grid import TileStore
from mrmap.mapping.loop_closure import LoopCloser, LoopClosureConfig, closure_batch_sigmas
from mrmap.mapping.posegraph import PoseGraph
from mrmap.mapping.register import register_scans
from mrmap.mapping.rerender import install, render_moved, rerender, scan_box
from mrmap.mapping.scan_points import scan_endpoints
from mrmap.protocol import se2
from mrmap.protocol.geometry import TileGeometry


def _segment_points(segments, spacing=0.02):
    pts = []
    for x0, y0, x1, y1 in segments:
        n = max(2, int(math.hypot(x1 - x0, y1 - y0) / spacing) + 1)
        pts.append(np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], axis=1))
    return np.concatenate(pts)


def test_correlative_match_recovers_a_pose_from_far_off():
    grid = build_likelihood_grid(_segment_points(ROOM_SEGMENTS), 0.05, 0.05, 2.0, 6)
    truth = (0.3, 0.2, 0.4)
    pts = scan_endpoints(raycast(truth, noise=0.01, rng=np.random.default_rng(1)))[::3]
    m = match_correlative(grid, pts, (0.9, -0.3, 0.2), 1.0, 0.3, 0.4, 0.3, 0.1)
    assert m.score > 0.7
    assert math.hypot(m.pose[0] - truth[0], m.pose[1] - truth[1]) < 0.03
    assert abs(m.pose[2] - truth[2]) < math.radians(1.0)
    assert m.second_score < 0.9 * m.score


def test_branch_and_bound_finds_the_exhaustive_optimum():
    rng = np.random.default_rng(3)
    grid = build_likelihood_grid(rng.uniform(0, 6, (300, 2)), 0.05, 0.08, 1.0, 4)
    pts = rng.uniform(-2, 2, (40, 2))
    guess = (3.0, 3.0, 0.1)
    thetas = guess[2] + angular_step(pts, 0.05) * np.arange(-3, 4)
    cells = _rotated_cells(pts, thetas, guess[0], guess[1], grid.origin[0], grid.origin[1],
                           0.05)
    n_xy = 10
    stack = np.empty((len(thetas) * 4 + 64, 4), dtype=np.int64)
    best, _ = _branch_and_bound(grid.pyramid, cells, n_xy, 4, 0.0, -1, 0, 0, 0, 0, 0, stack)
    values = grid.values
    brute = -1.0
    for k in range(len(thetas)):
        for iy in range(-n_xy, n_xy + 1):
            for ix in range(-n_xy, n_xy + 1):
                c, r = cells[k, :, 0] + ix, cells[k, :, 1] + iy
                ok = (c >= 0) & (c < values.shape[1]) & (r >= 0) & (r < values.shape[0])
                brute = max(brute, float(values[r[ok], c[ok]].sum() / len(pts)))
    assert best[0] == pytest.approx(brute, abs=1e-6)


def test_a_featureless_corridor_is_refused_as_ambiguous():
    corridor = np.array([(-30.0, -1.5, 30.0, -1.5), (-30.0, 1.5, 30.0, 1.5)])
    grid = build_likelihood_grid(_segment_points(corridor), 0.05, 0.05, 2.0, 6)
    pts = scan_endpoints(raycast((0.0, 0.0, 0.0), corridor, range_max=10.0))
    m = match_correlative(grid, pts, (0.5, 0.1, 0.0), 1.5, 0.1, 0.4, 0.3, 0.1)
    assert m.score > 0.8
    assert m.second_score >= 0.9 * m.score


def _run_closer(truth, estimate, scans, enabled=True):
    config = LoopClosureConfig(search_every=4 if enabled else 10 ** 9)
    closer = LoopCloser(config)
    correction = (0.0, 0.0, 0.0)
    for est, scan in zip(estimate, scans, strict=True):
        pose = se2.compose(correction, tuple(est))  # the tracker follows every correction
        _, update = closer.add_node("r0", pose, scan_endpoints(scan))
        if update is not None:
            correction = se2.compose(update.corrections["r0"], correction)
            closer.corrected("r0", update.corrections["r0"])
    closer.optimize()
    poses = closer.graph.poses()
    return closer, np.hypot(poses[:, 0] - truth[:, 0], poses[:, 1] - truth[:, 1])


@pytest.fixture(scope="module")
def corridor_loop():
    rng = np.random.default_rng(7)
    truth = loop_path()
    return truth, drifted(truth, 0.004, rng), loop_scans(truth, rng)


def test_corridor_loop_drifts_without_closure_and_closes_with_it(corridor_loop):
    truth, estimate, scans = corridor_loop
    _, err_open = _run_closer(truth, estimate, scans, enabled=False)
    closer, err = _run_closer(truth, estimate, scans)
    assert err_open.max() > 1.5  # the drift the loop must remove
    assert closer.counters.accepted >= 3
    assert err[-1] < 0.1
    assert err.max() < 0.15 * err_open.max()


def test_injected_false_closures_are_absorbed(corridor_loop):
    truth, estimate, scans = corridor_loop
    closer, _ = _run_closer(truth, estimate, scans)
    rng = np.random.default_rng(11)
    n = len(closer)
    for _ in range(6):  # closures between far-apart places, claiming they are 1-3 m apart
        j, i = sorted(rng.choice(n, 2, replace=False))
        closer.add_closure(int(j), int(i), (rng.uniform(1, 3), rng.uniform(-1, 1),
                                            rng.uniform(-0.5, 0.5)))
    closer.optimize()
    poses = closer.graph.poses()
    err = np.hypot(poses[:, 0] - truth[:, 0], poses[:, 1] - truth[:, 1])
    assert np.percentile(err, 95) < 0.25
    assert np.median(err) < 0.1


def test_pose_graph_puts_consistent_edges_back_on_a_unit_square():
    graph = PoseGraph()
    graph.add_node((0.0, 0.0, 0.0), anchored=True)
    rng = np.random.default_rng(2)
    square = [(0.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2), (1.0, 1.0, math.pi),
              (0.0, 1.0, -math.pi / 2)]
    for k in range(1, 4):  # guesses 10-20 cm off; edges 1 m then a quarter turn
        graph.add_node(np.asarray(square[k]) + rng.uniform(-0.2, 0.2, 3))
        graph.add_odometry(k - 1, k, (1.0, 0.0, math.pi / 2), (0.05, 0.05, 0.01))
    graph.add_closure(3, 0, (1.0, 0.0, math.pi / 2), (0.05, 0.05, 0.01))
    poses = graph.optimize()
    for got, want in zip(poses, square, strict=True):
        assert se2.between(tuple(got), want) == pytest.approx((0, 0, 0), abs=1e-4)


def test_rerender_equals_a_fresh_render_at_the_new_poses():
    rng = np.random.default_rng(5)
    truth = loop_path(0.5)[:60]
    scans = loop_scans(truth, rng)
    params = RegisterConfig()
    store = TileStore()
    register_scans(store, truth, scans, params)
    moved = np.arange(30, 60)
    new = truth.copy()
    new[moved] = se2.compose((0.3, -0.2, 0.05), truth[moved])
    boxes = np.array([scan_box(s, math.inf, params.max_range_clear)
                      for s in scans])
    written = rerender(store, scans, boxes, new, moved, truth[moved], params)
    assert written > 0
    fresh = TileStore()
    register_scans(fresh, new, scans, params)
    _assert_same_map(store, fresh, atol=1e-5)


def test_loop_closing_mapper_keeps_a_drifting_robot_on_its_loop(corridor_loop):
    """The serial pipeline with loop closure, odometry drifting by 0.4 deg per metre: the
    optimized trajectory ends on the truth and beats the live one; the map was re-rendered
    and the tracker followed every correction."""
    from mrmap.mapping.config import GatingConfig, MappingConfig
    from mrmap.mapping.loop_pipeline import LoopClosingMapper
    from mrmap.mapping.matching import MatcherKind

    truth, odometry, scans = corridor_loop
    config = MappingConfig(gating=GatingConfig(hector_min_distance=0.2, hector_min_angle=0.1))
    mapper = LoopClosingMapper(TileStore(), {"r0": tuple(truth[0])}, MatcherKind.HECTOR,
                               True, config)
    for scan, odom in zip(scans, odometry, strict=True):
        mapper.process("r0", scan, tuple(odom))
    mapper.closer.optimize()
    _, live = mapper.online_trajectory("r0")
    _, best = mapper.trajectory("r0")
    err_live = np.hypot(*(live[:, :2] - truth[:, :2]).T)
    err = np.hypot(*(best[:, :2] - truth[:, :2]).T)
    assert mapper.closer.counters.accepted >= 1
    assert err[-1] < 0.1
    assert err.mean() <= err_live.mean() + 1e-3


def test_rerender_of_a_few_moved_scans_equals_a_fresh_render_everywhere():
    """Golden test of the partial case: a few scans of the whole loop move; the re-render
    draws only part of the kept scans, rewrites only part of the tiles, and afterwards
    every cell of every level equals a fresh render of all scans at the new poses."""
    rng = np.random.default_rng(11)
    truth = loop_path(0.5)
    scans = loop_scans(truth, rng)
    params = RegisterConfig()
    geometry = TileGeometry(resolution=0.025, levels=2, tile_size=64)  # 3.2 m coarse tiles
    store = TileStore(geometry)
    register_scans(store, truth, scans, params)
    versions = [store.level(lv).versions[:store.level(lv).n].copy()
                for lv in range(store.geometry.levels)]
    moved = np.arange(10, 16)
    new = truth.copy()
    new[moved] = se2.compose((0.15, -0.1, 0.03), truth[moved])
    boxes = np.array([scan_box(s, math.inf, params.max_range_clear) for s in scans])
    batch = render_moved(store.geometry, scans, boxes, new, moved, truth[moved], params)
    assert 0 < len(batch.drawn) < len(scans)
    written = install(store, batch)
    fresh = TileStore(geometry)
    register_scans(fresh, new, scans, params)
    untouched = sum(int((store.level(lv).versions[:len(versions[lv])] == versions[lv]).sum())
                    for lv in range(store.geometry.levels))
    _assert_same_map(store, fresh, atol=0.0)
    assert written > 0 and untouched > 0  # a partial re-render, exact everywhere


def test_deferred_rerender_keeps_the_map_and_trackers_consistent(corridor_loop):
    """Re-renders wait for a large correction (or a count of nodes): fewer of them than the
    eager setting, the same accuracy, and after `flush` every node is drawn within the moved
    thresholds of its optimized pose and no correction is left pending."""
    from mrmap.mapping.config import GatingConfig, MappingConfig
    from mrmap.mapping.loop_pipeline import LoopClosingMapper
    from mrmap.mapping.matching import MatcherKind

    truth, odometry, scans = corridor_loop
    config = MappingConfig(gating=GatingConfig(hector_min_distance=0.2, hector_min_angle=0.1))
    runs = {}
    every = {"optimize_every_nodes": 2, "optimize_every_closures": 1}  # many optimizations
    for name, loops in (("eager", LoopClosureConfig(rerender_correction_xy=0.0,
                                                    rerender_correction_theta=0.0,
                                                    rerender_every_nodes=0, **every)),
                        ("deferred", LoopClosureConfig(rerender_correction_xy=0.2,
                                                       rerender_correction_theta=0.05,
                                                       rerender_every_nodes=10 ** 6,
                                                       **every))):
        mapper = LoopClosingMapper(TileStore(), {"r0": tuple(truth[0])}, MatcherKind.HECTOR,
                                   True, config, loops)
        for scan, odom in zip(scans, odometry, strict=True):
            mapper.process("r0", scan, tuple(odom))
        mapper.flush()
        poses = mapper.closer.graph.poses()
        d = se2.between(mapper._rendered[:len(poses)], poses)
        assert np.hypot(d[:, 0], d[:, 1]).max() <= loops.moved_xy
        assert np.abs(d[:, 2]).max() <= loops.moved_theta
        assert all(c == (0.0, 0.0, 0.0) for c in mapper._pending.values())
        _, best = mapper.trajectory("r0")
        runs[name] = (mapper, np.hypot(*(best[:, :2] - truth[:, :2]).T))
    eager, deferred = runs["eager"][0], runs["deferred"][0]
    assert deferred.closer.counters.optimizations >= 3
    assert deferred.rerenders < eager.rerenders
    assert runs["deferred"][1][-1] < 0.1
    assert runs["deferred"][1].mean() <= runs["eager"][1].mean() + 0.02


def test_rerender_is_due_on_a_large_pending_correction_or_a_count_of_nodes():
    from mrmap.mapping.rerender_policy import rerender_due

    c = LoopClosureConfig(rerender_correction_xy=0.05, rerender_correction_theta=0.02,
                          rerender_every_nodes=400)
    small = {"r0": (0.03, -0.02, 0.01), "r1": (0.0, 0.0, 0.0)}
    assert not rerender_due(c, small, 399)
    assert rerender_due(c, small, 400)
    assert rerender_due(c, {**small, "r1": (0.0, 0.06, 0.0)}, 0)
    assert rerender_due(c, {**small, "r1": (0.0, 0.0, -0.03)}, 0)
    eager = LoopClosureConfig(rerender_correction_xy=0.0, rerender_correction_theta=0.0)
    assert rerender_due(eager, {"r0": (0.0, 0.0, 0.0)}, 0)


def test_the_ambiguity_floor_keeps_every_decision_and_scores_fewer_bounds():
    """Searching the second hypothesis only above ambiguity_ratio x the best: the same pose
    and the same accept / refuse decision as above min_score, in fewer bounds."""
    room = build_likelihood_grid(_segment_points(ROOM_SEGMENTS), 0.05, 0.05, 2.0, 6)
    room_pts = scan_endpoints(raycast((0.3, 0.2, 0.4), noise=0.01,
                                      rng=np.random.default_rng(1)))[::3]
    corridor = np.array([(-30.0, -1.5, 30.0, -1.5), (-30.0, 1.5, 30.0, 1.5)])
    hall = build_likelihood_grid(_segment_points(corridor), 0.05, 0.05, 2.0, 6)
    hall_pts = scan_endpoints(raycast((0.0, 0.0, 0.0), corridor, range_max=10.0))
    decisions = []
    for grid, pts, guess, window in ((room, room_pts, (0.9, -0.3, 0.2), 1.0),
                                     (hall, hall_pts, (0.5, 0.1, 0.0), 1.5)):
        full = match_correlative(grid, pts, guess, window, 0.3, 0.4, 0.3, 0.1)
        floored = match_correlative(grid, pts, guess, window, 0.3, 0.4, 0.3, 0.1,
                                    ambiguity_ratio=0.9)
        assert floored.pose == full.pose and floored.score == full.score
        refused = full.second_score >= 0.9 * full.score
        assert (floored.second_score >= 0.9 * floored.score) == refused
        assert floored.candidates <= full.candidates
        decisions.append(refused)
    assert decisions == [False, True]  # one of each: the room accepted, the corridor refused


def _assert_same_map(store, fresh, atol: float) -> None:
    """Every level of store equals fresh's over both maps' bounds (atol 0: bit for bit)."""
    for lv in range(store.geometry.levels):
        x0, y0, x1, y1 = store.bounds(lv)
        f0, g0, f1, g1 = fresh.bounds(lv)
        box = (min(x0, f0), min(y0, g0), max(x1, f1), max(y1, g1))
        a, oa = store.dense(lv, box)
        b, ob = fresh.dense(lv, box)
        assert oa == ob
        if atol == 0.0:
            np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_allclose(a, b, atol=atol)


def test_batch_optimize_reaches_the_optimum_and_the_graph_stays_incremental():
    """The end-of-run batch (Levenberg-Marquardt over every edge) puts a perturbed square
    back, and iSAM2 continues from it: a node added afterwards lands where its edge says."""
    graph = PoseGraph()
    graph.add_node((0.0, 0.0, 0.0), anchored=True)
    rng = np.random.default_rng(5)
    square = [(0.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2), (1.0, 1.0, math.pi),
              (0.0, 1.0, -math.pi / 2)]
    for k in range(1, 4):
        graph.add_node(np.asarray(square[k]) + rng.uniform(-0.2, 0.2, 3))
        graph.add_odometry(k - 1, k, (1.0, 0.0, math.pi / 2), (0.05, 0.05, 0.01))
    graph.add_closure(3, 0, (1.0, 0.0, math.pi / 2), (0.05, 0.05, 0.01))
    poses = graph.batch_optimize()
    for got, want in zip(poses, square, strict=True):
        assert se2.between(tuple(got), want) == pytest.approx((0, 0, 0), abs=1e-4)
    graph.add_node((0.3, 0.2, 0.5))
    graph.add_odometry(0, 4, (0.5, 0.0, 0.0), (0.01, 0.01, 0.01))
    assert se2.between(tuple(graph.optimize()[4]), (0.5, 0.0, 0.0)) == pytest.approx(
        (0, 0, 0), abs=1e-4)


def test_a_batch_from_the_latest_estimate_hands_what_was_pending_to_isam2_once():
    """A closure added after the last update and solved by a batch from the latest estimate
    (not from iSAM2's): iSAM2 restarts with it, so the next update adds it no second time
    and keeps the batch's optimum (a closure weighed twice would pull the chain further)."""
    graph = PoseGraph(closure_kernel=100.0)  # (all but Gaussian: the weights are the sigmas')
    graph.add_node((0.0, 0.0, 0.0), anchored=True)
    for k in range(1, 4):
        graph.add_node((float(k), 0.0, 0.0))
        graph.add_odometry(k - 1, k, (1.0, 0.0, 0.0), (0.05, 0.05, 0.01))
    graph.optimize()
    graph.add_closure(0, 3, (3.3, 0.0, 0.0), (0.05, 0.05, 0.01))  # 0.3 m against the chain
    batch = graph.batch_solve(from_incremental=False)
    graph.restart_incremental()
    # the chain's variance 3 x 0.05^2 against the closure's 0.05^2: 3/4 of the 0.3 m
    assert batch[3, 0] == pytest.approx(3.225, abs=0.005)
    np.testing.assert_allclose(graph.optimize(), batch, atol=1e-6)


def test_finish_closes_across_robots_what_the_live_search_left(corridor_loop):
    """Two robots on the corridor loop (r1 starts where r0 stops and drives on over r0's
    start), no live search: the end-of-run search finds the closures between them and the
    batch pulls r1's drifted end back onto r0's map."""
    truth, _, scans = corridor_loop
    split = 130
    r1_truth = truth[split:]
    r1_est = drifted(r1_truth, 0.0008, np.random.default_rng(3))
    closer = LoopCloser(LoopClosureConfig(search_every=10 ** 9))
    for k in range(split):
        closer.add_node("r0", tuple(truth[k]), scan_endpoints(scans[k]))
    for k, est in enumerate(r1_est):
        closer.add_node("r1", tuple(est), scan_endpoints(scans[split + k]))
    closer.optimize()
    before = closer.graph.poses().copy()
    update = closer.finish()
    after = closer.graph.poses()
    err_before = np.hypot(*(before[split:, :2] - r1_truth[:, :2]).T)
    err_after = np.hypot(*(after[split:, :2] - r1_truth[:, :2]).T)
    across = [(j, i) for j, i, _r, _s in closer.closures
              if closer.node_robot(j) != closer.node_robot(i)]
    assert closer.counters.final_accepted >= 5 and len(across) >= 5
    pairs = closer.closures_by_pair()  # the report's count per robot pair
    assert pairs.get("r0-r1", 0) == len(across)
    assert sum(pairs.values()) == len(closer.closures)
    assert err_before[-20:].mean() > 0.1  # the drift there is to remove (0.15 m)
    assert err_after[-20:].mean() < 0.03  # (0.005 m; 0.15 m without the final search)
    assert update is not None and "r1" in update.corrections


def _far_drifted_pair(corridor_loop, rematch_every: int, batch_deadline: float | None = None,
                      budget_s: float | None = None):
    """r0 on the corridor loop at its true poses, r1 from where r0 stops on over r0's start
    drifting ~1 m by its end, no live search. Returns (closer after finish, r1's error
    against the truth per node [m])."""
    truth, _, scans = corridor_loop
    split = 130
    r1_truth = truth[split:]
    r1_est = drifted(r1_truth, 0.005, np.random.default_rng(3))
    closer = LoopCloser(LoopClosureConfig(search_every=10 ** 9,
                                          final_rematch_every=rematch_every))
    for k in range(split):
        closer.add_node("r0", tuple(truth[k]), scan_endpoints(scans[k]))
    for k, est in enumerate(r1_est):
        closer.add_node("r1", tuple(est), scan_endpoints(scans[split + k]))
    closer.optimize()
    closer.finish(budget_s=budget_s, batch_deadline=batch_deadline)
    return closer, np.hypot(*(closer.graph.poses()[split:, :2] - r1_truth[:, :2]).T)


def test_the_rematch_at_the_batch_poses_closes_what_the_drifted_estimate_missed(
        corridor_loop):
    """Within the final window of r1's drifted estimate only its start meets r0's map: the
    batch over those few closures leaves r1's end centimetres off; searched again at the
    batch's poses, r1's whole pass closes with r0's and the batch again flattens it."""
    once, err_once = _far_drifted_pair(corridor_loop, 0)
    again, err_again = _far_drifted_pair(corridor_loop, 2)
    assert once.counters.final_accepted == again.counters.final_accepted <= 5
    assert (once.counters.rematch_searched, once.counters.batch_solves) == (0, 1)
    assert again.counters.rematch_accepted >= 10 and again.counters.batch_solves == 2
    assert err_once[-20:].mean() > 0.03
    assert err_again[-20:].mean() < 0.015 and err_again.max() < 0.03


def test_a_finish_out_of_time_does_not_rematch(corridor_loop):
    """A deadline already past, or no search budget: the batch once, no search after it, the
    result the same as with the rematch off."""
    late, err_late = _far_drifted_pair(corridor_loop, 2, batch_deadline=0.0)
    off, err_off = _far_drifted_pair(corridor_loop, 0, batch_deadline=0.0)
    assert (late.counters.rematch_searched, late.counters.batch_solves) == (0, 1)
    np.testing.assert_allclose(err_late, err_off, atol=1e-12)
    spent, err_spent = _far_drifted_pair(corridor_loop, 2, budget_s=0.0)
    assert (spent.counters.rematch_searched, spent.counters.batch_solves) == (0, 1)
    np.testing.assert_allclose(err_spent, _far_drifted_pair(corridor_loop, 0, budget_s=0.0)[1],
                               atol=1e-12)


def _two_closures_disagreeing(score_ref: float) -> tuple[float, float]:
    """A free node seen by two robots anchored at the origin: a closure scored 0.95 puts it
    5 cm to the left of (1, 0), one scored 0.70 5 cm to the right. Returns its y [m] after
    the live optimization and after the end-of-run batch."""
    closer = LoopCloser(LoopClosureConfig(search_every=1000, closure_kernel=100.0,
                                          final_search_every=0, closure_score_ref=score_ref))
    points = np.array([[1.0, 0.0], [0.0, 1.0]])
    a = closer.add_node("r0", (0.0, 0.0, 0.0), points)[0]
    b = closer.add_node("r1", (0.0, 0.0, 0.0), points)[0]
    free = closer.add_node("r2", (1.0, 0.0, 0.0), points, anchored_start=False)[0]
    closer.add_closure(a, free, (1.0, 0.05, 0.0), score=0.95)
    closer.add_closure(b, free, (1.0, -0.05, 0.0), score=0.70)
    live = closer.optimize()
    live_y = float(closer.graph.poses()[free, 1])
    assert live.moved.size == 0
    closer.finish()
    return live_y, float(closer.graph.poses()[free, 1])


def test_a_weaker_closure_pulls_less_in_the_final_batch_only():
    """Scores 0.95 and 0.70 against the reference 0.85: the weaker closure's sigmas x 2 in
    the batch (a quarter of the weight), so the node sits at 0.05 (1 - 1/4) / (1 + 1/4) =
    3 cm; live, and with the rule off (score_ref 0), both weigh the same: midway."""
    live_y, batch_y = _two_closures_disagreeing(0.85)
    assert live_y == pytest.approx(0.0, abs=1e-4)
    assert batch_y == pytest.approx(0.03, abs=1e-3)
    assert _two_closures_disagreeing(0.0) == pytest.approx((0.0, 0.0), abs=1e-4)


def test_closure_batch_sigmas_only_loosen_below_the_reference_score():
    sigmas = (0.03, 0.03, 0.01)
    assert closure_batch_sigmas(sigmas, 0.95, 0.85) is None  # never stiffer than the fixed
    assert closure_batch_sigmas(sigmas, 0.85, 0.85) is None
    assert closure_batch_sigmas(sigmas, 0.70, 0.85) == pytest.approx((0.06, 0.06, 0.02))
    assert closure_batch_sigmas(sigmas, 0.70, 0.0) is None  # the rule off
    assert closure_batch_sigmas(sigmas, float("nan"), 0.85) is None
