"""Worlds: the vector format, map_server import, ground truth rasters, generated routes."""

import math
from pathlib import Path

import numpy as np
import pytest

from mrmap.protocol import mapserver
from mrmap.sim2d.errors import WorldError
from mrmap.sim2d.routes import plan_grid
from mrmap.sim2d.world import load_world, merge_rectangles, parse_world

DATA = Path(__file__).parent / "data"
FLOORPLAN = DATA / "floorplan.yaml"


def _draw_plan(rows=60, cols=80):
    """A tiny floor plan as a trinary grid (row 0 = lowest y): a room with an inner wall,
    a door, a pillar, unknown outside."""
    t = np.full((rows, cols), mapserver.UNKNOWN, dtype=np.int8)
    t[5:55, 5:75] = mapserver.FREE
    t[5:7, 5:75] = t[53:55, 5:75] = mapserver.OCCUPIED
    t[5:55, 5:7] = t[5:55, 73:75] = mapserver.OCCUPIED
    t[5:40, 40:42] = mapserver.OCCUPIED  # inner wall, open above row 40
    t[20:25, 20:26] = mapserver.OCCUPIED  # pillar
    return t


@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (-3.025, 1.5, 0.0)])
def test_mapserver_world_round_trip(tmp_path, origin):
    plan = _draw_plan()
    res = 0.05
    _, yaml_path = mapserver.save_map(tmp_path / "plan", plan, res, origin)
    world = load_world(yaml_path)
    occupied, org = world.truth_raster(res)
    assert org == pytest.approx(origin[:2])
    assert np.array_equal(occupied, plan == mapserver.OCCUPIED)
    trinary, _ = world.truth_trinary(res)
    assert np.array_equal(trinary, plan)
    # few shapes: merged rectangles, not one per pixel
    assert len(world.solids) < 0.05 * (plan == mapserver.OCCUPIED).sum()
    # and the export reloads to the same map
    _, yaml2 = world.save_truth(tmp_path / "again", res)
    assert np.array_equal(mapserver.load_map(yaml2).trinary, plan)


def test_bundled_floorplan_fixture_reproduces_its_image():
    m = mapserver.load_map(FLOORPLAN)
    world = load_world(FLOORPLAN)
    trinary, origin = world.truth_trinary(m.resolution)
    assert origin == pytest.approx(m.origin[:2])
    assert np.array_equal(trinary, m.trinary)


