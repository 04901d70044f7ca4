"""`mrmap demo --serial`: the paper's serial baseline end to end.

One sim2d Simulation drives all robots; every scan goes, in arrival order, through the one
SerialMapper (PositionUpdate -> Optimization -> RegisterScan on one shared map). Paced to
real time (sim2d's clock against the wall clock) unless --fast. Beside it, by default, two
reference maps of the same run with the same gate: from odometry alone (how much the
matcher helps) and from the true poses (the best this map and metric can give).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

from mrmap.mapping.config import GridConfig, MappingConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.pipeline import DeadReckoningMapper, GatedPoseMapper, SerialMapper
from mrmap.protocol.geometry import TileGeometry

from . import outputs
from .demo_config import mapping_config as demo_mapping_config
from .demo_options import DemoOptions

PROGRESS_PERIOD_S = 1.0  # wall seconds between progress lines
REFERENCE_KEYS = ("avg_grid_distance_m", "avg_grid_distance_cells",
                  "avg_grid_distance_map_to_truth_m", "avg_grid_distance_map_to_truth_cells",
                  "avg_grid_distance_all_truth_m", "coverage", "ate_rmse_m",
                  "ate_rmse_m_per_robot")


def mapping_config(opts: DemoOptions) -> MappingConfig:
    """The resolved mapping configuration of a demo run (deploy.demo_config, numba-free)."""
    return demo_mapping_config(opts)


def sim_config(opts: DemoOptions):
    """sim2d's configuration of a demo run (its defaults, the odometry noise overridden)."""
    from dataclasses import replace

    from mrmap.sim2d.config import OdometryNoiseConfig, SimConfig

    base = SimConfig()
    if opts.odom_alphas is None:
        return base
    return replace(base, odometry=OdometryNoiseConfig(*opts.odom_alphas))


def store_for(grid: GridConfig) -> TileStore:
    return TileStore(TileGeometry(resolution=grid.resolution, levels=grid.levels,
                                  tile_size=grid.tile_size))


def truth_on_lattice(world, resolution: float):
    """The world's ground-truth trinary with its origin snapped down onto the map lattice
    (anchored at world 0), so map and truth cells coincide exactly."""
    xmin, ymin = world.bounds[0], world.bounds[1]
    origin = (math.floor(xmin / resolution + 1e-9) * resolution,
              math.floor(ymin / resolution + 1e-9) * resolution)
    return world.truth_trinary(resolution, origin=origin)


