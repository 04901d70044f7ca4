"""Submaps kept across optimizations (mapping.loop_closure): the rule that keeps one (every
endpoint within `submap_keep` of a rebuild, after the anchor's rigid move), and the corridor
loop closed with kept submaps against the same loop with every submap rebuilt."""

import math
from dataclasses import replace

import numpy as np
from loop_world import drifted, loop_path, loop_scans

from mrmap.mapping.loop_closure import LoopCloser, LoopClosureConfig, _still_rigid, _Submap
from mrmap.mapping.scan_points import scan_endpoints
from mrmap.protocol import se2


def _submap(poses: np.ndarray, reach: float) -> _Submap:
    members = np.arange(len(poses))
    return _Submap(None, members, poses.copy(), np.full(len(poses), reach))


def test_a_submap_is_kept_under_a_rigid_move_and_rebuilt_past_a_quarter_cell():
    rng = np.random.default_rng(2)
    built = np.column_stack([rng.uniform(-5, 5, (8, 2)), rng.uniform(-3, 3, 8)])
    sub = _submap(built, reach=10.0)
    keep = 0.0125
    assert _still_rigid(sub, 3, built.copy(), keep)  # nothing moved
    moved = np.asarray(se2.compose((1.0, -2.0, 0.5), built))  # the whole chain, rigidly
    assert _still_rigid(sub, 3, moved, keep)
    nudged = moved.copy()
    nudged[5, 0] += 0.02  # one member 2 cm off its rigidly carried place
    assert not _still_rigid(sub, 3, nudged, keep)
    turned = moved.copy()
    turned[6, 2] += 0.002  # 2 mrad: its endpoints 10 m out move by 2 cm
    assert not _still_rigid(sub, 3, turned, keep)
    small = moved.copy()
    small[6, 2] += 0.0005  # 5 mm at 10 m
    small[2, 1] += 0.005
    assert _still_rigid(sub, 3, small, keep)
    assert not _still_rigid(sub, 3, small, 0.0)  # submap_keep 0: rebuilt once anything moved


def _close_loop(config: LoopClosureConfig, estimate, scans) -> LoopCloser:
    closer = LoopCloser(config)
    correction = (0.0, 0.0, 0.0)
    for est, scan in zip(estimate, scans, strict=True):
        _, update = closer.add_node("r0", se2.compose(correction, tuple(est)),
                                    scan_endpoints(scan))
        if update is not None:
            correction = se2.compose(update.corrections["r0"], correction)
            closer.corrected("r0", update.corrections["r0"])
    return closer


def test_kept_submaps_close_the_corridor_loop_as_rebuilt_ones_do():
    rng = np.random.default_rng(7)
    truth = loop_path()
    estimate, scans = drifted(truth, 0.004, rng), loop_scans(truth, rng)
    # searched more often than the default, so that submaps are asked for again after
    # optimizations moved them
    config = LoopClosureConfig(search_every=2, optimize_every_nodes=6,
                               optimize_every_closures=2, submap_keep=0.0125)
    kept = _close_loop(config, estimate, scans)
    rebuilt = _close_loop(replace(config, submap_keep=0.0), estimate, scans)
    assert kept.counters.submaps_reused > 0
    assert rebuilt.counters.submaps_reused == 0
    assert kept.counters.submaps_built < rebuilt.counters.submaps_built
    assert kept.counters.accepted >= 3
    pairs = {(j, i): rel for j, i, rel, _s in kept.closures}
    same = [(pairs[(j, i)], rel) for j, i, rel, _s in rebuilt.closures if (j, i) in pairs]
    assert len(same) >= 0.8 * len(rebuilt.closures)
    for a, b in same:  # a kept submap moves a closure's measurement by about submap_keep
        assert math.hypot(a[0] - b[0], a[1] - b[1]) < 0.02
        assert abs(se2.wrap(a[2] - b[2])) < 0.005
    for closer in (kept, rebuilt):
        closer.optimize()
    err = [np.hypot(*(c.graph.poses()[:, :2] - truth[:, :2]).T) for c in (kept, rebuilt)]
    assert err[0][-1] < 0.1 and err[0].max() < err[1].max() + 0.05
