"""msgpack codec of the protocol messages, validating everything on decode.

Wire form: a msgpack map ``{"v": <the type's version>, "t": <type name>, <field>:
<value>...}``. Poses are ``[x, y, theta]``; a Registration's scan is a nested map of the Scan
fields (no "v"/"t"); numpy arrays are maps ``{"dtype": "<f4", "shape": [...], "data": <raw
little-endian bytes>}``. A Tile's data (Tile version 2) adds ``"codec": "lz4"`` and its
``data`` is then one LZ4 block (the block format, no frame and no size prefix) of those raw
bytes, ``prod(shape) * 4`` of them: compressed once per tile version by the center, as most of
a tile is unknown or evenly free (runs of equal floats LZ4 shrinks several-fold). Unknown
extra fields are ignored (a newer sender may add fields with defaults, see
protocol.messages); missing fields that have a default take it.

`decode` raises only `DecodeError` (whatever the input: truncated, garbage, wrong types...),
with a message naming the field and the problem. The rules:

* ``t`` a known type (and the expected one, if given) and ``v`` an integer from 1 to that
  type's version (MESSAGE_VERSIONS): a decoder still reads the older versions' bytes (a Tile
  of version 1 has raw data);
* numbers must be int/float (not bool) and finite; ints must be ints;
* poses: three finite numbers; stamps: finite; seq and versions: ``0 <= n < 2**53``;
* robot ids and fleet-like ids ``[A-Za-z0-9_-]{1,32}``; boot ids ``[A-Za-z0-9_-]{1,64}``;
* Scan: ``1 <= beams <= MAX_BEAMS``; ``angle_increment > 0``; field of view
  ``(beams - 1) * angle_increment <= 2*pi``; ``0 <= range_min < range_max``, both finite;
  ranges float32, 1-D, finite and ``>= 0``. Ranges above range_max are allowed: any
  ``r >= range_max`` is a no-hit beam, and ``r < range_min`` an invalid reading, both for the
  consumer to skip (drivers commonly report no-return as max range or beyond); ``mount``
  (optional, default [0, 0, 0]: the laser at the base) three finite numbers, offset at most
  MAX_MOUNT_OFFSET m;
* Tile: data float32 (``codec`` absent, or ``"lz4"`` decompressing to exactly the shape's
  bytes), square ``(T, T)`` with ``1 <= T <= MAX_TILE_SIZE`` (and ``T ==
  tile_size`` when `decode` is given one), finite; level ``0..63``; ``|tx|, |ty| < 2**31``;
* MapMeta: geometry limits of protocol.geometry.TileGeometry; ``logodds_min < logodds_max``;
* Registration: ``match_cov`` (optional) six finite numbers, its variances ``>= 0``;
  ``match_score`` (optional) in ``[0, 1]``, or -1 (unknown);
* Correction: generation ``>= 1``; transform and since_start poses;
* Stats: dicts of at most MAX_STATS_ENTRIES ``str -> int >= 0``;
* RawFrames: ``stamps``, ``odom`` and ``scans`` lists of one length, 1 to MAX_RAW_FRAMES;
  each stamp finite, each odom a pose, each scan a Scan as above; ``poses`` and ``truth``
  (optional, default empty) each empty or a pose per frame;
* TileBatch: ``tiles`` a list of 1 to MAX_BATCH_TILES whole Tile messages (each with its
  own ``v`` and ``t``, a Tile as above), every one of the batch's ``level`` (and of the
  key's, on view/tiles).

Decoded arrays are read-only views of the received bytes: copy before writing into them.
"""

from __future__ import annotations

import math
import re

import lz4.block
import msgpack
import numpy as np

from .errors import DecodeError, EncodeError, KeyExprError, shown
from .keys import KeyKind, ParsedKey, parse_key
from .messages import (
    MESSAGE_VERSIONS,
    Ack,
    Correction,
    MapMeta,
    Odometry,
    PoseScan,
    PoseStamped,
    RawFrames,
    Registration,
    Scan,
    Stats,
    Tile,
    TileBatch,
)

MAX_BEAMS = 16384
MAX_TILE_SIZE = 1024
MAX_STATS_ENTRIES = 4096
MAX_RAW_FRAMES = 256  # frames in one RawFrames (an agent sends 8, 0.2 s of a 40 Hz laser)
RAW_FRAMES_OPTIONAL_POSES = ("poses", "truth")  # RawFrames' per-frame poses, each optional
MAX_BATCH_TILES = 16384  # tiles in one TileBatch (12 robots change ~90 a 0.2 s period)
MAX_SEQ = 2**53 - 1
MAX_TILE_INDEX = 2**31 - 1
TWO_PI = 2.0 * math.pi
_FOV_SLACK = 1e-6  # rad, float rounding of n * (2 pi / n)

