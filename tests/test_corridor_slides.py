"""Hector along office_maze's corridors, 12 robots on one map (the serial pipeline): with
good wheel odometry, coarse levels used to throw a scan 0.4-1.1 m along a corridor, and the
gate registered it there (ghost walls); the slide check keeps those scans in place."""

import dataclasses
import math

import pytest

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.serial import mapping_config, sim_config, store_for
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.pipeline import SerialMapper
from mrmap.sim2d.simulation import Simulation
from mrmap.sim2d.world import load_world

pytestmark = pytest.mark.integration  # a long run: 12 robots x 25 s through the pipeline

DURATION_S = 25.0  # r7 and r8 pass the spots in the first 25 s


def _scans_thrown(slide_check_distance: float) -> int:
    """Scans of the 12-robot run whose estimate is > 0.2 m from the truth."""
    opts = DemoOptions(robots=12, duration=DURATION_S, seed=0, fast=True)
    config = mapping_config(opts)
    config = dataclasses.replace(config, hector=dataclasses.replace(
        config.hector, slide_check_distance=slide_check_distance))
    world = load_world(opts.world)
    robots = world.default_robots(opts.robots, seed=opts.seed)
    sim = Simulation(world, robots, seed=opts.seed, config=sim_config(opts))
    mapper = SerialMapper(store_for(config.grid), {r.robot_id: tuple(r.start_pose)
                                                   for r in robots},
                          MatcherKind.HECTOR, True, config)
    thrown = 0
    while sim.time < DURATION_S:
        for f in sim.step():
            pose = mapper.process(f.robot_id, f.scan, f.odom_pose).pose
            thrown += math.hypot(pose[0] - f.true_pose[0], pose[1] - f.true_pose[1]) > 0.2
    return thrown


@pytest.mark.parametrize("slide_check_distance, at_most, at_least", [
    (0.15, 3, 0),  # the default: measured 0 of 12,000
    (0.0, None, 10),  # off: measured 33 (so this run does provoke slides)
])
def test_the_slide_check_keeps_corridor_scans_in_place(slide_check_distance, at_most,
                                                       at_least):
    thrown = _scans_thrown(slide_check_distance)
    assert thrown >= at_least
    if at_most is not None:
        assert thrown <= at_most
