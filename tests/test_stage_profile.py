"""The stage profile times the serial pipeline without changing what it computes."""

import math

import numpy as np
from test_pipeline import N_SCANS, _path, _scan

from mrmap.mapping.config import MappingConfig
from mrmap.mapping.cycles import cycle_count, cycles_per_second
from mrmap.mapping.grid import TileStore
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.pipeline import SerialMapper
from mrmap.mapping.stage_profile import profile_serial

STAGES = ("position_update_us", "optimize_level_2_us", "optimize_level_1_us",
          "optimize_level_0_us", "optimize_python_us", "gate_us", "register_us",
          "python_around_us")


def _items():
    rng = np.random.default_rng(0)
    path = _path((1.0, 1.0), (5.0, 1.2), N_SCANS, 0.0)
    return tuple(path[0]), [("r0", _scan(p, 0.025 * k, rng), tuple(p)) for k, p in
                            enumerate(path)]


def test_the_profile_sums_its_stages_and_leaves_the_trajectory_alone():
    start, items = _items()
    cfg = MappingConfig()
    plain = SerialMapper(TileStore(), {"r0": start}, MatcherKind.HECTOR, True, cfg)
    for rid, scan, odom in items:
        plain.process(rid, scan, odom)
    args = {"store": TileStore(), "initial_poses": {"r0": start},
            "matcher": MatcherKind.HECTOR, "use_odometry": True, "config": cfg}
    profile = profile_serial(args, items)
    assert profile["scans"] == N_SCANS and profile["optimize_calls"] == N_SCANS - 1
    assert profile["registrations"] == plain.counters["r0"].registered
    assert all(profile[s] >= 0.0 for s in STAGES)
    assert profile["optimize_level_0_us"] > 0.0 and profile["register_us"] > 0.0
    # the stages account for the scan's time (each rounded to 0.01 us)
    assert math.isclose(sum(profile[s] for s in STAGES), profile["total_us"], abs_tol=0.1) \
        or profile["python_around_us"] == 0.0
    steps = profile["gauss_newton_steps_per_scan"]
    assert set(steps) == {"level_2", "level_1", "level_0"} and steps["level_0"] > 0.0


def test_the_profiled_mapper_computes_the_same_trajectory():
    from mrmap.mapping.stage_profile import ProfiledTracker, StageTotals

    start, items = _items()
    cfg = MappingConfig()
    plain = SerialMapper(TileStore(), {"r0": start}, MatcherKind.HECTOR, True, cfg)
    timed = SerialMapper(TileStore(), {"r0": start}, MatcherKind.HECTOR, True, cfg,
                         tracker_class=ProfiledTracker)
    timed.tracker("r0").totals = StageTotals()
    for rid, scan, odom in items:
        plain.process(rid, scan, odom)
        timed.process(rid, scan, odom)
    assert np.array_equal(plain.trajectory("r0")[1], timed.trajectory("r0")[1])


def test_the_cycle_counter_runs_forward():
    a = cycle_count()
    assert cycle_count() >= a
    assert cycles_per_second(0.005) > 1e6  # any x86-64 counter runs at MHz-GHz rates