# the payload type carried on each key kind (liveliness keys carry none)
KIND_TYPES = {KeyKind.REGISTER: Registration, KeyKind.POSE: PoseStamped, KeyKind.ACK: Ack,
              KeyKind.TRUTH: PoseStamped, KeyKind.RAW_SCAN: Scan, KeyKind.RAW_ODOM: Odometry,
              KeyKind.MAP_META: MapMeta, KeyKind.TILE: Tile, KeyKind.VIEW_TILES: TileBatch,
              KeyKind.CENTER_STATS: Stats,
              KeyKind.SCAN: PoseScan, KeyKind.CORRECTION: Correction,
              KeyKind.RAW_FRAMES: RawFrames}

MESSAGE_TYPES = {cls.__name__: cls for cls in (Scan, Odometry, PoseStamped, Registration, Ack,
                                               Tile, MapMeta, Stats, PoseScan,
                                               Correction, RawFrames, TileBatch)}

_ROBOT_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
_BOOT_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_F32 = np.dtype("<f4")
TILE_CODEC = "lz4"  # the "codec" of a compressed array map: one LZ4 block, no size prefix
_MISSING = object()
NO_MOUNT = (0.0, 0.0, 0.0)
MAX_MOUNT_OFFSET = 100.0  # [m] a laser further than this from its robot's base is an error


# ---------------------------------------------------------------------------------------
# encode


def _pose_out(pose) -> list[float]:
    x, y, theta = pose
    return [float(x), float(y), float(theta)]


