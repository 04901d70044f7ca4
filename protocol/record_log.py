"""Append-only record files framed with a CRC: the center's write-ahead log and the agent's
durable outbox share this one format.

A record is `<u32 length><u32 crc32(kind + payload)><kind byte><payload>` (little endian).
Reading stops at the first record that is torn (a kill -9 mid-write), corrupt or refused by
the reader, and that tail is cut off, so appends continue after the last good record: a
half-written record must never be taken for one, nor hide the ones after a restart.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from pathlib import Path

HEADER = struct.Struct("<IIc")
MAX_RECORD = 64 << 20  # a length beyond this is a corrupt header, not a record


def frame(kind: bytes, payload: bytes) -> bytes:
    """One record's bytes (kind: a single byte naming what the payload is)."""
    return HEADER.pack(len(payload), zlib.crc32(kind + payload), kind) + payload


def read_records(path: Path, accept: Callable[[bytes, bytes], bool]) -> int:
    """Call accept(kind, payload) for every intact record of the file in order, until one
    is torn, corrupt or refused (accept returns False); cut the file there. Returns the
    bytes cut (0: the whole file was good, or there is no file)."""
    path = Path(path)
    if not path.exists():
        return 0
    data = path.read_bytes()
    pos = 0
    while pos + HEADER.size <= len(data):
        length, crc, kind = HEADER.unpack_from(data, pos)
        start, end = pos + HEADER.size, pos + HEADER.size + length
        if length > MAX_RECORD or end > len(data):
            break
        payload = data[start:end]
        if zlib.crc32(kind + payload) != crc or not accept(kind, payload):
            break
        pos = end
    cut = len(data) - pos
    if cut:
        with open(path, "r+b") as f:
            f.truncate(pos)
    return cut
