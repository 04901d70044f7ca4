"""The paper's §6.4 table: scans optimized and registered per robot in 100 s, for 1, 2, 3,
6 and 12 robots, three ways, all paced to real time (40 Hz scans) on this machine:

* distributed: `mrmap center` + one `mrmap agent` process per robot (shared map; each agent
  simulates its own body only, as a robot runs only its own sensors);
* serial: one process, one shared map, every robot's scans in turn (mapping.SerialMapper);
* independent: N single-robot mapper processes, each with its own map (as the paper's
  three separate gMapping nodes).

A scan a mapper is more than one scan period late for is dropped, as a real driver's would
be, so the figures say how many of the 4,000 scans per robot per 100 s each arrangement
keeps up with. Counts are scaled to 100 s when --duration is shorter.

    python3 -m bench.scaling [--duration 100] [--robots 1,2,3,6,12] [--modes ...]

Prints a table on stderr and one JSON line last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

SCAN_PERIOD_S = 1.0 / 40.0
MODES = ("distributed", "serial", "independent")


def paced_mapping(world_name: str, fleet_size: int, robot_ids: list[str], seed: int,
                  duration_s: float, drop_late_s: float = SCAN_PERIOD_S) -> dict:
    """One process: a Simulation of `robot_ids` (specs of the world's fleet of fleet_size)
    mapped on one map by a SerialMapper, paced to real time, late scans dropped.
    Returns {robot_id: {captured, optimized, registered, dropped}}."""
    from deploy.demo_options import DemoOptions
    from deploy.serial import mapping_config, store_for
    from mapping.matching import MatcherKind
    from mapping.pipeline import SerialMapper
    from sim2d.simulation import Simulation
    from sim2d.world import load_world

    config = mapping_config(DemoOptions())
    world = load_world(world_name)
    specs = [s for s in world.default_robots(fleet_size, seed) if s.robot_id in robot_ids]
    sim = Simulation(world, specs, seed=seed)
    mapper = SerialMapper(store_for(config.grid), {s.robot_id: tuple(s.start_pose)
                                                   for s in specs},
                          MatcherKind.HECTOR, True, config)
    dropped = {s.robot_id: 0 for s in specs}
    wall0 = time.monotonic()
    while sim.time < duration_s:
        frames = sim.step()
        ahead = sim.time - (time.monotonic() - wall0)
        if ahead > 0:
            time.sleep(ahead)
        for f in frames:
            if (time.monotonic() - wall0) - f.stamp > drop_late_s:
                dropped[f.robot_id] += 1
                continue
            mapper.process(f.robot_id, f.scan, f.odom_pose)
    return {rid: {**c.as_dict(), "dropped": dropped[rid]} for rid, c in mapper.counters.items()}


def _per_robot(counters: dict, duration_s: float) -> dict:
    scale = 100.0 / duration_s
    n = max(1, len(counters))
    return {k: round(sum(c.get(k, 0) for c in counters.values()) * scale / n, 1)
            for k in ("optimized", "registered", "dropped")}


def run_distributed(n: int, duration_s: float, seed: int) -> dict:
    from deploy.demo_options import DemoOptions
    from deploy.distributed import run_distributed_demo

    out = Path(tempfile.mkdtemp(prefix=f"mrmap_scaling_{n}_"))
    opts = DemoOptions(robots=n, duration=duration_s, seed=seed, out=out, progress=False)
    report = run_distributed_demo(opts, agent_extra=("--drop-late", str(SCAN_PERIOD_S)),
                                  fleet_bodies=False)
    return {rid: {"optimized": r.get("optimized", 0), "registered": r.get("registered", 0),
                  "dropped": r.get("dropped", 0)} for rid, r in report["robots"].items()}


def run_independent(n: int, duration_s: float, seed: int) -> dict:
    from deploy.distributed import ChildProcesses

    logs = Path(tempfile.mkdtemp(prefix=f"mrmap_independent_{n}_"))
    children = ChildProcesses(logs)
    try:
        for k in range(n):
            children.start(f"mapper_r{k}", [sys.executable, "-m", "bench.scaling", "--single",
                                            f"r{k}", "--fleet-size", str(n), "--duration",
                                            str(duration_s), "--seed", str(seed)])
        counters = {}
        for k in range(n):
            proc = children.procs[f"mapper_r{k}"]
            proc.wait(duration_s * 3 + 300)
            counters.update(json.loads(children.log_tail(f"mapper_r{k}", 1)))
        return counters
    finally:
        children.stop_all()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=100.0, help="seconds per run")
    p.add_argument("--robots", default="1,2,3,6,12")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--single", default=None, help=argparse.SUPPRESS)
    p.add_argument("--fleet-size", type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.single:
        print(json.dumps(paced_mapping("office_maze", args.fleet_size, [args.single],
                                       args.seed, args.duration)))
        return 0
    counts = [int(v) for v in args.robots.split(",")]
    modes = [m for m in args.modes.split(",") if m]
    rows = []
    for n in counts:
        row = {"robots": n}
        for mode in modes:
            if mode == "distributed":
                c = run_distributed(n, args.duration, args.seed)
            elif mode == "serial":
                c = paced_mapping("office_maze", n, [f"r{k}" for k in range(n)], args.seed,
                                  args.duration)
            else:
                c = run_independent(n, args.duration, args.seed)
            row[mode] = _per_robot(c, args.duration)
            print(f"{n:3d} robots  {mode:12s} per robot per 100 s: optimized "
                  f"{row[mode]['optimized']:7.1f}  registered {row[mode]['registered']:6.1f}"
                  f"  dropped {row[mode]['dropped']:7.1f}", file=sys.stderr, flush=True)
        rows.append(row)
    print(json.dumps({"duration_s": args.duration, "scans_available_per_robot_per_100s": 4000,
                      "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
