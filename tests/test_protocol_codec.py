"""Codec: round trips of every message on random contents, a table of malformed inputs,
and fuzzing (random bytes, bit flips) that may only ever raise DecodeError."""

import math

import lz4.block
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from msgpack_patch import patched_bytes

from mrmap.protocol import keys
from mrmap.protocol.codec import (
    MAX_BATCH_TILES,
    MAX_BEAMS,
    decode,
    decode_for_key,
    encode,
    encode_tile_batch,
)
from mrmap.protocol.errors import DecodeError, EncodeError
from mrmap.protocol.messages import (
    SCHEMA_VERSION,
    Ack,
    Correction,
    MapMeta,
    Odometry,
    PoseStamped,
    Registration,
    Scan,
    Stats,
    Tile,
    TileBatch,
)

# ---------------------------------------------------------------------------------------
# strategies

ids = st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True)
boot_ids = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
stamps = st.floats(0.0, 2e9, allow_nan=False)
seqs = st.integers(0, 2**53 - 1)
poses = st.tuples(finite, finite, st.floats(-math.pi, math.pi))


@st.composite
def scans(draw):
    n = draw(st.integers(1, 1100))
    inc = draw(st.floats(1e-4, 2 * math.pi / max(n - 1, 1)))
    range_min = draw(st.floats(0.0, 1.0))
    range_max = draw(st.floats(range_min + 0.01, 100.0))
    seed = draw(st.integers(0, 2**32 - 1))
    ranges = (np.random.default_rng(seed).random(n) * range_max * 1.2).astype(np.float32)
    return Scan(draw(stamps), draw(st.floats(-math.pi, math.pi)), inc, range_min, range_max,
                ranges)


registrations = st.builds(Registration, robot_id=ids, boot_id=boot_ids, seq=seqs,
                          stamp=stamps, pose=poses, odom=poses, scan=scans(), sent_at=stamps,
                          frame=seqs)


@st.composite
def tiles(draw):
    size = draw(st.sampled_from([1, 8, 16, 64]))
    seed = draw(st.integers(0, 2**32 - 1))
    data = (np.random.default_rng(seed).standard_normal((size, size)) * 5).astype(np.float32)
    return Tile(draw(st.integers(0, 63)), draw(st.integers(-2**31 + 1, 2**31 - 1)),
                draw(st.integers(-2**31 + 1, 2**31 - 1)), draw(seqs), data)


counts = st.dictionaries(st.text(min_size=1, max_size=64), st.integers(0, 2**53 - 1),
                         max_size=20)
messages = st.one_of(
    scans(),
    st.builds(Odometry, robot_id=ids, stamp=stamps, pose=poses),
    st.builds(PoseStamped, robot_id=ids, stamp=stamps, pose=poses),
    registrations,
    st.builds(Ack, robot_id=ids, boot_id=boot_ids, seq=seqs),
    st.builds(Correction, robot_id=ids, generation=st.integers(1, 2**53 - 1), transform=poses,
              since_start=poses, map_version=seqs, stamp=stamps),
    tiles(),
    st.builds(MapMeta, resolution=st.floats(1e-4, 10.0), levels=st.integers(1, 8),
              tile_size=st.integers(8, 1024), map_version=seqs,
              logodds_min=st.floats(-100, -0.01), logodds_max=st.floats(0.01, 100)),
    st.builds(Stats, stamp=stamps, queue_depth=st.integers(0, 10**6), registered=counts,
              rejected=counts, latency_p50_ms=st.floats(0, 1e4), latency_p99_ms=st.floats(0, 1e4)),
)


def assert_same(a, b):
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert y.dtype == np.float32 and x.shape == y.shape
            np.testing.assert_array_equal(x.astype(np.float32), y)
        elif isinstance(x, Scan):
            assert_same(x, y)
        elif isinstance(x, tuple):
            assert tuple(map(float, x)) == y
        else:
            assert x == y, name


@settings(max_examples=200, suppress_health_check=[HealthCheck.too_slow])
@given(messages)
def test_round_trip_every_message(msg):
    back = decode(encode(msg))
    assert_same(msg, back)
    assert_same(msg, decode(encode(msg), type(msg)))


# ---------------------------------------------------------------------------------------
# a valid registration and ways to break it

def _scan(n=541):
    return Scan(12.5, -3 * math.pi / 4, 1.5 * math.pi / (n - 1), 0.1, 30.0,
                np.linspace(0.5, 29.0, n).astype(np.float32))


