"""An agent's tile path in fewer calls, exactly: `decode_tile` gives decode's Tile or decode's
error on every input (valid tiles of each size, every field broken in turn, fuzzed bytes),
`TileStore.overwrite_tile` leaves a store bit for bit as put_tile under max(version, ours +
1) did, and a replica fed tile samples ends with exactly the center's tiles."""

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from msgpack_patch import patched_bytes

from mrmap.mapping.grid import TileStore, sigmoid32
from mrmap.protocol import keys
from mrmap.protocol.codec import MAX_SEQ, decode, decode_tile, encode, encode_tile
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Tile
from mrmap.robot_agent.replica import MapReplica


def _tile_data(size: int, seed: int) -> np.ndarray:
    """Log-odds like a map's: runs of unknown and free, walls, noise."""
    rng = np.random.default_rng(seed)
    data = np.zeros((size, size), np.float32)
    data[: size // 2, : size // 3] = -0.405 * (1 + rng.integers(0, 6))
    data[rng.integers(0, size, 3 * size), rng.integers(0, size, 3 * size)] = \
        rng.standard_normal(3 * size).astype(np.float32) * 4
    return data


def _outcome(fn, payload, tile_size):
    """('tile', fields, data bytes) or ('error', message)."""
    try:
        t = fn(payload, tile_size)
    except DecodeError as e:
        return ("error", str(e))
    return ("tile", (t.level, t.tx, t.ty, t.version, t.map_version, t.data.dtype.str,
                     t.data.shape, t.data.flags.writeable), t.data.tobytes())


def _same_as_decode(payload, tile_size=None):
    full = _outcome(lambda p, s: decode(p, Tile, tile_size=s), payload, tile_size)
    fast = _outcome(lambda p, s: decode_tile(p, tile_size=s), payload, tile_size)
    assert fast == full
    return full


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from([1, 8, 64, 128]), st.integers(0, 2**32 - 1), st.integers(0, 63),
       st.integers(-2**31 + 1, 2**31 - 1), st.integers(0, MAX_SEQ), st.integers(0, MAX_SEQ))
def test_a_valid_tile_decodes_bit_for_bit_as_decode_does(size, seed, level, tx, version, mv):
    data = _tile_data(size, seed)
    for payload in (encode_tile(level, tx, -tx, version, data, mv),
                    encode(Tile(level, tx, -tx, version, data, mv), compress_tiles=False)):
        kind, fields, raw = _same_as_decode(payload)
        assert kind == "tile" and raw == data.tobytes()
        assert fields == (level, tx, -tx, version, mv, "<f4", (size, size), False)
        assert _same_as_decode(payload, tile_size=64)[0] == ("tile" if size == 64 else "error")


GOOD = encode_tile(1, -3, 4, 12, _tile_data(64, 1), 40)


def _broken(path, value):
    return patched_bytes(GOOD, path, value)


_NAN_TILE = _tile_data(64, 2)
_NAN_TILE[5, 7] = np.nan
_INF_TILE = _tile_data(64, 3)
_INF_TILE[63, 63] = -np.inf
_INFS_TILE = _tile_data(64, 4)
_INFS_TILE[0, 0], _INFS_TILE[9, 9] = np.inf, -np.inf
# finite, its squares' sum overflows: decode_tile hands it to decode, which takes it
_HUGE_TILE = np.full((64, 64), np.finfo(np.float32).max, np.float32)
_HUGE_TILE[::2] = -np.finfo(np.float32).max
_BLOCK = msgpack.unpackb(GOOD)["data"]["data"]

BROKEN = {
    "v float": _broken(["v"], 2.0), "v true": _broken(["v"], True), "v 3": _broken(["v"], 3),
    "v missing": _broken(["v"], KeyError), "v 1 with lz4": _broken(["v"], 1),
    "t Scan": _broken(["t"], "Scan"), "t missing": _broken(["t"], KeyError),
    "level 64": _broken(["level"], 64), "level -1": _broken(["level"], -1),
    "level bool": _broken(["level"], False), "level float": _broken(["level"], 1.0),
    "level missing": _broken(["level"], KeyError), "tx 2**31": _broken(["tx"], 2**31),
    "ty -2**31": _broken(["ty"], -2**31), "ty str": _broken(["ty"], "4"),
    "version -1": _broken(["version"], -1), "version 2**53": _broken(["version"], 2**53),
    "version none": _broken(["version"], None), "map_version none": _broken(["map_version"],
                                                                            None),
    "map_version missing (0)": _broken(["map_version"], KeyError),
    "map_version float": _broken(["map_version"], 3.0),
    "data missing": _broken(["data"], KeyError), "data list": _broken(["data"], [1, 2]),
    "dtype f8": _broken(["data", "dtype"], "<f8"), "codec zstd": _broken(["data", "codec"],
                                                                          "zstd"),
    "codec missing": _broken(["data", "codec"], KeyError),
    "shape 3d": _broken(["data", "shape"], [64, 64, 1]), "shape 64x32": _broken(
        ["data", "shape"], [64, 32]), "shape 0": _broken(["data", "shape"], [0, 0]),
    "shape 2048": _broken(["data", "shape"], [2048, 2048]),
    "shape floats": _broken(["data", "shape"], [64.0, 64.0]),
    "shape tuple-like bools": _broken(["data", "shape"], [True, True]),
    "shape 32 (lz4 too long)": _broken(["data", "shape"], [32, 32]),
    "shape 128 (lz4 too short)": _broken(["data", "shape"], [128, 128]),
    "block str": _broken(["data", "data"], "x"), "block cut": _broken(["data", "data"],
                                                                      _BLOCK[:-7]),
    "block garbage": _broken(["data", "data"], b"\xff" * 40),
    "nan": encode_tile(0, 0, 0, 1, _NAN_TILE, 0), "inf": encode_tile(0, 0, 0, 1, _INF_TILE, 0),
    "+inf and -inf": encode_tile(0, 0, 0, 1, _INFS_TILE, 0),
    "largest finite (0)": encode_tile(0, 0, 0, 1, _HUGE_TILE, 0),
    "trailing bytes": GOOD + b"\x00", "cut msgpack": GOOD[:100], "empty": b"",
    "not a map": msgpack.packb([1, 2]), "int key": msgpack.packb({1: 2, "t": "Tile"}),
}


