"""The fleet's start on an empty map: the tiles a robot's first scans will touch are known
before the scans come (the center's publishers, a driver's robot's view), and a start-up
view that was too wide is given up a few tiles at a time."""

import math
import time

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from mrmap.center.config import RobotEntry
from mrmap.center.first_tiles import FIRST_TILES_RADIUS_M, first_tiles
from mrmap.deploy.distributed import free_port, member_conf
from mrmap.mapping.grid import TileStore
from mrmap.protocol import keys
from mrmap.protocol.endpoints import zenoh_config_json
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Scan
from mrmap.robot_agent.replica import VIEW_MARGIN_TILES, VIEW_RANGE_M, MapReplica, view_tiles
from mrmap.robot_agent.tile_subscriptions import (
    LINGER_S,
    UNDECLARES_PER_FOLLOW,
    TileSubscriptions,
)

GEOMETRY = TileGeometry()


def _brute_force(x, y, radius, level):
    """The tiles of a level with a cell centre within radius - half a cell diagonal: all of
    them must be in tiles_within (their squares come that close)."""
    c = GEOMETRY.cell_size(level)
    i0, i1 = math.floor((x - radius) / c), math.floor((x + radius) / c)
    j0, j1 = math.floor((y - radius) / c), math.floor((y + radius) / c)
    out = set()
    for i in range(i0, i1 + 1, 4):
        for j in range(j0, j1 + 1, 4):
            cx, cy = (i + 0.5) * c, (j + 0.5) * c
            if math.hypot(cx - x, cy - y) <= radius - c:
                out.add((level, i // GEOMETRY.tile_size, j // GEOMETRY.tile_size))
    return out


@pytest.mark.parametrize("x, y", [(1.0, 14.0), (-7.3, 0.2), (0.0, 0.0), (19.5, -14.5)])
def test_tiles_within_holds_the_disc_and_nothing_far(x, y):
    tiles = set(GEOMETRY.tiles_within(x, y, 10.0))
    for lv in range(GEOMETRY.levels):
        assert _brute_force(x, y, 10.0, lv) <= tiles
        tx, ty = (int(v) for v in GEOMETRY.world_to_tile(lv, x, y))
        assert (lv, tx, ty) in tiles
    for lv, tx, ty in tiles:  # each square comes within the radius
        e = GEOMETRY.tile_extent(lv)
        dx = max(tx * e - x, 0.0, x - (tx + 1) * e)
        dy = max(ty * e - y, 0.0, y - (ty + 1) * e)
        assert math.hypot(dx, dy) <= 10.0 + 1e-9
    wider = set(GEOMETRY.tiles_within(x, y, 10.0, margin_tiles=1))
    assert tiles < wider
    assert all(any((lv, tx + i, ty + j) in tiles for i in (-1, 0, 1) for j in (-1, 0, 1))
               for lv, tx, ty in wider)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-50, 50), y=st.floats(-50, 50), theta=st.floats(-math.pi, math.pi),
       ranges=st.lists(st.floats(0.2, 30.0), min_size=8, max_size=64))
def test_a_first_scans_view_lies_within_the_start_up_disc(x, y, theta, ranges):
    """robot_agent.replica.look_around subscribes the disc before a driver's first scan:
    whatever that scan sees is then already subscribed."""
    n = len(ranges)
    scan = Scan(0.0, -math.pi, 2 * math.pi / n, 0.1, 30.0, np.array(ranges, np.float32))
    from mrmap.mapping.scan_points import scan_endpoints

    view = view_tiles(GEOMETRY, (x, y, theta), scan_endpoints(scan, VIEW_RANGE_M),
                      VIEW_MARGIN_TILES)
    disc = set(GEOMETRY.tiles_within(x, y, VIEW_RANGE_M, VIEW_MARGIN_TILES))
    assert view <= disc


def test_look_around_tells_the_subscriptions_the_disc():
    seen = []
    replica = MapReplica(TileStore(GEOMETRY), on_view=seen.append)
    replica.look_around((1.0, 14.0, 0.3))
    assert seen == [frozenset(GEOMETRY.tiles_within(1.0, 14.0, VIEW_RANGE_M,
                                                    VIEW_MARGIN_TILES))]
    replica.prepare()  # the view's tiles exist (empty) before the first scan
    assert set(replica.store.all_tiles()) >= set(seen[0])


def test_first_tiles_are_around_each_known_start_on_every_level():
    robots = (RobotEntry("r0", (1.0, 14.0, 0.0)), RobotEntry("r1", (37.0, 14.0, 3.1)),
              RobotEntry("u0", None))
    tiles = first_tiles(GEOMETRY, robots)
    assert len(tiles) == len(set(tiles)) and tiles == sorted(tiles)
    for x, y in ((1.0, 14.0), (37.0, 14.0)):
        assert set(GEOMETRY.tiles_within(x, y, FIRST_TILES_RADIUS_M)) <= set(tiles)
    assert {lv for lv, _, _ in tiles} == set(range(GEOMETRY.levels))
    assert first_tiles(GEOMETRY, (RobotEntry("u0", None),)) == []


@pytest.mark.integration
def test_the_centers_declared_tile_publishers_carry_the_tiles():
    """center.server._ZenohLink: a tile declared ahead is published through that publisher,
    and reaches a subscriber as one published on first use does."""
    from mrmap.center.server import _ZenohLink

    port = free_port()
    conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(zenoh.Config.from_json5(conf)) as center, \
            zenoh.open(zenoh.Config.from_json5(member_conf(port))) as agent:
        ahead, later = (0, 1, 2), (0, 5, 5)
        subs = {t: agent.declare_subscriber(keys.tile_key("st", *t),
                                            zenoh.handlers.FifoChannel(8))
                for t in (ahead, later)}
        link = _ZenohLink(center, "st")
        link.declare_tiles([ahead])
        for t, sub in subs.items():
            got = None
            for _ in range(50):  # the subscription's route takes a moment to reach the center
                link.publish_tile(t, b"tile %d" % t[1])
                got = _recv_within(sub, 0.1)
                if got is not None:
                    break
            assert got is not None and got.payload.to_bytes() == b"tile %d" % t[1]
        for sub in subs.values():
            sub.undeclare()


def _recv_within(sub, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = sub.handler.try_recv()
        if sample is not None:
            return sample
        time.sleep(0.005)
    return None


@pytest.mark.integration
def test_tiles_that_left_the_view_are_undeclared_a_few_per_follow():
    port = free_port()
    conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(zenoh.Config.from_json5(conf)), \
            zenoh.open(zenoh.Config.from_json5(member_conf(port))) as agent:
        subs = TileSubscriptions(agent, "st", 16, install_period_s=0.0)
        wide = frozenset((0, k, 0) for k in range(2 * UNDECLARES_PER_FOLLOW + 3))
        subs.follow(wide, now=0.0)  # the start-up disc: all subscribed (no queries)
        assert subs.tiles == len(wide)
        narrow = frozenset({(0, 0, 0)})
        subs.follow(narrow, now=1.0)  # the first scan's view: the rest linger
        assert subs.tiles == len(wide)
        calls = 0
        while subs.tiles > len(narrow):
            before = subs.counts()["undeclared"]
            subs.follow(narrow, now=1.0 + LINGER_S + calls)
            assert subs.counts()["undeclared"] - before <= UNDECLARES_PER_FOLLOW
            calls += 1
            assert calls < 10
        assert calls == 3 and subs.counts()["undeclared"] == len(wide) - 1
        subs.close()