GOOD = Registration("robot_1", "boot-1", 7, 12.5, (1.0, 2.0, 0.3), (1.1, 2.1, 0.2), _scan())
GOOD_TILE = Tile(0, -3, 4, 2, np.zeros((64, 64), np.float32))


def _patched(path, value, msg=GOOD):
    return patched_bytes(encode(msg), path, value)


def _ranges(values, dtype="<f4"):
    a = np.asarray(values, dtype=dtype)
    return {"dtype": np.dtype(dtype).str, "shape": list(a.shape), "data": a.tobytes()}


def _lz4(changes: dict) -> dict:
    """A compressed 64 x 64 tile data map with `changes` ("raw": what the block holds)."""
    raw = changes.pop("raw", np.zeros((64, 64), "<f4").tobytes())
    d = {"dtype": "<f4", "shape": [64, 64], "codec": "lz4",
         "data": lz4.block.compress(raw, store_size=False)}
    d.update(changes)
    return d


NAN_RANGES = np.linspace(1, 2, 541).astype(np.float32)
NAN_RANGES[100] = np.nan
INF_RANGES = NAN_RANGES.copy()
INF_RANGES[100] = np.inf

VALID = encode(GOOD)
MALFORMED = {
    "empty": (b"", "msgpack"),
    "truncated": (VALID[:-10], "msgpack"),
    "truncated header": (VALID[:3], "msgpack"),
    "trailing bytes": (VALID + b"\x00", "msgpack"),
    "random bytes": (bytes(range(256)) * 3, ""),
    "not a map": (msgpack.packb([1, 2, 3]), "map"),
    "scalar": (msgpack.packb(42), "map"),
    "unknown version": (_patched(["v"], SCHEMA_VERSION + 1), "schema version"),
    "version as string": (_patched(["v"], "1"), "schema version"),
    "missing version": (_patched(["v"], KeyError), "v"),
    "unknown type": (_patched(["t"], "Teleport"), "unknown message type"),
    "type not a string": (_patched(["t"], 3), "unknown message type"),
    "missing seq": (_patched(["seq"], KeyError), "seq: missing"),
    "negative seq": (_patched(["seq"], -1), "seq"),
    "seq too big": (_patched(["seq"], 2**53), "seq"),
    "seq as float": (_patched(["seq"], 7.0), "seq"),
    "seq as bool": (_patched(["seq"], True), "seq"),
    "NaN pose": (_patched(["pose"], [1.0, float("nan"), 0.0]), "pose[1]"),
    "inf odom": (_patched(["odom"], [float("inf"), 0.0, 0.0]), "odom[0]"),
    "pose too short": (_patched(["pose"], [1.0, 2.0]), "pose"),
    "pose wrong type": (_patched(["pose"], [1.0, "2", 0.0]), "pose[1]"),
    "NaN stamp": (_patched(["stamp"], float("nan")), "stamp"),
    "stamp as string": (_patched(["stamp"], "now"), "stamp"),
    "robot id with slash": (_patched(["robot_id"], "a/b"), "robot_id"),
    "robot id with star": (_patched(["robot_id"], "*"), "robot_id"),
    "robot id too long": (_patched(["robot_id"], "r" * 33), "robot_id"),
    "robot id empty": (_patched(["robot_id"], ""), "robot_id"),
    "robot id as bytes": (_patched(["robot_id"], b"r1"), "robot_id"),
    "boot id with $": (_patched(["boot_id"], "a$"), "boot_id"),
    "scan not a map": (_patched(["scan"], [1, 2]), "scan"),
    "zero increment": (_patched(["scan", "angle_increment"], 0.0), "angle_increment"),
    "negative increment": (_patched(["scan", "angle_increment"], -0.01), "angle_increment"),
    "fov over 2 pi": (_patched(["scan", "angle_increment"], 0.02), "2*pi"),
    "negative range_min": (_patched(["scan", "range_min"], -0.1), "range_min"),
    "range_max below min": (_patched(["scan", "range_max"], 0.05), "range_max"),
    "inf range_max": (_patched(["scan", "range_max"], float("inf")), "range_max"),
    "NaN range": (_patched(["scan", "ranges"], _ranges(NAN_RANGES)), "ranges"),
    "inf range": (_patched(["scan", "ranges"], _ranges(INF_RANGES)), "ranges"),
    "negative range": (_patched(["scan", "ranges"], _ranges(-np.ones(541))), "ranges"),
    "ranges float64": (_patched(["scan", "ranges"], _ranges(np.ones(541), "<f8")), "dtype"),
    "ranges big-endian": (_patched(["scan", "ranges"], _ranges(np.ones(541), ">f4")), "dtype"),
    "ranges int": (_patched(["scan", "ranges"], _ranges(np.ones(541), "<i4")), "dtype"),
    "oversize scan": (_patched(["scan", "ranges"], _ranges(np.ones(MAX_BEAMS + 1)),), "shape"),
    "empty scan": (_patched(["scan", "ranges"], _ranges(np.ones(0))), "empty"),
    "shape/data mismatch": (_patched(["scan", "ranges", "shape"], [540]), "do not match"),
    "shape 2-d": (_patched(["scan", "ranges", "shape"], [541, 1]), "1-dimensional"),
    "negative shape": (_patched(["scan", "ranges", "shape"], [-541]), "shape"),
    "data not bytes": (_patched(["scan", "ranges", "data"], "abc"), "data"),
    "ranges as list": (_patched(["scan", "ranges"], [1.0, 2.0]), "array map"),
    "nested garbage": (_patched(["scan"], {"stamp": [[[[{}]]]]}), "scan.stamp"),
    "deep nesting": (b"\x91" * 5000 + b"\x00", ""),
    "ext type": (_patched(["stamp"], msgpack.ExtType(5, b"xx")), "stamp"),
    "non-string map key": (b"\x81\x01\x02", "msgpack"),
    "invalid utf-8": (b"\x81\xa1v\xa2\xff\xfe", "msgpack"),
    "tile not square": (_patched(["data"], _ranges(np.zeros((64, 32))), GOOD_TILE), "square"),
    "tile too big": (_patched(["data"], _ranges(np.zeros((1025, 1025))), GOOD_TILE), "shape"),
    "tile NaN": (_patched(["data"], _ranges(np.full((8, 8), np.nan)), GOOD_TILE), "NaN"),
    "tile float64": (_patched(["data"], _ranges(np.zeros((8, 8)), "<f8"), GOOD_TILE), "dtype"),
    "tile level": (_patched(["level"], 64, GOOD_TILE), "level"),
    "tile lz4 corrupt": (_patched(["data"], _lz4({"data": b"\xff" * 20}), GOOD_TILE), "lz4"),
    "tile lz4 short": (_patched(["data"], _lz4({"raw": b"\x00" * 100}), GOOD_TILE),
                       "decompresses to 100 bytes"),
    "tile lz4 long": (_patched(["data"], _lz4({"raw": b"\x00" * (64 * 64 * 4 + 4)}),
                                GOOD_TILE), "lz4"),
    "tile lz4 NaN": (_patched(["data"], _lz4({"raw": np.full((64, 64), np.nan, "<f4")
                                              .tobytes()}), GOOD_TILE), "NaN"),
    "tile unknown codec": (_patched(["data"], _lz4({"codec": "zstd"}), GOOD_TILE), "codec"),
    "scan ranges compressed": (_patched(["scan", "ranges"], {
        **_ranges(np.ones(3)), "codec": "lz4",
        "data": lz4.block.compress(np.ones(3, "<f4").tobytes(), store_size=False)}), "codec"),
    "registration at tile's version": (_patched(["v"], 2), "schema version"),
    "tile version 3": (_patched(["v"], 3, GOOD_TILE), "schema version"),
    "tile tx huge": (_patched(["tx"], 2**40, GOOD_TILE), "tx"),
    "stats bad count": (msgpack.packb({"v": 1, "t": "Stats", "stamp": 1.0, "queue_depth": 0,
                                       "registered": {"r1": -1}}), "registered"),
    "stats bad dict": (msgpack.packb({"v": 1, "t": "Stats", "stamp": 1.0, "queue_depth": 0,
                                      "rejected": [1]}), "rejected"),
    "meta bad resolution": (msgpack.packb({"v": 1, "t": "MapMeta", "resolution": 0.0,
                                           "levels": 3, "tile_size": 64, "map_version": 0}),
                            "resolution"),
    "meta logodds order": (msgpack.packb({"v": 1, "t": "MapMeta", "resolution": 0.05,
                                          "levels": 3, "tile_size": 64, "map_version": 0,
                                          "logodds_min": 5.0, "logodds_max": -5.0}),
                           "logodds"),
    "not bytes at all": (12345, "bytes"),
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_input_refused(name):
    data, fragment = MALFORMED[name]
    with pytest.raises(DecodeError) as info:
        decode(data)
    assert fragment in str(info.value), str(info.value)


def test_good_payloads_of_the_table_decode():
    assert_same(decode(VALID, Registration), GOOD)
    assert_same(decode(encode(GOOD_TILE), Tile, tile_size=64), GOOD_TILE)


def test_a_tile_goes_out_compressed_once_and_reads_as_float32_like_its_raw_form():
    data = np.zeros((64, 64), np.float32)
    data[:, :38] = -0.405 * (1 + np.arange(38) // 6)
    data[20, :38] = 6.5
    tile = Tile(0, 5, -2, 9, data, 31)
    wire, older = encode(tile), encode(tile, compress_tiles=False)
    body = msgpack.unpackb(wire)
    assert (body["v"], body["data"]["codec"]) == (2, "lz4")
    assert len(wire) * 4 < len(older) and msgpack.unpackb(older)["v"] == 1
    for payload in (wire, older):
        got = decode(payload, Tile, tile_size=64)
        assert_same(got, tile)
        assert got.data.dtype == np.float32 and not got.data.flags.writeable
    # fields other than the data are where they were: readers of tx/ty/version unchanged
    assert {k: body[k] for k in ("tx", "ty", "version")} == {"tx": 5, "ty": -2, "version": 9}
    assert encode(GOOD, compress_tiles=False) == encode(GOOD)  # only tiles change


def test_expected_type_and_tile_size_enforced():
    with pytest.raises(DecodeError, match="expected Ack"):
        decode(VALID, Ack)
    with pytest.raises(DecodeError, match="tile_size"):
        decode(encode(GOOD_TILE), tile_size=32)


def test_ranges_above_max_are_allowed_and_arrays_read_only():
    s = Scan(0.0, -1.0, 0.01, 0.1, 5.0, np.array([0.0, 5.0, 80.0], np.float32))
    back = decode(encode(s), Scan)
    np.testing.assert_array_equal(back.ranges, s.ranges)
    assert not back.ranges.flags.writeable


def test_memoryview_and_bytearray_accepted():
    assert_same(decode(memoryview(VALID)), GOOD)
    assert_same(decode(bytearray(VALID)), GOOD)


def test_encode_refuses_non_messages():
    with pytest.raises(EncodeError):
        encode({"t": "Scan"})
    with pytest.raises(EncodeError):
        encode(Ack("r", "b", "seven"))


# ---------------------------------------------------------------------------------------
# fuzzing: only DecodeError, ever

SAMPLES = [VALID, encode(GOOD_TILE), encode(Ack("r1", "b1", 3)),
           encode(Stats(1.0, 2, {"r1": 3}, {"bad_seq": 1})),
           encode(MapMeta(0.05, 3, 64, 9)), encode(PoseStamped("r1", 1.0, (0.0, 0.0, 0.0)))]


def _decode_or_decode_error(data):
    try:
        decode(data)
    except DecodeError:
        pass


@settings(max_examples=500)
@given(st.binary(max_size=512))
def test_random_bytes_only_decode_error(data):
    _decode_or_decode_error(data)


@settings(max_examples=600)
@given(st.sampled_from(range(len(SAMPLES))),
       st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 7)), min_size=1, max_size=8))
