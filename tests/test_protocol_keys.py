"""Key expressions: build -> parse round trips, wildcards, and refusal of unsafe ids."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mrmap.protocol import keys
from mrmap.protocol.errors import KeyExprError
from mrmap.protocol.keys import KeyKind, parse_key

ids = st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True)
indices = st.integers(-keys.MAX_TILE_INDEX, keys.MAX_TILE_INDEX)


@given(fleet=ids, robot=ids, kind=st.sampled_from(keys.ROBOT_KINDS))
def test_robot_keys_round_trip(fleet, robot, kind):
    key = keys.robot_key(fleet, robot, kind)
    assert parse_key(key) == (kind, {"fleet": fleet, "robot_id": robot})


@given(fleet=ids, level=st.integers(0, keys.MAX_LEVEL), tx=indices, ty=indices)
def test_tile_keys_round_trip(fleet, level, tx, ty):
    kind, fields = parse_key(keys.tile_key(fleet, level, tx, ty))
    assert kind is KeyKind.TILE
    assert fields == {"fleet": fleet, "level": level, "tx": tx, "ty": ty}


def test_exact_key_strings():
    assert keys.register_key("default", "r1") == "mrmap/default/robot/r1/register"
    assert keys.pose_key("f", "r1") == "mrmap/f/robot/r1/pose"
    assert keys.ack_key("f", "r1") == "mrmap/f/robot/r1/ack"
    assert keys.truth_key("f", "r1") == "mrmap/f/robot/r1/truth"
    assert keys.raw_scan_key("f", "r1") == "mrmap/f/robot/r1/raw/scan"
    assert keys.raw_odom_key("f", "r1") == "mrmap/f/robot/r1/raw/odom"
    assert keys.map_meta_key() == "mrmap/default/map/meta"
    assert keys.tile_key("f", 2, -3, 4) == "mrmap/f/map/tile/2/-3/4"
    assert keys.tile_wildcard_key("f") == "mrmap/f/map/tile/**"
    assert keys.tile_wildcard_key("f", 1) == "mrmap/f/map/tile/1/*/*"
    assert keys.map_query_key("f") == "mrmap/f/map/**"
    assert keys.center_stats_key("f") == "mrmap/f/center/stats"
    assert keys.alive_center_key("f") == "mrmap/f/alive/center"
    assert keys.alive_robot_key("f", "r_2") == "mrmap/f/alive/robot/r_2"
    assert keys.alive_robots_wildcard_key("f") == "mrmap/f/alive/robot/*"
    assert keys.alive_wildcard_key("f") == "mrmap/f/alive/**"
    assert keys.robots_wildcard_key("f", KeyKind.REGISTER) == "mrmap/f/robot/*/register"
    assert keys.fleet_wildcard_key("f") == "mrmap/f/**"


def test_non_robot_keys_parse():
    assert parse_key("mrmap/f/map/meta") == (KeyKind.MAP_META, {"fleet": "f"})
    assert parse_key("mrmap/f/center/stats") == (KeyKind.CENTER_STATS, {"fleet": "f"})
    assert parse_key("mrmap/f/alive/center") == (KeyKind.ALIVE_CENTER, {"fleet": "f"})
    assert parse_key("mrmap/f/alive/robot/x") == (KeyKind.ALIVE_ROBOT,
                                                   {"fleet": "f", "robot_id": "x"})
    assert keys.view_tiles_key("f", 0) == "mrmap/f/view/tiles/0"
    assert parse_key(keys.view_tiles_key("f", 3)) == (KeyKind.VIEW_TILES,
                                                      {"fleet": "f", "level": 3})
    # one key a level: not a tile's, not under map/** (neither the agents nor the query)
    assert keys.tile_of(keys.view_tiles_key("f", 0)) is None


BAD_IDS = ["", "a/b", "a*", "**", "a$b", "a?b", "a#b", "a b", "é", "x" * 33, "a.b", None, 3]


@pytest.mark.parametrize("bad", BAD_IDS)
def test_unsafe_ids_refused(bad):
    with pytest.raises(KeyExprError):
        keys.register_key("default", bad)
    with pytest.raises(KeyExprError):
        keys.alive_robot_key("default", bad)
    with pytest.raises(KeyExprError):
        keys.map_meta_key(bad)


@pytest.mark.parametrize("args", [(-1, 0, 0), (64, 0, 0), (0, 2**31, 0), (0, 0, 1.5),
                                  (True, 0, 0), (0, "1", 0)])
def test_bad_tile_indices_refused(args):
    with pytest.raises(KeyExprError):
        keys.tile_key("f", *args)


@pytest.mark.parametrize("key", [
    "mrmap/f/robot/r1", "mrmap/f/robot/r1/fly", "mrmap/f/robot/*/register",
    "mrmap/f/robot/r1/raw", "mrmap/f/robot/r1/register/x", "mrmap//robot/r1/pose",
    "other/f/map/meta", "mrmap/f", "mrmap/f/map/tile/0/1", "mrmap/f/map/tile/0/01/2",
    "mrmap/f/map/tile/0/+1/2", "mrmap/f/map/tile/0/-0/2", "mrmap/f/map/tile/x/1/2",
    "mrmap/f/map/tile/99/1/2", "mrmap/f/map/tile/0/99999999999/2", "mrmap/f/alive/robot/a$",
    "mrmap/f/alive", "mrmap/f/center/stats/x", "mrmap/f/map/**", "", None,
    "mrmap/f/view/tiles", "mrmap/f/view/tiles/0/1/2", "mrmap/f/view/tiles/64",
    "mrmap/f/view/tiles/-1",
])
def test_parse_refuses_non_keys(key):
    with pytest.raises(KeyExprError):
        parse_key(key)


def test_old_error_name_still_works():
    from mrmap.protocol.errors import KeyError_
    assert KeyError_ is KeyExprError


def test_tile_of_names_one_tile_or_none():
    from mrmap.protocol.keys import tile_of

    assert tile_of(keys.tile_key("f1", 2, -3, 7)) == (2, -3, 7)
    assert tile_of("mrmap/f1/map/tile/*/1/2") is None  # a wildcard
    assert tile_of("mrmap/f1/map/tile/**") is None
    assert tile_of(keys.map_meta_key("f1")) is None  # another kind
    assert tile_of("mrmap/f1/map/tile/0/x/2") is None  # malformed