def _array_out(arr: np.ndarray, dtype: np.dtype) -> dict:
    a = np.ascontiguousarray(arr, dtype=dtype)
    return {"dtype": dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def _compressed_array_out(arr: np.ndarray, dtype: np.dtype) -> dict:
    a = np.ascontiguousarray(arr, dtype=dtype)
    return {"dtype": dtype.str, "shape": list(a.shape), "codec": TILE_CODEC,
            "data": lz4.block.compress(a.tobytes(), store_size=False)}


def _scan_fields(s: Scan) -> dict:
    fields = {"stamp": float(s.stamp), "angle_min": float(s.angle_min),
              "angle_increment": float(s.angle_increment), "range_min": float(s.range_min),
              "range_max": float(s.range_max), "ranges": _array_out(s.ranges, _F32)}
    if tuple(s.mount) != NO_MOUNT:  # omitted at its default: the bytes older senders send
        fields["mount"] = _pose_out(s.mount)
    return fields


def _fields_out(msg, compress_tiles: bool) -> dict:
    if isinstance(msg, Scan):
        return _scan_fields(msg)
    if isinstance(msg, Odometry | PoseStamped):
        return {"robot_id": msg.robot_id, "stamp": float(msg.stamp), "pose": _pose_out(msg.pose)}
    if isinstance(msg, Registration):
        fields = {"robot_id": msg.robot_id, "boot_id": msg.boot_id, "seq": int(msg.seq),
                  "stamp": float(msg.stamp), "pose": _pose_out(msg.pose),
                  "odom": _pose_out(msg.odom), "scan": _scan_fields(msg.scan),
                  "sent_at": float(msg.sent_at), "floor_seq": int(msg.floor_seq)}
        if msg.frame:  # omitted at its default: the bytes older senders send
            fields["frame"] = int(msg.frame)
        if msg.match_cov:  # omitted when unknown: the bytes older senders send
            fields["match_cov"] = [float(v) for v in msg.match_cov]
        if msg.match_score >= 0.0:
            fields["match_score"] = float(msg.match_score)
        return fields
    if isinstance(msg, Correction):
        return {"robot_id": msg.robot_id, "generation": int(msg.generation),
                "transform": _pose_out(msg.transform),
                "since_start": _pose_out(msg.since_start),
                "map_version": int(msg.map_version), "stamp": float(msg.stamp)}
    if isinstance(msg, PoseScan):
        return {"robot_id": msg.robot_id, "pose": _pose_out(msg.pose),
                "scan": _scan_fields(msg.scan)}
    if isinstance(msg, RawFrames):
        fields = {"robot_id": msg.robot_id, "stamps": [float(t) for t in msg.stamps],
                  "odom": [_pose_out(p) for p in msg.odom],
                  "scans": [_scan_fields(s) for s in msg.scans]}
        for name in RAW_FRAMES_OPTIONAL_POSES:  # omitted when empty: older senders' bytes
            if getattr(msg, name):
                fields[name] = [_pose_out(p) for p in getattr(msg, name)]
        return fields
    if isinstance(msg, Ack):
        return {"robot_id": msg.robot_id, "boot_id": msg.boot_id, "seq": int(msg.seq),
                "map_version": int(msg.map_version), "durable": bool(msg.durable)}
    if isinstance(msg, Tile):
        return {"level": int(msg.level), "tx": int(msg.tx), "ty": int(msg.ty),
                "version": int(msg.version),
                "data": (_compressed_array_out if compress_tiles else _array_out)(msg.data,
                                                                                   _F32),
                "map_version": int(msg.map_version)}
    if isinstance(msg, TileBatch):
        return {"level": int(msg.level),
                "tiles": [{"v": MESSAGE_VERSIONS["Tile"] if compress_tiles else 1, "t": "Tile",
                           **_fields_out(t, compress_tiles)} for t in msg.tiles]}
    if isinstance(msg, MapMeta):
        return {"resolution": float(msg.resolution), "levels": int(msg.levels),
                "tile_size": int(msg.tile_size), "map_version": int(msg.map_version),
                "logodds_min": float(msg.logodds_min), "logodds_max": float(msg.logodds_max)}
    if isinstance(msg, Stats):
        return {"stamp": float(msg.stamp), "queue_depth": int(msg.queue_depth),
                "registered": {str(k): int(v) for k, v in msg.registered.items()},
                "rejected": {str(k): int(v) for k, v in msg.rejected.items()},
                "latency_p50_ms": float(msg.latency_p50_ms),
                "latency_p99_ms": float(msg.latency_p99_ms),
                "latency_excluded": int(msg.latency_excluded)}
    raise EncodeError(f"encode: {type(msg).__name__} is not a protocol message")


def encode(msg, *, compress_tiles: bool = True) -> bytes:
    """Message -> msgpack bytes. Encoding does not validate values (decode does).

    compress_tiles=False writes a Tile at version 1 (raw data), the form receivers of the
    previous protocol read; every other type is the same either way."""
    try:
        fields = _fields_out(msg, compress_tiles)
    except EncodeError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise EncodeError(f"encode {type(msg).__name__}: {exc}") from None
    name = type(msg).__name__
    version = 1 if isinstance(msg, Tile) and not compress_tiles else MESSAGE_VERSIONS[name]
    body = {"v": version, "t": name}
    body.update(fields)
    try:
        return msgpack.packb(body, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise EncodeError(f"encode {type(msg).__name__}: {exc}") from None


def encode_tile(level: int, tx: int, ty: int, version: int, data: np.ndarray,
                map_version: int) -> bytes:
    """A Tile's bytes, the same as encode(Tile(level, tx, ty, version, data, map_version)),
    for the center's tile publication: data (tile_size x tile_size log-odds) is compressed
    straight from its buffer when it is C-contiguous float32 (a view into the map's pool
    will do; it is read before this returns), with no Tile, no copy and no type dispatch.
    Why: a batch publishes 40-76 tiles, and encode's copies and dispatch were a third of
    their encoding CPU (docs/results.md, 2026-12-21, the tile step)."""
    a = data if data.dtype == _F32 and data.flags.c_contiguous \
        else np.ascontiguousarray(data, dtype=_F32)
    try:
        return msgpack.packb(
            {"v": MESSAGE_VERSIONS["Tile"], "t": "Tile", "level": int(level), "tx": int(tx),
             "ty": int(ty), "version": int(version),
             "data": {"dtype": _F32.str, "shape": list(a.shape), "codec": TILE_CODEC,
                      "data": lz4.block.compress(a, store_size=False)},
             "map_version": int(map_version)}, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise EncodeError(f"encode Tile: {exc}") from None


def encode_tile_batch(level: int, tile_payloads: list[bytes]) -> bytes:
    """A TileBatch's bytes from its tiles' own (encode_tile's or encode's of each Tile),
    the same as encode(TileBatch(level, tiles)): msgpack nests a message as its bytes, so
    the batch is its header and the tiles' bytes joined, no tile encoded again. Why: the
    center's writer sends observers the bytes the agents got (its TileCache). Raises
    EncodeError for no tiles or more than MAX_BATCH_TILES, a batch the decoder refuses."""
    if not 1 <= len(tile_payloads) <= MAX_BATCH_TILES:
        raise EncodeError(f"encode TileBatch: {len(tile_payloads)} tiles, expected "
                          f"1..{MAX_BATCH_TILES}")
    head = msgpack.Packer(use_bin_type=True)
    try:
        header = (head.pack_map_header(4) + head.pack("v") + head.pack(MESSAGE_VERSIONS[
            "TileBatch"]) + head.pack("t") + head.pack("TileBatch") + head.pack("level")
                  + head.pack(int(level)) + head.pack("tiles")
                  + head.pack_array_header(len(tile_payloads)))
    except (TypeError, ValueError, OverflowError) as exc:
        raise EncodeError(f"encode TileBatch: {exc}") from None
    return b"".join((header, *tile_payloads))


# ---------------------------------------------------------------------------------------
# decode: field readers, each naming the field on failure


def _get(d: dict, name: str, path: str, default=_MISSING):
    value = d.get(name, _MISSING)
    if value is _MISSING:
        if default is _MISSING:
            raise DecodeError(f"{path}.{name}: missing")
        return default
    return value


def _float(d: dict, name: str, path: str, default=_MISSING) -> float:
    v = _get(d, name, path, default)
    t = type(v)
    if t is float:
        if v - v != 0.0:  # NaN or inf, without a function call
            raise DecodeError(f"{path}.{name}: not finite ({v!r})")
        return v
    if t is int:
        return float(v)
    raise DecodeError(f"{path}.{name}: expected a number, got {t.__name__}")


def _int(d: dict, name: str, path: str, lo: int, hi: int, default=_MISSING) -> int:
    v = _get(d, name, path, default)
    if type(v) is not int:
        raise DecodeError(f"{path}.{name}: expected an integer, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise DecodeError(f"{path}.{name}: {v} not in [{lo}, {hi}]")
    return v


def _flag(d: dict, name: str, path: str, default=_MISSING) -> bool:
    v = _get(d, name, path, default)
    if type(v) is not bool:
        raise DecodeError(f"{path}.{name}: expected true or false, got {type(v).__name__}")
    return v


def _id(d: dict, name: str, path: str, pattern=_ROBOT_ID) -> str:
    v = _get(d, name, path)
    if type(v) is not str:
        raise DecodeError(f"{path}.{name}: expected a string, got {type(v).__name__}")
    if not pattern.fullmatch(v):
        raise DecodeError(f"{path}.{name}: {v[:40]!r} does not match {pattern.pattern}")
    return v


def _pose(d: dict, name: str, path: str) -> tuple[float, float, float]:
    v = _get(d, name, path)
    if type(v) is not list or len(v) != 3:
        raise DecodeError(f"{path}.{name}: expected [x, y, theta]")
    out = []
    for k, c in enumerate(v):
        t = type(c)
        if t is int:
            c = float(c)
        elif t is not float:
            raise DecodeError(f"{path}.{name}[{k}]: expected a number, got {t.__name__}")
        if c - c != 0.0:
            raise DecodeError(f"{path}.{name}[{k}]: not finite ({c!r})")
        out.append(c)
    return out[0], out[1], out[2]


def _array(d: dict, name: str, path: str, dtype: np.dtype, ndim: int, max_len: int,
           compressed: bool = False) -> np.ndarray:
    v = _get(d, name, path)
    where = f"{path}.{name}"
    if type(v) is not dict:
        raise DecodeError(f"{where}: expected an array map, got {type(v).__name__}")
    if v.get("dtype") != dtype.str:
        raise DecodeError(f"{where}: dtype {shown(v.get('dtype'))}, expected {dtype.str!r}")
    shape = v.get("shape")
    if type(shape) is not list or len(shape) != ndim:
        raise DecodeError(f"{where}: shape {shown(shape)} is not {ndim}-dimensional")
    for s in shape:
        if type(s) is not int or not 0 <= s <= max_len:
            raise DecodeError(f"{where}: shape {shown(shape)} has a size outside [0, {max_len}]")
    raw = v.get("data")
    if type(raw) is not bytes:
        raise DecodeError(f"{where}: data must be bytes, got {type(raw).__name__}")
    count = math.prod(shape)
    codec = v.get("codec")
    if codec is not None:
        if not compressed or codec != TILE_CODEC:
            raise DecodeError(f"{where}: codec {shown(codec)} not supported here")
        raw = _lz4_block(raw, count * dtype.itemsize, where)
    if len(raw) != count * dtype.itemsize:
        raise DecodeError(f"{where}: {len(raw)} data bytes do not match shape {shape} "
                          f"of {dtype.str}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def _lz4_block(block: bytes, size: int, where: str) -> bytes:
    """One LZ4 block -> its `size` bytes (at most MAX_TILE_SIZE**2 * 4: the shape was checked)."""
    try:
        raw = lz4.block.decompress(block, uncompressed_size=size)
    except lz4.block.LZ4BlockError as exc:
        raise DecodeError(f"{where}: lz4 data does not decompress ({shown(str(exc))})") from None
    if len(raw) != size:
        raise DecodeError(f"{where}: lz4 data decompresses to {len(raw)} bytes, the shape "
                          f"needs {size}")
    return raw


# ---------------------------------------------------------------------------------------
# decode: per message type


def _scan(d, path: str) -> Scan:
    if type(d) is not dict:
        raise DecodeError(f"{path}: expected a map, got {type(d).__name__}")
    stamp = _float(d, "stamp", path)
    angle_min = _float(d, "angle_min", path)
    inc = _float(d, "angle_increment", path)
    range_min = _float(d, "range_min", path)
    range_max = _float(d, "range_max", path)
    ranges = _array(d, "ranges", path, _F32, 1, MAX_BEAMS)
    n = ranges.shape[0]
    if n == 0:
        raise DecodeError(f"{path}.ranges: empty scan")
    if not inc > 0.0:
        raise DecodeError(f"{path}.angle_increment: {inc} must be > 0")
    if (n - 1) * inc > TWO_PI + _FOV_SLACK:
        raise DecodeError(f"{path}.ranges: {n} beams x angle_increment {inc} span more than "
                          "2*pi")
    if abs(angle_min) > 4.0 * math.pi:
        raise DecodeError(f"{path}.angle_min: {angle_min} outside [-4 pi, 4 pi]")
    if not range_min >= 0.0:
        raise DecodeError(f"{path}.range_min: {range_min} must be >= 0")
    if not range_max > range_min:
        raise DecodeError(f"{path}.range_max: {range_max} must be > range_min {range_min}")
    lo = ranges.min()
    hi = ranges.max()
    if not (lo >= 0.0 and hi < np.inf):  # NaN fails both comparisons
        raise DecodeError(f"{path}.ranges: values must be finite and >= 0 "
                          f"(min {lo}, max {hi})")
    mount = NO_MOUNT
    if "mount" in d:
        mount = _pose(d, "mount", path)
        if max(abs(mount[0]), abs(mount[1])) > MAX_MOUNT_OFFSET:
            raise DecodeError(f"{path}.mount: offset ({mount[0]}, {mount[1]}) m is more than "
                              f"{MAX_MOUNT_OFFSET} m from the base")
    return Scan(stamp, angle_min, inc, range_min, range_max, ranges, mount)


def _odometry(d, path: str, cls):
    return cls(_id(d, "robot_id", path), _float(d, "stamp", path), _pose(d, "pose", path))


def _registration(d, path: str) -> Registration:
    return Registration(
        robot_id=_id(d, "robot_id", path), boot_id=_id(d, "boot_id", path, _BOOT_ID),
        seq=_int(d, "seq", path, 0, MAX_SEQ), stamp=_float(d, "stamp", path),
        pose=_pose(d, "pose", path), odom=_pose(d, "odom", path),
        scan=_scan(_get(d, "scan", path), path + ".scan"),
        sent_at=_float(d, "sent_at", path, 0.0),
        floor_seq=_int(d, "floor_seq", path, 0, MAX_SEQ, 0),
        frame=_int(d, "frame", path, 0, MAX_SEQ, 0),
        match_cov=_match_cov(d, path), match_score=_match_score(d, path))


def _match_cov(d, path: str) -> tuple[float, ...]:
    """Registration.match_cov: absent (unknown), or 6 finite numbers, variances >= 0."""
    v = d.get("match_cov", _MISSING)
    if v is _MISSING:
        return ()
    if type(v) is not list or len(v) != 6:
        raise DecodeError(f"{path}.match_cov: expected 6 numbers (xx, xy, xt, yy, yt, tt)")
    out = _pose({"c": v[:3]}, "c", path + ".match_cov") + _pose({"c": v[3:]}, "c",
                                                                 path + ".match_cov")
    if out[0] < 0.0 or out[3] < 0.0 or out[5] < 0.0:
        raise DecodeError(f"{path}.match_cov: a variance is negative")
    return out


def _match_score(d, path: str) -> float:
    v = _float(d, "match_score", path, -1.0)
    if not (v == -1.0 or 0.0 <= v <= 1.0):
        raise DecodeError(f"{path}.match_score: {v} not in [0, 1] (or -1: unknown)")
    return v


def _correction(d, path: str) -> Correction:
    return Correction(_id(d, "robot_id", path), _int(d, "generation", path, 1, MAX_SEQ),
                      _pose(d, "transform", path), _pose(d, "since_start", path),
                      _int(d, "map_version", path, 0, MAX_SEQ, 0),
                      _float(d, "stamp", path, 0.0))


def _pose_scan(d, path: str) -> PoseScan:
    return PoseScan(_id(d, "robot_id", path), _pose(d, "pose", path),
                    _scan(_get(d, "scan", path), path + ".scan"))


def _raw_frames(d, path: str) -> RawFrames:
    robot_id = _id(d, "robot_id", path)
    columns = {}
    for name in ("stamps", "odom", "scans"):
        v = _get(d, name, path)
        if type(v) is not list or not 1 <= len(v) <= MAX_RAW_FRAMES:
            raise DecodeError(f"{path}.{name}: expected a list of 1..{MAX_RAW_FRAMES} frames")
        columns[name] = v
    n = len(columns["stamps"])
    if len(columns["odom"]) != n or len(columns["scans"]) != n:
        raise DecodeError(f"{path}: {n} stamps, {len(columns['odom'])} odom and "
                          f"{len(columns['scans'])} scans: one of each per frame")
    stamps = tuple(_float({"stamp": t}, "stamp", f"{path}.stamps[{k}]")
                   for k, t in enumerate(columns["stamps"]))
    odom = tuple(_pose({"pose": p}, "pose", f"{path}.odom[{k}]")
                 for k, p in enumerate(columns["odom"]))
    scans = tuple(_scan(s, f"{path}.scans[{k}]") for k, s in enumerate(columns["scans"]))
    optional = {}
    for name in RAW_FRAMES_OPTIONAL_POSES:
        v = _get(d, name, path, [])
        if type(v) is not list or len(v) not in (0, n):
            raise DecodeError(f"{path}.{name}: expected a list of one pose per frame ({n}) "
                              "or none")
        optional[name] = tuple(_pose({"pose": p}, "pose", f"{path}.{name}[{k}]")
                               for k, p in enumerate(v))
    return RawFrames(robot_id, stamps, odom, scans, **optional)


def _ack(d, path: str) -> Ack:
    return Ack(_id(d, "robot_id", path), _id(d, "boot_id", path, _BOOT_ID),
               _int(d, "seq", path, 0, MAX_SEQ), _int(d, "map_version", path, 0, MAX_SEQ, 0),
               _flag(d, "durable", path, True))


def _tile(d, path: str, tile_size: int | None) -> Tile:
    level = _int(d, "level", path, 0, 63)
    tx = _int(d, "tx", path, -MAX_TILE_INDEX, MAX_TILE_INDEX)
    ty = _int(d, "ty", path, -MAX_TILE_INDEX, MAX_TILE_INDEX)
    version = _int(d, "version", path, 0, MAX_SEQ)
    data = _array(d, "data", path, _F32, 2, MAX_TILE_SIZE, compressed=True)
    rows, cols = data.shape
    if rows != cols or rows == 0:
        raise DecodeError(f"{path}.data: shape {data.shape} is not a non-empty square")
    if tile_size is not None and rows != tile_size:
        raise DecodeError(f"{path}.data: shape {data.shape} does not match tile_size "
                          f"{tile_size}")
    if not np.isfinite(data).all():
        raise DecodeError(f"{path}.data: contains NaN or inf")
    return Tile(level, tx, ty, version, data, _int(d, "map_version", path, 0, MAX_SEQ, 0))


def _tile_batch(d, path: str, tile_size: int | None) -> TileBatch:
    level = _int(d, "level", path, 0, 63)
    v = _get(d, "tiles", path)
    if type(v) is not list or not 1 <= len(v) <= MAX_BATCH_TILES:
        raise DecodeError(f"{path}.tiles: expected a list of 1..{MAX_BATCH_TILES} tiles")
    tiles = []
    for k, body in enumerate(v):
        where = f"{path}.tiles[{k}]"
        if type(body) is not dict or body.get("t") != "Tile":
            raise DecodeError(f"{where}: expected a Tile message")
        version = body.get("v")
        if type(version) is not int or not 1 <= version <= MESSAGE_VERSIONS["Tile"]:
            raise DecodeError(f"{where}.v: Tile version {shown(version)} not supported")
        tile = _tile(body, where, tile_size)
        if tile.level != level:
            raise DecodeError(f"{where}.level: {tile.level}, the batch's is {level}")
        tiles.append(tile)
    return TileBatch(level, tuple(tiles))


def _map_meta(d, path: str) -> MapMeta:
    resolution = _float(d, "resolution", path)
    if not 1e-4 <= resolution <= 10.0:
        raise DecodeError(f"{path}.resolution: {resolution} not in [1e-4, 10] m")
    lo = _float(d, "logodds_min", path, -10.0)
    hi = _float(d, "logodds_max", path, 10.0)
    if not lo < hi:
        raise DecodeError(f"{path}.logodds_max: {hi} must be > logodds_min {lo}")
    return MapMeta(resolution=resolution, levels=_int(d, "levels", path, 1, 8),
                   tile_size=_int(d, "tile_size", path, 8, MAX_TILE_SIZE),
                   map_version=_int(d, "map_version", path, 0, MAX_SEQ),
                   logodds_min=lo, logodds_max=hi)


def _counts(d, name: str, path: str) -> dict[str, int]:
    v = _get(d, name, path, {})
    if type(v) is not dict:
        raise DecodeError(f"{path}.{name}: expected a map, got {type(v).__name__}")
    if len(v) > MAX_STATS_ENTRIES:
        raise DecodeError(f"{path}.{name}: {len(v)} entries > {MAX_STATS_ENTRIES}")
    for k, c in v.items():
        if type(k) is not str or not 0 < len(k) <= 64:
            raise DecodeError(f"{path}.{name}: key {shown(k)} is not a string of 1..64 chars")
        if type(c) is not int or not 0 <= c <= MAX_SEQ:
            raise DecodeError(f"{path}.{name}[{shown(k)}]: {shown(c)} is not an integer in "
                              f"[0, {MAX_SEQ}]")
    return dict(v)


def _stats(d, path: str) -> Stats:
    p50 = _float(d, "latency_p50_ms", path, 0.0)
    p99 = _float(d, "latency_p99_ms", path, 0.0)
    if p50 < 0 or p99 < 0:
        raise DecodeError(f"{path}.latency: negative latency ({p50}, {p99})")
    return Stats(stamp=_float(d, "stamp", path),
                 queue_depth=_int(d, "queue_depth", path, 0, MAX_SEQ),
                 registered=_counts(d, "registered", path),
                 rejected=_counts(d, "rejected", path),
                 latency_p50_ms=p50, latency_p99_ms=p99,
                 latency_excluded=_int(d, "latency_excluded", path, 0, MAX_SEQ, 0))


def _decode_body(body, expected_type, tile_size):
    if type(body) is not dict:
        raise DecodeError(f"message: expected a msgpack map, got {type(body).__name__}")
    version = body.get("v", _MISSING)
    if version is _MISSING:
        raise DecodeError("message.v: missing schema version")
    name = body.get("t")
    cls = MESSAGE_TYPES.get(name) if type(name) is str else None
    newest = MESSAGE_VERSIONS.get(name, 1) if cls is not None else 1
    if type(version) is not int or not 1 <= version <= newest:
        raise DecodeError(f"message.v: schema version {shown(version)} not supported "
                          f"(this reads {name if cls else 'a message'} 1..{newest})")
    if cls is None:
        raise DecodeError(f"message.t: unknown message type {shown(name)}")
    if expected_type is not None and cls is not expected_type:
        raise DecodeError(f"message.t: got {name}, expected {expected_type.__name__}")
    if cls is Registration:
        return _registration(body, name)
    if cls is Scan:
        return _scan(body, name)
    if cls is Odometry or cls is PoseStamped:
        return _odometry(body, name, cls)
    if cls is Ack:
        return _ack(body, name)
    if cls is Tile:
        return _tile(body, name, tile_size)
    if cls is MapMeta:
        return _map_meta(body, name)
    if cls is PoseScan:
        return _pose_scan(body, name)
    if cls is Correction:
        return _correction(body, name)
    if cls is RawFrames:
        return _raw_frames(body, name)
    if cls is TileBatch:
        return _tile_batch(body, name, tile_size)
    return _stats(body, name)


def decode(data, expected_type: type | None = None, *, tile_size: int | None = None):
    """msgpack bytes -> validated message; raises only DecodeError.

    expected_type: a message class the payload must be (e.g. Registration on a register key).
    tile_size: if given, a Tile's data (each of a TileBatch's) must be exactly
    (tile_size, tile_size).
    ``data`` may be bytes, bytearray or memoryview (e.g. ``sample.payload.to_bytes()``).
    """
    if type(data) is not bytes:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise DecodeError(f"message: expected bytes, got {type(data).__name__}")
        data = bytes(data)
    try:
        body = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises many types (ExtraData, FormatError, ValueError...)
        raise DecodeError(f"message: not valid msgpack ({type(exc).__name__}: "
                          f"{shown(str(exc))})") from None
    try:
        return _decode_body(body, expected_type, tile_size)
    except DecodeError:
        raise
    except Exception as exc:  # the boundary: nothing but DecodeError may escape
        raise DecodeError(f"message: invalid ({type(exc).__name__}: {shown(str(exc))})") from None


_TILE_VERSION = MESSAGE_VERSIONS["Tile"]


def decode_tile(data, *, tile_size: int | None = None) -> Tile:
    """decode(data, Tile, tile_size=tile_size): the same Tile, or the same DecodeError. A
    Tile as encode_tile writes it (the newest version, lz4 data) is checked here field by
    field in one pass; anything else (an older version, a missing or wrong field, bad
    msgpack) goes through `decode`, so every error comes from decode's own rules.
    Why: an agent decodes tiles every frame, where the number of calls costs more than
    their work."""
    if type(data) is bytes:
        try:
            body = msgpack.unpackb(data, raw=False, strict_map_key=True)
        except Exception:  # msgpack raises many types; decode below names the problem
            body = None
        if type(body) is dict:
            tile = _tile_well_formed(body, tile_size)
            if tile is not None:
                return tile
    return decode(data, Tile, tile_size=tile_size)


def _tile_well_formed(body: dict, tile_size: int | None) -> Tile | None:
    """The Tile of a decoded body if every one of decode's rules for it holds (a Tile of
    the newest version with lz4 data), else None (decode then says why)."""
    get = body.get
    v, level, tx, ty = get("v"), get("level"), get("tx"), get("ty")
    version, map_version, arr = get("version"), get("map_version", 0), get("data")
    if not (type(v) is int and v == _TILE_VERSION and get("t") == "Tile"
            and type(level) is int and 0 <= level <= 63
            and type(tx) is int and -MAX_TILE_INDEX <= tx <= MAX_TILE_INDEX
            and type(ty) is int and -MAX_TILE_INDEX <= ty <= MAX_TILE_INDEX
            and type(version) is int and 0 <= version <= MAX_SEQ
            and type(map_version) is int and 0 <= map_version <= MAX_SEQ
            and type(arr) is dict and arr.get("codec") == TILE_CODEC
            and arr.get("dtype") == _F32.str):
        return None
    shape, block = arr.get("shape"), arr.get("data")
    if not (type(shape) is list and len(shape) == 2 and type(block) is bytes):
        return None
    rows, cols = shape
    if not (type(rows) is int and rows == cols and type(cols) is int
            and 1 <= rows <= MAX_TILE_SIZE and (tile_size is None or rows == tile_size)):
        return None
    size = rows * rows * 4
    try:
        raw = lz4.block.decompress(block, uncompressed_size=size)
    except lz4.block.LZ4BlockError:
        return None
    if len(raw) != size:
        return None
    tile_data = np.frombuffer(raw, dtype=_F32).reshape(rows, rows)
    # every value is finite if the sum of their squares is: a NaN or an inf makes it NaN or
    # inf (squares are >= 0, so no inf - inf). A finite sum that overflows (values beyond
    # 1e19) goes to decode, which takes it. One BLAS call and no temporary array
    flat = tile_data.reshape(-1)
    if not flat.dot(flat) < math.inf:
        return None
    return Tile(level, tx, ty, version, tile_data, map_version)


def decode_for_key(key: str, data, *, tile_size: int | None = None) -> tuple[ParsedKey, object]:
    """Decode a payload received on ``key``: the key must be an mrmap key, the payload the type
    that key carries, its robot_id the key's robot (a Tile's level/tx/ty the key's, a
    TileBatch's level the key's). Returns (parsed key, message); raises only
    DecodeError."""
    try:
        parsed = parse_key(str(key))
    except KeyExprError as exc:
        raise DecodeError(f"key: {shown(str(exc))}") from None
    expected = KIND_TYPES.get(parsed.kind)
    if expected is None:
        raise DecodeError(f"key {shown(key)}: {parsed.kind.name} keys carry no message")
    msg = decode(data, expected, tile_size=tile_size)
    fields = parsed.fields
    robot_id = fields.get("robot_id")
    if robot_id is not None and hasattr(msg, "robot_id") and msg.robot_id != robot_id:
        raise DecodeError(f"{expected.__name__}.robot_id: {msg.robot_id!r} does not match key "
                          f"{shown(key)}")
    if expected is Tile and (msg.level, msg.tx, msg.ty) != (fields["level"], fields["tx"],
                                                             fields["ty"]):
        raise DecodeError(f"Tile: level/tx/ty ({msg.level}, {msg.tx}, {msg.ty}) do not match "
                          f"key {shown(key)}")
    if expected is TileBatch and msg.level != fields["level"]:
        raise DecodeError(f"TileBatch: level {msg.level} does not match key {shown(key)}")
    return parsed, msg