def test_bit_flips_only_decode_error(which, flips):
    data = bytearray(SAMPLES[which])
    for pos, bit in flips:
        data[pos % len(data)] ^= 1 << bit
    _decode_or_decode_error(bytes(data))


@settings(max_examples=300)
@given(st.sampled_from(range(len(SAMPLES))), st.integers(0, 10**6))
def test_truncations_only_decode_error(which, cut):
    data = SAMPLES[which]
    with pytest.raises(DecodeError):
        decode(data[: cut % len(data)])


_leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(),
                  st.text(max_size=8), st.binary(max_size=8))
_garbage = st.recursive(_leaf, lambda kids: st.lists(kids, max_size=4)
                        | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=20)


@settings(max_examples=500)
@given(st.sampled_from(range(len(SAMPLES))), st.text(max_size=12), _garbage)
def test_garbage_field_values_only_decode_error(which, field, value):
    body = msgpack.unpackb(SAMPLES[which])
    keys = list(body)
    body[keys[hash(field) % len(keys)] if field == "" else field] = value
    _decode_or_decode_error(msgpack.packb(body, use_bin_type=True))


def test_decode_for_key_checks_key_against_payload():
    parsed, msg = decode_for_key(keys.register_key("default", "robot_1"), VALID)
    assert parsed.kind is keys.KeyKind.REGISTER and msg.seq == 7
    with pytest.raises(DecodeError, match="does not match key"):
        decode_for_key(keys.register_key("default", "robot_2"), VALID)
    with pytest.raises(DecodeError, match="expected PoseStamped"):
        decode_for_key(keys.pose_key("default", "robot_1"), VALID)
    _, tile = decode_for_key(keys.tile_key("f", 0, -3, 4), encode(GOOD_TILE), tile_size=64)
    assert (tile.tx, tile.ty) == (-3, 4)
    with pytest.raises(DecodeError, match="do not match"):
        decode_for_key(keys.tile_key("f", 0, 3, 4), encode(GOOD_TILE))
    with pytest.raises(DecodeError, match="key"):
        decode_for_key("mrmap/default/robot/a*b/register", VALID)
    with pytest.raises(DecodeError, match="carry no message"):
        decode_for_key(keys.alive_center_key(), VALID)


