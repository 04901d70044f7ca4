"""Compile numba's kernels once, in the demo's own process, before the center and the agents
start: they then load them from numba's on-disk cache instead of compiling the same kernels
in every process at once (a fresh clone's first `mrmap demo`: four processes compiling on
two cores printed nothing for 43 s). The route memo (sim2d.routecache) is filled on the way.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from mrmap.deploy.demo_options import DemoOptions

FIRST_RUN_NOTE = ("compiling kernels, first run only (a minute or more on 2 cores; later runs "
                  "load them in seconds)")


def prepare_kernels(opts: DemoOptions, mapping, say: Callable[[str], None],
                    fleet_bodies: bool = True) -> float:
    """Compile (or load) the kernels the center and an agent of this demo run: RegisterScan's
    batch kernel, the matcher's, the replica's paths and the lidar caster; `say` gets one
    line before and one after. fleet_bodies: as the agents will simulate (the whole fleet's
    routes are then planned and memoized here). Returns the seconds it took."""
    from mrmap.center.config import CenterConfig
    from mrmap.center.server import warm_up as warm_center
    from mrmap.mapping.matching import MatcherKind
    from mrmap.robot_agent.agent import warm_up as warm_agent
    from mrmap.robot_agent.config import AgentConfig
    from mrmap.robot_agent.sources import SimSource

    say(f"[demo] {FIRST_RUN_NOTE}")
    t0 = time.monotonic()
    warm_center(CenterConfig(grid=mapping.grid, register=mapping.register))
    source = SimSource(opts.world, "r0", opts.robots, opts.seed, opts.duration, fast=True,
                       fleet_bodies=fleet_bodies)
    agent = AgentConfig(robot_id="r0", world=opts.world, fleet_size=opts.robots,
                        seed=opts.seed, matcher=MatcherKind(opts.matcher),
                        use_odometry=opts.use_odometry, mapping=mapping)
    warm_agent(agent, source.peek_scan())
    took = time.monotonic() - t0
    say(f"[demo] kernels ready in {took:.0f} s")
    return took