@pytest.mark.filterwarnings("ignore:overflow encountered in dot")
@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_broken_tile_gives_decodes_outcome(name):
    _same_as_decode(BROKEN[name])
    _same_as_decode(BROKEN[name], tile_size=64)


@pytest.mark.filterwarnings("ignore:overflow encountered in dot")
def test_the_broken_table_holds_errors_and_the_defaults_it_should():
    outcomes = {name: _same_as_decode(p)[0] for name, p in BROKEN.items()}
    assert outcomes.pop("map_version missing (0)") == "tile"
    assert outcomes.pop("v 1 with lz4") == "tile"  # decode reads lz4 at any version
    assert outcomes.pop("largest finite (0)") == "tile"
    assert set(outcomes.values()) == {"error"}, outcomes
    assert _same_as_decode(GOOD)[0] == "tile"


def test_non_bytes_input_goes_through_decode():
    for payload in (bytearray(GOOD), memoryview(GOOD)):
        assert _same_as_decode(payload)[0] == "tile"
    assert _same_as_decode("text")[0] == "error"


@pytest.mark.filterwarnings("ignore:overflow encountered in dot")  # a flipped exponent bit
@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(GOOD) * 8 - 1), st.integers(0, len(GOOD)))
def test_a_bit_flipped_or_cut_tile_gives_decodes_outcome(bit, cut):
    flipped = bytearray(GOOD)
    flipped[bit // 8] ^= 1 << (bit % 8)
    _same_as_decode(bytes(flipped))
    _same_as_decode(GOOD[:cut])


def test_overwrite_tile_is_put_tile_above_both_versions_bit_for_bit():
    rng = np.random.default_rng(5)
    geometry = TileGeometry(levels=2, tile_size=16)
    fast, reference = TileStore(geometry), TileStore(geometry)
    for _ in range(300):
        lv, tx, ty = int(rng.integers(0, 2)), int(rng.integers(-3, 3)), int(rng.integers(-3, 3))
        data = rng.standard_normal((16, 16)).astype(np.float32) * 3
        version = int(rng.integers(0, 40))
        grid = reference.levels[lv]
        slot = grid.slot(tx, ty)
        ours = int(grid.versions[slot]) if slot >= 0 else -1
        assert reference.put_tile(lv, tx, ty, data, max(version, ours + 1))
        assert fast.overwrite_tile(lv, tx, ty, data, version) == max(version, ours + 1)
    assert fast.map_version == reference.map_version == 300
    for a, b in zip(fast.levels, reference.levels, strict=True):
        assert a.n == b.n and (a.tx0, a.ty0) == (b.tx0, b.ty0)
        for name in ("index", "logodds", "prob", "versions", "coords"):
            np.testing.assert_array_equal(getattr(a, name)[: a.n] if name != "index"
                                          else a.index, getattr(b, name)[: b.n]
                                          if name != "index" else b.index)
    with pytest.raises(Exception, match="shape"):
        fast.overwrite_tile(0, 0, 0, np.zeros((8, 8), np.float32), 1)


def test_a_replica_holds_exactly_the_newest_tiles_it_was_sent():
    geometry = TileGeometry(levels=2, tile_size=64)
    replica = MapReplica(TileStore(geometry))
    rng = np.random.default_rng(9)
    newest: dict = {}
    for step in range(120):
        lv, tx, ty = int(rng.integers(0, 2)), int(rng.integers(-2, 2)), int(rng.integers(-2, 2))
        version = int(rng.integers(1, 30))
        data = _tile_data(64, step)
        replica.on_tile_sample(keys.tile_key("f", lv, tx, ty),
                               encode_tile(lv, tx, ty, version, data, step))
        if version > newest.get((lv, tx, ty), (0, None))[0]:
            newest[(lv, tx, ty)] = (version, data)
        if step % 7 == 6:
            replica.apply_pending()
    replica.apply_pending()
    assert replica.refused == 0
    for (lv, tx, ty), (_, data) in newest.items():
        held, _ = replica.store.tile(lv, tx, ty)
        assert held.tobytes() == data.tobytes()
        grid = replica.store.levels[lv]
        prob = grid.prob[grid.slot(tx, ty)]
        assert prob.tobytes() == np.array([sigmoid32(v) for v in data.ravel()],
                                          np.float32).reshape(64, 64).tobytes()
    assert replica.summary()["version_sum"] == sum(v for v, _ in newest.values())
    replica.on_tile_sample(keys.tile_key("f", 0, 0, 0), BROKEN["nan"])
    replica.on_tile_sample(keys.tile_key("f", 0, 0, 0), encode_tile(
        0, 0, 0, 99, np.zeros((32, 32), np.float32), 0))
    replica.apply_pending()
    assert replica.refused == 2  # the NaN tile at its decode, the wrong size at its install
