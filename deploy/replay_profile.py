"""The stage profile of a serial replay (mapping.stage_profile on a log's scans): what
`bench.logs` reports beside each log's accuracy and speed."""

from __future__ import annotations

from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.stage_profile import profile_serial

from .replay import (
    ReplayOptions,
    initial_poses_for,
    interleaved_order,
    load_span,
    replay_config,
    store_for,
    warm_up,
)


def profile_serial_replay(opts: ReplayOptions) -> dict:
    """Every replayed scan of opts.log through a stage-timed SerialMapper (after the usual
    warm-up); {stage: us per scan, ...} as mapping.stage_profile.profile_serial returns."""
    config = replay_config(opts)
    span = load_span(opts)
    initial, _ = initial_poses_for(span, opts, config)
    warm_up(span, config, opts.matcher, opts.use_odometry)
    odom = [tuple(row) for row in span.log.scan_odom.tolist()]
    items = [(rid, span.log.scans[k], odom[k]) for rid, k in interleaved_order(span)]
    return profile_serial({"store": store_for(config.grid), "initial_poses": initial,
                           "matcher": MatcherKind(opts.matcher),
                           "use_odometry": opts.use_odometry, "config": config}, items)
