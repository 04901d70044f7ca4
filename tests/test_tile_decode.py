"""robot_agent.tile_decode: the agent's short path gives codec.decode's Tile, and refuses
what the codec refuses (with the codec's error)."""

import lz4.block
import msgpack
import numpy as np
import pytest

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Tile
from mrmap.robot_agent.tile_decode import _short_path, decode_tile


def _tile(seed: int = 0) -> Tile:
    data = np.zeros((64, 64), np.float32)
    data[np.random.default_rng(seed).integers(0, 64, (300, 2)).T.tolist()] = 2.197
    return Tile(1, -3, 7, 12, data, map_version=40)


def _same(a: Tile, b: Tile) -> None:
    assert (a.level, a.tx, a.ty, a.version, a.map_version) == \
        (b.level, b.tx, b.ty, b.version, b.map_version)
    assert a.data.dtype == b.data.dtype and a.data.shape == b.data.shape
    assert a.data.tobytes() == b.data.tobytes()


@pytest.mark.parametrize("compress", [True, False])
def test_short_path_gives_the_codecs_tile(compress):
    payload = encode(_tile(), compress_tiles=compress)
    assert _short_path(payload, None) is not None  # the common form takes the short path
    _same(decode_tile(payload), decode(payload, expected_type=Tile))
    _same(decode_tile(payload, tile_size=64), decode(payload, expected_type=Tile))


def _body(**changes) -> bytes:
    body = msgpack.unpackb(encode(_tile()), raw=False)
    for path, value in changes.items():
        where = body
        *parents, last = path.split("__")
        for p in parents:
            where = where[p]
        if value is KeyError:
            del where[last]
        else:
            where[last] = value
    return msgpack.packb(body, use_bin_type=True)


@pytest.mark.parametrize("changes", [
    {"level": 64}, {"tx": 1.5}, {"version": -1}, {"map_version": True}, {"t": "Ack"},
    {"v": 9}, {"data__dtype": "<f8"}, {"data__shape": [64, 32]}, {"data__codec": "zstd"},
    {"data__data": b"\x00" * 10}, {"data": KeyError}, {"ty": KeyError},
    {"data__data": lz4.block.compress(np.full((64, 64), np.nan, np.float32).tobytes(),
                                      store_size=False)},
])
def test_what_the_codec_refuses_is_refused_with_its_error(changes):
    payload = _body(**changes)
    with pytest.raises(DecodeError) as codec_error:
        decode(payload, expected_type=Tile)
    with pytest.raises(DecodeError) as short_error:
        decode_tile(payload)
    assert str(short_error.value) == str(codec_error.value)


def test_a_missing_map_version_reads_as_zero_as_in_the_codec():
    payload = _body(map_version=KeyError)
    _same(decode_tile(payload), decode(payload, expected_type=Tile))
    assert decode_tile(payload).map_version == 0


def test_not_msgpack_is_the_codecs_error():
    with pytest.raises(DecodeError, match="not valid msgpack"):
        decode_tile(b"\xc1")
    with pytest.raises(DecodeError):
        decode_tile(encode(_tile()), tile_size=32)
