"""Lidar ranges against analytic distances, and the numba caster against pymunk's query."""

import math

import numpy as np
import pymunk
import pytest

from mrmap.sim2d.config import LidarConfig
from mrmap.sim2d.lidar import Lidar
from mrmap.sim2d.raycast import SegmentGrid, cast_rays
from mrmap.sim2d.raycast_ref import pymunk_cast
from mrmap.sim2d.simulation import Simulation, build_space
from mrmap.sim2d.world import RobotSpec, load_world, parse_world

NO_ROUTE = np.zeros((0, 2))


def _box_distance(x, y, angles):
    """Analytic range in the bundled box world: inner wall faces x = 0.1, 5.9, y = 0.1, 3.9
    (0.2 m walls on the 6 x 4 m outline) and the pillar [4.0, 4.6] x [1.0, 1.6]."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (5.9 - x) / c, np.where(c < 0, (0.1 - x) / c, np.inf))
        ty = np.where(s > 0, (3.9 - y) / s, np.where(s < 0, (0.1 - y) / s, np.inf))
        # ray against the pillar box (slab method)
        t1x, t2x = (4.0 - x) / c, (4.6 - x) / c
        t1y, t2y = (1.0 - y) / s, (1.6 - y) / s
    tmin = np.maximum(np.minimum(t1x, t2x), np.minimum(t1y, t2y))
    tmax = np.minimum(np.maximum(t1x, t2x), np.maximum(t1y, t2y))
    pillar = np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
    return np.minimum(np.minimum(tx, ty), pillar)


@pytest.mark.parametrize("pose", [(1.5, 2.0, 0.0), (3.0, 0.9, 1.2), (5.0, 3.0, -2.5)])
def test_box_world_ranges_match_analytic_within_4_sigma(pose):
    world = load_world("box")
    sim = Simulation(world, [RobotSpec("r0", pose, NO_ROUTE)], seed=1)
    frame = next(iter(sim.run(0.1)))
    scan = frame.scan
    x, y, th = frame.true_pose
    expected = _box_distance(x, y, th + scan.angles)
    sigma = LidarConfig().noise_sigma
    assert np.all(np.abs(scan.ranges - expected) < 4 * sigma)
    assert scan.ranges.dtype == np.float32 and len(scan.ranges) == 541
    # the noise is really there (not zero), and about the configured size
    assert 0.5 * sigma < np.std(scan.ranges - expected) < 1.5 * sigma


def test_no_hit_beams_report_range_max():
    world = parse_world("bounds -1 -1 40 40\nthickness 0\nwall 2 -1 2 1\n", "one_wall.world")
    lidar = Lidar(LidarConfig(), np.random.default_rng(0))
    grid = SegmentGrid.build(world.segments)
    scan = lidar.scan(0.0, (0.0, 0.0, 0.0), grid, np.zeros((0, 4)), np.zeros(0, int), -1)
    ahead = np.abs(scan.angles) < math.atan2(1.0, 2.0) - 1e-3
    assert np.all(np.abs(scan.ranges[ahead] - 2.0 / np.cos(scan.angles[ahead])) < 0.03)
    assert np.all(scan.ranges[~ahead & (np.abs(scan.angles) > 0.5)] == np.float32(30.0))


def test_other_robots_are_seen_and_own_body_is_not():
    world = load_world("box")
    specs = [RobotSpec("r0", (1.0, 2.0, 0.0), NO_ROUTE), RobotSpec("r1", (3.0, 2.0, 0.0),
                                                                    NO_ROUTE)]
    sim = Simulation(world, specs, seed=0)
    frames = {f.robot_id: f for f in sim.run(0.05)}
    r0, r1 = frames["r0"].scan, frames["r1"].scan
    front = np.argmin(np.abs(r0.angles))
    # r1's rear face is at 3.0 - 0.254: r0 sees it ahead
    assert abs(r0.ranges[front] - (2.0 - 0.254)) < 0.03
    behind = np.argmin(np.abs(r1.angles))  # r1 looks to +x: the wall, not its own body
    assert abs(r1.ranges[behind] - 2.9) < 0.03


def _free_point(space, rng, lo, hi):
    while True:
        p = rng.uniform(lo, hi)
        if space.point_query_nearest(tuple(p), 0.0, pymunk.ShapeFilter()) is None:
            return p


@pytest.mark.parametrize("world_name", ["office_maze", "floorplan"])
def test_numba_caster_equals_pymunk_reference(world_name, request):
    path = request.path.parent / "data" / "floorplan.yaml"
    world = load_world(path if world_name == "floorplan" else world_name)
    sim = Simulation(world, world.default_robots(4, seed=0), seed=0)
    for _ in range(240):  # let the robots move off their starts (and rotate)
        sim.step()
    sim.space.reindex_static()
    robots = sim.robots
    outlines, owners = sim.robot_outlines()
    rng = np.random.default_rng(2)
    lo, hi = np.array(world.bounds[:2]), np.array(world.bounds[2:])
    worst, hits = 0.0, 0
    for trial in range(40):
        if trial % 2:  # from a robot: its own body excluded, the others seen
            k = trial % len(robots)
            origin, owner, group = robots[k].pose[:2], k, k + 1
        else:
            origin, owner, group = _free_point(sim.space, rng, lo, hi), -1, 0
        angles = rng.uniform(-np.pi, np.pi, 100)
        ours = cast_rays(sim.grid, origin, angles, 30.0, outlines, owners, owner)
        ref = pymunk_cast(sim.space, origin, angles, 30.0, group)
        assert np.array_equal(np.isfinite(ours), np.isfinite(ref))
        both = np.isfinite(ref)
        hits += int(both.sum())
        if both.any():
            worst = max(worst, float(np.abs(ours[both] - ref[both]).max()))
    assert hits > 1000
    assert worst < 1e-6


def test_caster_works_from_outside_the_grid_and_with_no_segments():
    grid = SegmentGrid.build(np.array([[0.0, 0.0, 0.0, 1.0]]))
    d = cast_rays(grid, (-5.0, 0.5), np.array([0.0, np.pi]), 30.0)
    assert abs(d[0] - 5.0) < 1e-12 and np.isinf(d[1])
    empty = SegmentGrid.build(np.zeros((0, 4)))
    assert np.isinf(cast_rays(empty, (0.0, 0.0), np.zeros(3), 30.0)).all()


def test_space_has_the_world_geometry():
    world = load_world("box")
    space = build_space(world)
    assert len(space.shapes) == len(world.solids) + len(world.thin)


def test_the_casts_do_not_depend_on_the_bucket_size():
    """The same ranges bit for bit with any bucket size (SimConfig.raycast_cell may be
    tuned for speed alone): office_maze from 200 poses along a robot's route, and box."""
    from mrmap.robot_agent.sources import SimSource

    for world_name, robot in (("office_maze", "r3"), ("box", "r0")):
        world = load_world(world_name)
        source = SimSource(world_name, robot, 12 if world_name == "office_maze" else 1, 0,
                           0.0, True)
        poses = [source.next_frame().true_pose for _ in range(200)]
        angles = np.linspace(-2.35, 2.35, 541)
        grids = [SegmentGrid.build(world.segments, cell) for cell in (0.25, 0.5, 1.0, 2.0)]
        for pose in poses[::4]:
            ranges = [cast_rays(g, pose[:2], angles + pose[2], 30.0) for g in grids]
            for other in ranges[1:]:
                np.testing.assert_array_equal(other, ranges[0])
