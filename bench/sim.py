"""Simulator speed: real-time factor for 1, 3 and 12 robots in office_maze at the default
lidar (541 beams, 40 Hz), on one core (1 robot: what each agent simulates, its own body);
the ray caster's cost per ray against pymunk's segment_query_first over the same geometry;
and the time to plan a 12-robot fleet's routes, cold and from the on-disk memo.

    python3 -m bench.sim [--duration 30]

Last line: one JSON object (real_time_factor_1/3/12 [sim s per wall s],
real_time_factor_cpu_1/3/12 [sim s per CPU s of this process: the figure that does not
depend on how busy the machine is], raycast_us_per_ray, pymunk_us_per_ray [CPU µs],
plan_12_cold_s, plan_12_memo_s [wall s]). Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def real_time_factor(world, n_robots: int, duration: float, seed: int = 0) -> dict:
    from mrmap.sim2d.simulation import Simulation

    sim = Simulation(world, world.default_robots(n_robots, seed), seed)
    for _ in range(10):  # JIT warm-up outside the timing
        sim.step()
    frames = 0
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    end = sim.time + duration
    while sim.time < end - 1e-9:
        frames += len(sim.step())
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    return {"robots": n_robots, "sim_seconds": duration, "wall_seconds": round(wall, 3),
            "cpu_seconds": round(cpu, 3), "real_time_factor": round(duration / wall, 2),
            "real_time_factor_cpu": round(duration / max(cpu, 1e-9), 2), "scans": frames}


def raycast_costs(world, n_rays: int = 50_000, n_pymunk: int = 5_000, seed: int = 0) -> dict:
    from mrmap.sim2d.raycast import cast_rays
    from mrmap.sim2d.raycast_ref import pymunk_cast
    from mrmap.sim2d.simulation import Simulation

    sim = Simulation(world, world.default_robots(12, seed), seed)
    for _ in range(200):
        sim.step()
    outlines, owners = sim.robot_outlines()
    rng = np.random.default_rng(seed)
    poses = [r.pose for r in sim.robots]
    beams = np.linspace(-0.75 * np.pi, 0.75 * np.pi, 541)
    cast_rays(sim.grid, poses[0][:2], beams, 30.0, outlines, owners, 0)
    # CPU time: the figure is the caster's cost, not how busy the machine is
    t0 = time.process_time()
    done = 0
    while done < n_rays:
        k = int(rng.integers(len(poses)))
        cast_rays(sim.grid, poses[k][:2], beams + poses[k][2], 30.0, outlines, owners, k)
        done += len(beams)
    ours = (time.process_time() - t0) / done * 1e6
    t0 = time.process_time()
    done = 0
    while done < n_pymunk:
        k = int(rng.integers(len(poses)))
        pymunk_cast(sim.space, poses[k][:2], beams + poses[k][2], 30.0, k + 1)
        done += len(beams)
    ref = (time.process_time() - t0) / done * 1e6
    return {"raycast_us_per_ray": round(ours, 3), "pymunk_us_per_ray": round(ref, 3),
            "static_segments": int(len(world.segments)), "speedup": round(ref / ours, 1)}


def route_planning(world_name: str, n: int = 12, seed: int = 0) -> dict:
    """Wall time [s] of World.default_robots(n): planned (into an empty memo folder) and
    then from the memo, each in a fresh World (nothing cached in memory)."""
    import os
    import tempfile

    from mrmap.sim2d.world import load_world

    previous = os.environ.get("MRMAP_CACHE_DIR")
    with tempfile.TemporaryDirectory(prefix="mrmap_routes_") as folder:
        os.environ["MRMAP_CACHE_DIR"] = folder
        try:
            times = []
            for _ in range(2):
                world = load_world(world_name)
                t0 = time.perf_counter()
                world.default_robots(n, seed)
                times.append(time.perf_counter() - t0)
        finally:
            if previous is None:
                os.environ.pop("MRMAP_CACHE_DIR", None)
            else:
                os.environ["MRMAP_CACHE_DIR"] = previous
    return {f"plan_{n}_cold_s": round(times[0], 3), f"plan_{n}_memo_s": round(times[1], 4)}


def main(argv=None) -> int:
    from mrmap.sim2d.world import load_world

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="office_maze")
    p.add_argument("--duration", type=float, default=30.0, help="sim seconds per run")
    args = p.parse_args(argv)
    world = load_world(args.world)
    figures = {"world": args.world}
    for n in (1, 3, 12):
        r = real_time_factor(world, n, args.duration)
        print(f"{n:2d} robots: {r['sim_seconds']} sim s in {r['wall_seconds']} s wall "
              f"-> {r['real_time_factor']}x real time ({r['real_time_factor_cpu']}x per CPU s)",
              file=sys.stderr)
        figures[f"real_time_factor_{n}"] = r["real_time_factor"]
        figures[f"real_time_factor_cpu_{n}"] = r["real_time_factor_cpu"]
    rc = raycast_costs(world)
    print(f"ray cast: numba {rc['raycast_us_per_ray']} us/ray vs pymunk "
          f"{rc['pymunk_us_per_ray']} us/ray ({rc['speedup']}x, {rc['static_segments']} "
          "static segments + 12 robots)", file=sys.stderr)
    figures.update(rc)
    figures.update(route_planning(args.world))
    print(f"routes of 12 robots: planned in {figures['plan_12_cold_s']} s, from the memo in "
          f"{figures['plan_12_memo_s']} s", file=sys.stderr)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