def test_truth_raster_at_other_resolutions_covers_the_walls():
    world = load_world("box")
    fine, _ = world.truth_raster(0.05)
    coarse, _ = world.truth_raster(0.2)
    # every fine occupied cell lies in an occupied coarse cell (overlap rule)
    r, c = np.nonzero(fine)
    assert coarse[r // 4, c // 4].all()
    tri, origin = world.truth_trinary(0.1)
    # the interior is free, outside the walls unknown
    assert tri[int((2.0 - origin[1]) / 0.1), int((3.0 - origin[0]) / 0.1)] == mapserver.FREE
    assert tri[0, 0] == mapserver.UNKNOWN


def test_merge_rectangles_covers_the_mask_exactly():
    rng = np.random.default_rng(0)
    mask = rng.random((40, 50)) < 0.3
    mask[10:30, 5:20] = True
    rects = merge_rectangles(mask)
    cover = np.zeros(mask.shape, dtype=int)
    for r0, r1, c0, c1 in rects:
        cover[r0:r1, c0:c1] += 1
    assert np.array_equal(cover, mask.astype(int))  # exact and disjoint


def test_vector_format_parses_and_reports_errors_with_line_numbers():
    w = parse_world("name t\nbounds 0 0 10 10\nthickness 0.2\nwall 0 0 10 0 10 10\n"
                    "box 1 1 2 2\nthickness 0\nsegment 5 5 6 6\nstart r0 3 3 90\n"
                    "route r0 4 4 5 4\n", "t.world")
    assert w.name == "t" and len(w.solids) == 3 and len(w.thin) == 1
    assert w.robots[0].start_pose == pytest.approx((3, 3, math.pi / 2))
    assert w.robots[0].route.tolist() == [[4, 4], [5, 4]]
    assert w.segments.shape == (13, 4)
    bad = {"wall 0 0 1\n": "t.world:1", "bounds 0 0 1 1\nbox 2 2 1 1\n": "t.world:2",
           "frobnicate 1\n": "unknown statement", "wall 0 0 a 1\n": "expected numbers",
           "bounds 0 0 5 5\nroute r0 1 1\n": "route without a start",
           "bounds 0 0 5 5\nstart r1 1 1 0\n": "r0..r0"}
    for text, needle in bad.items():
        with pytest.raises(WorldError, match=needle.replace(".", r"\.")):
            parse_world(text, "t.world")
    with pytest.raises(WorldError, match="no bundled world"):
        load_world("no_such_world")


def _route_cells(world, route, res):
    """Map pixels (row, col) touched by the route polyline, densely sampled."""
    pts = []
    for a, b in zip(route[:-1], route[1:], strict=True):
        n = int(np.hypot(*(b - a)) / (res / 4)) + 2
        pts.append(a + (b - a) * np.linspace(0, 1, n)[:, None])
    return np.concatenate(pts)


def test_generated_routes_on_a_mapserver_world_never_cross_an_occupied_cell():
    m = mapserver.load_map(FLOORPLAN)
    world = load_world(FLOORPLAN)
    occupied = m.trinary == mapserver.OCCUPIED
    rr, cc = np.nonzero(occupied)
    centres = np.stack([m.origin[0] + (cc + 0.5) * m.resolution,
                        m.origin[1] + (rr + 0.5) * m.resolution], axis=1)
    for spec in world.default_robots(4, seed=3):
        route = np.vstack([spec.start_pose[:2], spec.route])
        assert len(route) > 3
        pts = _route_cells(world, route, m.resolution)
        c = np.floor((pts[:, 0] - m.origin[0]) / m.resolution).astype(int)
        r = np.floor((pts[:, 1] - m.origin[1]) / m.resolution).astype(int)
        assert (m.trinary[r, c] == mapserver.FREE).all()
        # and keeps the robot's half-diagonal (0.36 m) clear of every occupied pixel
        d = np.sqrt(((pts[::8, None, :] - centres[None, :, :]) ** 2).sum(-1)).min()
        assert d > 0.36


def test_robot_k_does_not_depend_on_the_fleet_size():
    world = load_world(FLOORPLAN)
    two = world.default_robots(2, seed=5)
    five = world.default_robots(5, seed=5)
    for a, b in zip(two, five[:2], strict=True):
        assert a.robot_id == b.robot_id and a.start_pose == b.start_pose
        assert np.array_equal(a.route, b.route)
    assert [s.robot_id for s in five] == ["r0", "r1", "r2", "r3", "r4"]
    starts = np.array([s.start_pose[:2] for s in five])
    gaps = np.hypot(*(starts[:, None] - starts[None, :]).transpose(2, 0, 1))
    assert gaps[np.triu_indices(5, 1)].min() >= 1.2
    # a different seed gives different robots
    assert world.default_robots(1, seed=6)[0].start_pose != five[0].start_pose


def test_office_maze_gives_three_routes_and_generates_more():
    world = load_world("office_maze")
    assert len(world.robots) == 3
    assert world.bounds == pytest.approx((-0.5, -0.5, 40.5, 30.5))
    specs = world.default_robots(5, seed=0)
    assert [np.array_equal(a.route, b.route) for a, b in zip(specs[:3], world.robots,
                                                             strict=True)] == [True] * 3
    grid = plan_grid(world)
    for s in specs:  # every waypoint is in the robots' reachable free space
        for x, y in s.route:
            assert grid.component[grid.to_cell((x, y))]


@pytest.mark.parametrize("name", ["box", "office_maze"])
def test_bundled_routes_keep_clear_of_walls(name):
    from scipy.ndimage import distance_transform_edt

    world = load_world(name)
    res = 0.05
    occupied, origin = world.truth_raster(res)
    clearance = distance_transform_edt(~occupied) * res  # to the nearest wall cell centre
    for spec in world.robots:
        route = np.vstack([spec.start_pose[:2], spec.route])
        pts = _route_cells(world, route, 0.2)
        c = np.floor((pts[:, 0] - origin[0]) / res).astype(int)
        r = np.floor((pts[:, 1] - origin[1]) / res).astype(int)
        worst = clearance[r, c].min()
        assert worst > 0.4, f"{name} {spec.robot_id} passes {worst:.2f} m from a wall"


def test_plan_path_reaches_the_goal_through_free_space():
    from mrmap.sim2d.routes import plan_path

    world = load_world("office_maze")
    grid = plan_grid(world)
    path = plan_path(grid, (1.0, 14.0), (35.8, 27.1))  # west corridor -> north-east room
    assert len(path) >= 3 and tuple(path[-1]) == (35.8, 27.1)
    pts = np.vstack([(1.0, 14.0), path])
    dense = _route_cells(world, pts, 0.1)
    assert all(grid.ok[grid.to_cell(p)] for p in dense[:-1])
    assert len(plan_path(grid, (1.0, 14.0), (-50.0, -50.0))) == 0  # outside the world
