"""The on-disk memo of generated robot specs (sim2d.routecache): a hit returns exactly the
planned specs without planning, a smaller fleet is the memo's prefix, anything the plan
depends on changes the key, and a broken or disabled memo only costs the planning."""

import numpy as np
import pytest

from mrmap.sim2d import routes
from mrmap.sim2d.routecache import cache_dir, routes_key
from mrmap.sim2d.world import parse_world

ROOM = """
name memo_room
bounds -0.5 -0.5 12.5 8.5
thickness 0.2
wall 0 0 12 0 12 8 0 8 0 0
wall 6 0 6 5
start r0 1.5 1.5 0
route r0 3 3 4 6
"""


@pytest.fixture
def memo(tmp_path, monkeypatch):
    monkeypatch.setenv("MRMAP_CACHE_DIR", str(tmp_path / "memo"))
    return tmp_path / "memo"


def _same(a, b):
    assert [s.robot_id for s in a] == [s.robot_id for s in b]
    for x, y in zip(a, b, strict=True):
        assert x.start_pose == y.start_pose and np.array_equal(x.route, y.route)


def _no_planning(*_args):
    raise AssertionError("planned although the memo had the fleet")


def test_a_memo_hit_returns_the_planned_specs_without_planning(memo, monkeypatch):
    world = parse_world(ROOM)
    planned = world.default_robots(4, seed=2)
    assert len(list(memo.glob("routes-*.npz"))) == 1
    monkeypatch.setattr(routes, "_plan_robots", _no_planning)
    again = parse_world(ROOM)  # a fresh World: nothing cached in memory
    _same(again.default_robots(4, seed=2), planned)
    _same(again.default_robots(3, seed=2), planned[:3])  # robot k never depends on n
    assert again.default_robots(1, seed=2)[0] is again.robots[0]  # given: no memo needed


def test_a_bigger_fleet_or_another_seed_is_planned_and_kept(memo, monkeypatch):
    world = parse_world(ROOM)
    small = world.default_robots(2, seed=2)
    big = world.default_robots(4, seed=2)
    _same(big[:2], small)
    other = world.default_robots(4, seed=3)
    assert other[1].start_pose != big[1].start_pose
    monkeypatch.setattr(routes, "_plan_robots", _no_planning)
    _same(parse_world(ROOM).default_robots(4, seed=2), big)
    _same(parse_world(ROOM).default_robots(4, seed=3), other)


def test_the_key_follows_geometry_and_seed():
    world = parse_world(ROOM)
    assert routes_key(world, 0) == routes_key(parse_world(ROOM), 0)
    assert routes_key(world, 0) != routes_key(world, 1)
    moved = parse_world(ROOM.replace("wall 6 0 6 5", "wall 6 0 6 4"))
    assert routes_key(moved, 0) != routes_key(world, 0)


def test_a_broken_or_disabled_memo_only_costs_the_planning(memo, monkeypatch):
    world = parse_world(ROOM)
    planned = world.default_robots(3, seed=2)
    (path,) = memo.glob("routes-*.npz")
    path.write_bytes(b"not an npz")
    _same(parse_world(ROOM).default_robots(3, seed=2), planned)
    monkeypatch.setenv("MRMAP_CACHE_DIR", "off")
    assert cache_dir() is None
    _same(parse_world(ROOM).default_robots(3, seed=2), planned)
