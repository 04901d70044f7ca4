"""`decode_tile`: protocol.codec.decode(payload, expected_type=Tile), with a short path for
a tile in the form the center sends.

The rule: the short path accepts only what codec.decode accepts and returns the same Tile
for it (every field's type and range, the array map's dtype, square shape, lz4 size and
finiteness are checked as the codec checks them); anything else (a malformed payload, an
unusual but valid form) goes through codec.decode, which names what is wrong. Why: an agent
decodes 2-3 tiles a frame at 12 robots, and the codec's field-by-field reading (its error
messages built for any message type) was about half of each tile's decode.
"""

from __future__ import annotations

import lz4.block
import msgpack
import numpy as np

from mrmap.protocol.codec import (
    MAX_SEQ,
    MAX_TILE_INDEX,
    MAX_TILE_SIZE,
    MESSAGE_VERSIONS,
    TILE_CODEC,
    decode,
)
from mrmap.protocol.messages import Tile

_NEWEST = MESSAGE_VERSIONS.get("Tile", 1)
_F32 = np.dtype("<f4")


def decode_tile(payload: bytes, tile_size: int | None = None) -> Tile:
    """A Tile from msgpack bytes; raises protocol.errors.DecodeError as codec.decode does.
    tile_size: if given, the tile's data must be exactly (tile_size, tile_size)."""
    tile = _short_path(payload, tile_size)
    if tile is None:
        return decode(payload, expected_type=Tile, tile_size=tile_size)
    return tile


def _int_in(v, lo: int, hi: int) -> bool:
    return type(v) is int and lo <= v <= hi


def _short_path(payload, tile_size: int | None) -> Tile | None:
    """The Tile, or None when anything is not the common form (then the codec decides)."""
    if type(payload) is not bytes:
        return None
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception:  # the codec names the error
        return None
    if type(body) is not dict or body.get("t") != "Tile" or \
            not _int_in(body.get("v"), 1, _NEWEST):
        return None
    level, tx, ty = body.get("level"), body.get("tx"), body.get("ty")
    version, map_version = body.get("version"), body.get("map_version", 0)
    if not (_int_in(level, 0, 63) and _int_in(tx, -MAX_TILE_INDEX, MAX_TILE_INDEX)
            and _int_in(ty, -MAX_TILE_INDEX, MAX_TILE_INDEX)
            and _int_in(version, 0, MAX_SEQ) and _int_in(map_version, 0, MAX_SEQ)):
        return None
    data = _square_f32(body.get("data"), tile_size)
    if data is None:
        return None
    return Tile(level, tx, ty, version, data, map_version)


def _square_f32(v, tile_size: int | None) -> np.ndarray | None:
    """The array map's float32 [n, n] (lz4 or raw), finite, or None."""
    if type(v) is not dict or v.get("dtype") != _F32.str:
        return None
    shape = v.get("shape")
    if type(shape) is not list or len(shape) != 2:
        return None
    rows, cols = shape
    if not _int_in(rows, 1, MAX_TILE_SIZE) or cols != rows or type(cols) is not int or \
            (tile_size is not None and rows != tile_size):
        return None
    raw, codec, size = v.get("data"), v.get("codec"), rows * rows * 4
    if type(raw) is not bytes:
        return None
    if codec is not None:
        if codec != TILE_CODEC:
            return None
        try:
            raw = lz4.block.decompress(raw, uncompressed_size=size)
        except Exception:  # the codec names the error
            return None
    if len(raw) != size:
        return None
    data = np.frombuffer(raw, dtype=_F32).reshape(rows, rows)
    return data if np.isfinite(data).all() else None