class _Progress:
    """One line on stderr at most every PROGRESS_PERIOD_S wall seconds."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._next = time.monotonic()

    def maybe(self, text_fn) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now >= self._next:
            self._next = now + PROGRESS_PERIOD_S
            print(text_fn(), file=sys.stderr, flush=True)


def run_serial(opts: DemoOptions) -> dict:
    """Simulate, map serially, write every output file into opts.out; returns the report."""
    from mrmap.sim2d.clock import Pacing, SimClock
    from mrmap.sim2d.simulation import Simulation
    from mrmap.sim2d.world import load_world

    config = mapping_config(opts)
    world = load_world(opts.world)
    robots = world.default_robots(opts.robots, seed=opts.seed)
    initial = {r.robot_id: tuple(r.start_pose) for r in robots}
    sim = Simulation(world, robots, seed=opts.seed, config=sim_config(opts))

    store = store_for(config.grid)
    if opts.unknown_start:
        from mrmap.mapping.loop_closure import LoopClosureConfig

        from .unknown_start import check_unknown, joining_mapper

        mapper = joining_mapper(store, initial, check_unknown(initial, opts.unknown_start),
                                opts.matcher, opts.use_odometry, config,
                                LoopClosureConfig() if opts.loop_closure else None)
    elif opts.loop_closure:
        from mrmap.mapping.loop_pipeline import LoopClosingMapper

        mapper = LoopClosingMapper(store, initial, MatcherKind(opts.matcher),
                                   opts.use_odometry, config)
    else:
        mapper = SerialMapper(store, initial, MatcherKind(opts.matcher), opts.use_odometry,
                              config)
    references = {}
    if opts.odometry_baseline:
        references = {"odometry_only": DeadReckoningMapper(store_for(config.grid), initial,
                                                           config),
                      "true_poses": GatedPoseMapper(store_for(config.grid), initial, config)}
    truth_stamps: dict[str, list[float]] = {rid: [] for rid in initial}
    truth_poses: dict[str, list[tuple]] = {rid: [] for rid in initial}

    progress = _Progress(opts.progress)
    clock = SimClock(Pacing.FAST if opts.fast else Pacing.REALTIME)
    wall0 = time.monotonic()
    sim0 = sim.time
    mapping_s = 0.0
    while sim.time - sim0 < opts.duration:
        frames = sim.step()
        t0 = time.perf_counter()
        for f in frames:
            mapper.process(f.robot_id, f.scan, f.odom_pose)
            if references:
                references["odometry_only"].process(f.robot_id, f.scan, f.odom_pose)
                references["true_poses"].process(f.robot_id, f.scan, f.true_pose)
            truth_stamps[f.robot_id].append(float(f.stamp))
            truth_poses[f.robot_id].append(tuple(float(v) for v in f.true_pose))
        mapping_s += time.perf_counter() - t0
        if frames:
            clock.wait(sim.time - sim0)
        progress.maybe(lambda: _progress_line(sim.time - sim0, opts.duration, mapper))
    wall_s = time.monotonic() - wall0
    if opts.loop_closure or opts.unknown_start:
        mapper.finish()  # last closures, whole-graph optimization, re-render at the final poses

    truths = {rid: (truth_stamps[rid], truth_poses[rid]) for rid in initial}
    trajectories = mapper.trajectories()
    report = write_outputs(opts.out, store, trajectories, truths, mapper.counters, config,
                           world, references)
    if opts.loop_closure or opts.unknown_start:
        from mrmap.protocol.tum import write_tum

        for rid, (stamps, poses) in mapper.online_trajectories().items():
            write_tum(opts.out / f"robot_{rid}.online.tum", stamps, poses)
        report["loop_closure"] = mapper.summary()
    if opts.unknown_start:
        report["joining"] = mapper.joining()
    captured = sum(c.captured for c in mapper.counters.values())
    report.update({
        "mode": "serial",
        "options": opts.as_dict(),
        "sim_config": asdict(sim.config),
        "sim_time_s": sim.time - sim0,
        "wall_time_s": wall_s,
        "mapping_time_s": mapping_s,
        "scans_per_s": captured / mapping_s if mapping_s > 0 else float("nan"),
    })
    outputs.write_report(opts.out, report)
    return report


def write_outputs(out: Path, store, trajectories, truths, counters, config, world,
                  references: dict | None = None) -> dict:
    """Map files, TUM files and the evaluated report (not yet written) of a finished run.

    references: name -> GatedPoseMapper built beside the run (the odometry-only map, the
    map from the true poses); each is scored into report[name] and saved as map_<name>.*."""
    outputs.write_map(out, store, trajectories, truths)
    for rid, (stamps, poses) in trajectories.items():
        ts, tp = truths.get(rid, (None, None))
        outputs.write_trajectories(out, rid, stamps, poses, tp, ts)
    truth_grid, truth_origin = truth_on_lattice(world, store.geometry.resolution)
    outputs.write_truth(out, truth_grid, truth_origin, store.geometry.resolution)
    report = outputs.evaluate_run(store, truth_grid, truth_origin, trajectories, truths,
                                  counters, config)
    for name, ref in (references or {}).items():
        b = outputs.evaluate_run(ref.store, truth_grid, truth_origin, ref.trajectories(),
                                 truths, ref.counters)
        report[name] = {k: b.get(k) for k in REFERENCE_KEYS}
        outputs.write_map(out, ref.store, ref.trajectories(), truths, name=f"map_{name}")
    return report


def _progress_line(t: float, duration: float, mapper: SerialMapper) -> str:
    regs = " ".join(f"{rid}:{c.registered}" for rid, c in mapper.counters.items())
    total = sum(c.registered for c in mapper.counters.values())
    return f"[serial] sim {t:6.1f}/{duration:.0f} s  registered {total} ({regs})"
