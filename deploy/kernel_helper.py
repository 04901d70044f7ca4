"""The third compiling process of a cold `mrmap demo`: while the center compiles RegisterScan
and the demo's own process the agents' matcher, this one compiles the simulated robots'
kernels into numba's on-disk cache (the lidar caster, the route planner, whose memo it fills,
and the replica's view kernel); the agents then load them. Without it the demo's process compiled
them after the matcher, alone, while the center's core sat idle.

    python -m mrmap.deploy.kernel_helper '{"world": ..., "robots": ..., "seed": ...,
                                           "duration": ..., "fleet_bodies": ...}'

Exit 0 once every kernel is in the cache; any failure is one line on stderr and exit 1 (the
demo then compiles them itself).
"""

from __future__ import annotations

import json
import subprocess
import sys

from mrmap.deploy.demo_options import DemoOptions


def helper_argv(opts: DemoOptions, fleet_bodies: bool) -> list[str]:
    """The command line of a helper for this demo's simulated robots."""
    spec = {"world": opts.world, "robots": opts.robots, "seed": opts.seed,
            "duration": opts.duration, "fleet_bodies": bool(fleet_bodies)}
    return [sys.executable, "-m", "mrmap.deploy.kernel_helper", json.dumps(spec)]


def start_helper(opts: DemoOptions, fleet_bodies: bool) -> subprocess.Popen:
    """The helper as a child process (its stderr kept for a failure's line)."""
    return subprocess.Popen(helper_argv(opts, fleet_bodies), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def warm_sim_kernels(opts: DemoOptions, fleet_bodies: bool, whole_replica: bool = True) -> None:
    """In this process: robot r0's simulated source (caster; routes planned and memoized) and
    the replica's paths on its first scan, as an agent of this demo runs them.
    whole_replica=False (the helper): only the replica's view kernel, not its registration
    and tile installs, which call RegisterScan: the center compiles that meanwhile, and a
    helper getting there first would compile it a second time at once."""
    from mrmap.deploy.demo_config import mapping_config
    from mrmap.robot_agent.agent import _warm_replica
    from mrmap.robot_agent.config import AgentConfig
    from mrmap.robot_agent.sources import SimSource

    source = SimSource(opts.world, "r0", opts.robots, opts.seed, opts.duration, fast=True,
                       fleet_bodies=fleet_bodies)
    agent = AgentConfig(robot_id="r0", world=opts.world, fleet_size=opts.robots,
                        seed=opts.seed, mapping=mapping_config(opts))
    if whole_replica:
        _warm_replica(agent, source.peek_scan())
    else:
        warm_view(agent, source.peek_scan())


def warm_view(agent, scan) -> None:
    """The replica's view kernel (robot_agent.replica.view_tiles) on an empty replica."""
    from mrmap.mapping.grid import TileStore
    from mrmap.protocol.geometry import TileGeometry
    from mrmap.robot_agent.replica import MapReplica

    g = agent.mapping.grid
    MapReplica(TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))).look_at(
        (0.0, 0.0, 0.0), scan)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        spec = json.loads(argv[0])
        opts = DemoOptions(world=spec["world"], robots=int(spec["robots"]),
                           seed=int(spec["seed"]), duration=float(spec["duration"]))
        warm_sim_kernels(opts, bool(spec["fleet_bodies"]), whole_replica=False)
    except Exception as e:  # noqa: BLE001 - the demo compiles them itself after this line
        print(f"mrmap kernel_helper: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