def test_a_correction_names_a_frame_after_the_first_and_rides_its_own_key():
    c = Correction("r0", 1, (0.1, -0.2, 0.03), (0.1, -0.2, 0.03), 7, 1.5)
    parsed, back = decode_for_key(keys.correction_key("default", "r0"), encode(c))
    assert parsed.kind is keys.KeyKind.CORRECTION and back == c
    body = msgpack.unpackb(encode(c))
    body["generation"] = 0  # frame 0 is the start: no correction leads to it
    with pytest.raises(DecodeError, match="generation"):
        decode(msgpack.packb(body))
    with pytest.raises(DecodeError, match="does not match"):
        decode_for_key(keys.correction_key("default", "r1"), encode(c))


# ---------------------------------------------------------------------------------------
# TileBatch: a period's observer tiles in one message


@settings(max_examples=50, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(tiles(), min_size=1, max_size=6))
def test_a_tile_batch_joined_from_its_tiles_bytes_is_the_batchs_encoding(drawn):
    level = drawn[0].level
    batch = TileBatch(level, tuple(Tile(level, t.tx, t.ty, t.version, t.data, t.map_version)
                                   for t in drawn))
    joined = encode_tile_batch(level, [encode(t) for t in batch.tiles])
    assert joined == encode(batch)
    back = decode(joined, TileBatch)
    assert back.level == level and len(back.tiles) == len(batch.tiles)
    for a, b in zip(batch.tiles, back.tiles, strict=True):
        assert_same(a, b)


