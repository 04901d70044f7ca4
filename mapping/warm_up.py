"""Compile (or load from numba's cache) the mapping kernels before a process's first real
scan, so that scan is not delayed by it: the center's RegisterScan, an agent's matcher and
RegisterScan, a replay's pipeline, all through `warm_kernels`.

Both forms of a scan's ranges are run: read-only arrays (decoded from the wire or a log) are
a type of their own to numba, and a sim body's scans are writable; warming one form only left
the first real scan of the other to pay a compile or a cache load (~15-30 ms, twice: first
registration, first match). Kernels depend on dtypes, not sizes, so any scan will do.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Scan

from .config import MappingConfig
from .grid import TileStore
from .matching import MatcherKind
from .register import register_scan, register_scans
from .tracking import RobotTracker


def stand_in_scan(beams: int = 541) -> Scan:
    """A 270 deg scan of a 4 m circle [m]: enough to run every kernel once when no real scan
    is there yet."""
    return Scan(0.0, -0.75 * np.pi, 1.5 * np.pi / (beams - 1), 0.1, 30.0,
                np.full(beams, 4.0, dtype=np.float32))


def writable(scan: Scan) -> Scan:
    """The scan with a writable copy of its ranges (same dtype)."""
    return replace(scan, ranges=np.array(scan.ranges))


def warm_kernels(config: MappingConfig, scan: Scan, matcher: MatcherKind | None = None,
                 use_odometry: bool = True, *, single: bool = True, batch: bool = True) -> None:
    """RegisterScan (single: one scan, what an agent's replica calls; batch: a batch, what the
    center's writer calls) on scratch maps, and with a matcher the tracker's PositionUpdate +
    Optimization, for both forms of the scan's ranges. A process warms only what it calls:
    each form is a kernel of its own, compiled or loaded in seconds.

    The tracker runs first, on the empty map (its kernels' types do not depend on what the
    map holds), then again on the registered scan: on a cold demo the center compiles
    RegisterScan meanwhile (its batch kernel compiles the single-scan one), so by the time
    the agents' warm-up reaches RegisterScan it is loaded from the cache, not compiled twice
    at once on two cores."""
    g = config.grid
    for variant in (decode(encode(scan), expected_type=Scan), writable(scan)):
        store = TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))
        if matcher is not None:
            _track_twice(store, variant, matcher, use_odometry, config)
        if single or matcher is not None:
            register_scan(store, (0.0, 0.0, 0.0), variant, config.register)
        if batch:
            register_scans(store, [(0.0, 0.0, 0.0)] * 2, [variant] * 2, config.register)
        if matcher is not None:
            _track_twice(store, variant, matcher, use_odometry, config)


def warm_tracker(config: MappingConfig, scan: Scan, matcher: MatcherKind,
                 use_odometry: bool = True) -> None:
    """The tracker's PositionUpdate + Optimization only (no RegisterScan), for both forms of
    the scan's ranges, on empty maps (its kernels' types do not depend on what the map
    holds): what a process compiles while another compiles RegisterScan."""
    g = config.grid
    for variant in (decode(encode(scan), expected_type=Scan), writable(scan)):
        store = TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))
        _track_twice(store, variant, matcher, use_odometry, config)


def _track_twice(store: TileStore, scan: Scan, matcher: MatcherKind, use_odometry: bool,
                 config: MappingConfig) -> None:
    """A fresh tracker's first scan (not matched) and second (matched) against `store`."""
    tracker = RobotTracker((0.0, 0.0, 0.0), matcher, use_odometry, config.hector,
                           config.gmapping, config.gating)
    for odom in ((0.0, 0.0, 0.0), (0.01, 0.0, 0.0)):
        tracker.step(store, scan, odom)


def warm_loop_closure(config=None) -> None:
    """The loop-closure search's kernels (mapping.correlative: likelihood grid, branch and
    bound with its ambiguity search, refinement; a scan's endpoints in both forms; SE(2) on
    poses and arrays) on a stand-in scan matched against itself,
    so a center's first closures are not held up by compiling them (tens of seconds cold).
    config: the mapping.loop_closure.LoopClosureConfig the search will use (None: defaults);
    its submap pyramid depth is part of the kernels' signature."""
    from mrmap.protocol import se2

    from .correlative import build_likelihood_grid, match_correlative
    from .loop_closure import LoopClosureConfig, submap_depth
    from .scan_points import scan_endpoints

    scan = stand_in_scan(181)
    for variant in (decode(encode(scan), expected_type=Scan), writable(scan)):
        points = scan_endpoints(variant)
    poses = np.zeros((2, 3))
    se2.transform_points((0.1, 0.2, 0.3), points)
    se2.between(poses, se2.compose(poses, se2.inverse(poses)))
    se2.between((0.0, 0.0, 0.0), se2.compose((0.1, 0.0, 0.0), se2.inverse((0.0, 0.1, 0.2))))
    c = config or LoopClosureConfig()
    grid = build_likelihood_grid(points, c.resolution, c.sigma, 4.0 * c.sigma + c.resolution,
                                 submap_depth(c))
    for ratio in (0.0, 0.9):
        match_correlative(grid, points, (0.05, -0.05, 0.02), 0.5, 0.1, 0.3, 0.2, 0.1,
                          ambiguity_ratio=ratio)