def test_a_tile_batch_is_encoded_only_within_the_decoders_tile_count():
    small = encode(Tile(0, 0, 0, 1, np.zeros((64, 64), np.float32)))
    full = encode_tile_batch(0, [small] * MAX_BATCH_TILES)
    assert len(decode(full, TileBatch, tile_size=64).tiles) == MAX_BATCH_TILES
    for count in (0, MAX_BATCH_TILES + 1):  # the decoder would refuse either
        with pytest.raises(EncodeError, match=f"{count} tiles"):
            encode_tile_batch(0, [small] * count)


def test_a_tile_batch_is_refused_when_a_tile_is_bad_or_of_another_level():
    good = encode(GOOD_TILE)
    _, batch = decode_for_key(keys.view_tiles_key("f", 0), encode_tile_batch(0, [good, good]),
                              tile_size=64)
    assert [(t.tx, t.ty) for t in batch.tiles] == [(-3, 4), (-3, 4)]
    with pytest.raises(DecodeError, match="does not match key"):
        decode_for_key(keys.view_tiles_key("f", 1), encode_tile_batch(0, [good]))
    with pytest.raises(DecodeError, match=r"tiles\[1\].level"):
        decode(encode_tile_batch(0, [good, encode(Tile(1, 0, 0, 1, GOOD_TILE.data))]))
    with pytest.raises(DecodeError, match="tile_size"):
        decode(encode_tile_batch(0, [good]), tile_size=32)
    with pytest.raises(DecodeError, match="1..16384 tiles"):  # not made by encode_tile_batch
        decode(msgpack.packb({"v": 1, "t": "TileBatch", "level": 0, "tiles": []}))
    body = msgpack.unpackb(good)
    body["data"]["data"] = body["data"]["data"][:-3]  # a truncated lz4 block
    with pytest.raises(DecodeError, match=r"tiles\[0\].data"):
        decode(encode_tile_batch(0, [msgpack.packb(body, use_bin_type=True)]))
    with pytest.raises(DecodeError, match="expected a Tile message"):
        decode(encode_tile_batch(0, [encode(MapMeta(0.05, 3, 64, 1))]))
