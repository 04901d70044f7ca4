"""docs/protocol.md and tests/data/vectors/, generated from protocol/ so that they cannot
drift from the code: the key table from `protocol.keys`, the payload of each key from
`protocol.codec.KIND_TYPES`, every message's fields from its dataclass (names, types,
defaults) with their units and frames from FIELD_DOCS (a test fails when a field has no
entry), the validation rules from the codec's docstring, the ROS 2 mapping from
`protocol.rmw_zenoh`'s.

``python -m mrmap.protocol.docgen`` rewrites docs/protocol.md and the vectors; ``--check`` exits 1
when either differs from what is committed.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from . import codec, keys, rmw_zenoh
from .messages import (
    MESSAGE_VERSIONS,
    SCHEMA_VERSION,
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

ROOT = Path(__file__).resolve().parents[1]
DOC_PATH = ROOT / "docs" / "protocol.md"
VECTORS_DIR = ROOT / "tests" / "data" / "vectors"

# key kind -> (publisher -> subscribers, what it carries); the key itself comes from keys.py
KEY_DOCS = {
    keys.KeyKind.REGISTER: ("agent -> center", "a scan to write into the shared map at its "
                                               "optimized pose (reliable, in seq order)"),
    keys.KeyKind.ACK: ("center -> agent", "highest contiguous seq durably applied per boot; "
                                          "durable=false: an applied notice (see below)"),
    keys.KeyKind.POSE: ("agent -> anyone", "the robot's optimized pose, one per scan"),
    keys.KeyKind.TRUTH: ("simulator -> anyone", "ground truth pose (simulation only)"),
    keys.KeyKind.LAST: ("center queryable", "reply: the robot's last applied Registration "
                                            "(none: never registered); where a restarted "
                                            "agent resumes"),
    keys.KeyKind.RAW_SCAN: ("driver -> agent", "the robot's laser scans (a hardware driver or "
                                               "`mrmap sim-robot`)"),
    keys.KeyKind.RAW_ODOM: ("driver -> agent", "the robot's wheel odometry, any rate; each "
                                               "scan takes the odometry at its stamp"),
    keys.KeyKind.RAW_FRAMES: ("agent -> recorders", "an agent's simulated or logged raw "
                                                   "scans and odometry, with each frame's "
                                                   "pose and truth, several frames a put, "
                                                   "sent only while a recorder is up"),
    keys.KeyKind.MAP_META: ("center -> all", "the map's geometry and version"),
    keys.KeyKind.TILE: ("center -> agents", "one changed map tile (and, as a queryable "
                                            "`map/**` reply, every current tile)"),
    keys.KeyKind.VIEW_TILES: ("center -> viewers", "the finest tiles again: every tile "
                                                   "changed in a 0.2 s period, newest "
                                                   "version, in one put; sent only while an "
                                                   "observer subscribes (agents: `map/tile`)"),
    keys.KeyKind.CENTER_STATS: ("center -> all", "queue depth, registered / rejected counts, "
                                                 "latency percentiles"),
    keys.KeyKind.ALIVE_CENTER: ("center", "liveliness token (no payload): the center is up"),
    keys.KeyKind.ALIVE_ROBOT: ("agent", "liveliness token (no payload): the robot's agent is "
                                        "up"),
    keys.KeyKind.SCAN: ("agent -> viewers", "the robot's latest scan at its optimized pose, "
                                            "rate-limited, every k-th beam (at most 360), sent "
                                            "only while a viewer is up"),
    keys.KeyKind.CORRECTION: ("center -> agent", "a loop closure moved the robot's map frame: "
                                                 "the agent continues in the new frame and "
                                                 "tags its registrations with it (reliable)"),
    keys.KeyKind.ALIVE_VIEWER: ("viewer", "liveliness token (no payload): a viewer is up, so "
                                          "agents send robot/<id>/scan"),
    keys.KeyKind.ALIVE_RECORDER: ("recorder", "liveliness token (no payload): a recorder is "
                                              "up, so in-process simulated robots publish "
                                              "their raw scans and odometry"),
}

_POSE = "[x, y, theta] float64: m, m, rad (CCW from +x)"
# (message, field) -> (units / frame, meaning)
FIELD_DOCS = {
    (Scan, "stamp"): ("s", "sensor time of the scan (the driver's clock)"),
    (Scan, "angle_min"): ("rad", "angle of beam 0 in the sensor frame (CCW from +x)"),
    (Scan, "angle_increment"): ("rad", "angle between beams, > 0"),
    (Scan, "range_min"): ("m", "a reading below it is invalid"),
    (Scan, "range_max"): ("m", "a reading at or above it is a no-hit beam"),
    (Scan, "ranges"): ("m, float32 array [beams]", "beam k at angle_min + k * "
                                                  "angle_increment"),
    (Scan, "mount"): (_POSE, "the sensor frame's pose in the robot's base frame; omitted = "
                             "[0, 0, 0]"),
    (Odometry, "robot_id"): ("", "the robot"),
    (Odometry, "stamp"): ("s", "time of the pose (same clock as the scans)"),
    (Odometry, "pose"): (_POSE, "integrated wheel odometry in the odometry frame"),
    (RawFrames, "robot_id"): ("", "the robot"),
    (RawFrames, "stamps"): ("s", "each frame's sensor time, oldest first"),
    (RawFrames, "odom"): (_POSE + ", one per frame", "each frame's wheel odometry in the "
                                                     "odometry frame"),
    (RawFrames, "scans"): ("Scan maps (no v / t), one per frame", "each frame's scan"),
    (RawFrames, "poses"): (_POSE + ", one per frame or none", "each frame's optimized pose "
                                                             "in the map frame (a recorder's "
                                                             "/pose); omitted = none"),
    (RawFrames, "truth"): (_POSE + ", one per frame or none", "each frame's true pose in "
                                                             "simulation (a recorder's "
                                                             "/truth); omitted = none"),
    (PoseScan, "robot_id"): ("", "the robot"),
    (PoseScan, "pose"): (_POSE, "the optimized pose in the map frame the scan was taken at"),
    (PoseScan, "scan"): ("Scan map", "the scan"),
    (PoseStamped, "robot_id"): ("", "the robot"),
    (PoseStamped, "stamp"): ("s", "sensor time of the scan it belongs to"),
    (PoseStamped, "pose"): (_POSE, "pose in the map frame"),
    (Registration, "robot_id"): ("", "the robot"),
    (Registration, "boot_id"): ("", "the agent's boot (a restart resends under its old id)"),
    (Registration, "seq"): ("", "0, 1, 2, ... per (robot, boot), no gaps"),
    (Registration, "stamp"): ("s", "the scan's sensor time"),
    (Registration, "pose"): (_POSE, "the optimized pose in the map frame"),
    (Registration, "odom"): (_POSE, "the odometry pose at the scan"),
    (Registration, "scan"): ("Scan map (no v / t)", "the scan to register"),
    (Registration, "sent_at"): ("s, Unix time", "the sender's wall clock at capture (latency)"),
    (Registration, "floor_seq"): ("", "the sender holds no seq below it any more (its full "
                                      "outbox dropped them): skip ahead to it"),
    (Registration, "frame"): ("", "corrections the sender had applied when it estimated "
                                  "pose: the map frame of pose (0: its starting frame)"),
    (Registration, "match_cov"): ("m^2, m rad, rad^2; map frame", "the match's covariance "
                                  "(xx, xy, xt, yy, yt, tt; Hector: sigma^2 H^-1); "
                                  "omitted = unknown; weighs the chain edge"),
    (Registration, "match_score"): ("0..1", "mean endpoint occupancy of the match; omitted "
                                    "(-1) = unknown"),
    (Correction, "robot_id"): ("", "the robot"),
    (Correction, "generation"): ("", "1, 2, ... per robot: the frame this correction leads to"),
    (Correction, "transform"): (_POSE, "maps a pose p of frame generation-1 to transform (+) p"),
    (Correction, "since_start"): (_POSE, "maps a pose of frame 0 into frame generation"),
    (Correction, "map_version"): ("", "the center's map version once the re-rendered tiles "
                                      "were in: a Tile with map_version >= it is drawn in "
                                      "the new frame"),
    (Correction, "stamp"): ("s, Unix time", "the center's clock when sent"),
    (Ack, "robot_id"): ("", "the robot"),
    (Ack, "boot_id"): ("", "the boot acknowledged"),
    (Ack, "seq"): ("", "highest contiguous seq applied (and, durable, logged)"),
    (Ack, "map_version"): ("", "the center's map version once seq was applied (0: unknown)"),
    (Ack, "durable"): ("", "true: written to the center's log; false: applied notice only"),
    (Tile, "level"): ("", "resolution level; cells of resolution * 2**level m"),
    (Tile, "tx"): ("", "tile column: cells i in [tx*T, (tx+1)*T)"),
    (Tile, "ty"): ("", "tile row: cells j in [ty*T, (ty+1)*T)"),
    (Tile, "version"): ("", "increases with every change of this tile"),
    (Tile, "data"): ("log-odds, float32 array [T, T]", "row = cell y, column = cell x; 0 "
                                                      "unknown, > 0 occupied"),
    (Tile, "map_version"): ("", "registrations applied when the tile was sent (0: unknown)"),
    (TileBatch, "level"): ("", "the resolution level of every tile in it"),
    (TileBatch, "tiles"): ("Tile messages (each with its v / t)", "the tiles changed in the "
                                                                  "period, each once, at its "
                                                                  "newest version"),
    (MapMeta, "resolution"): ("m", "finest cell side"),
    (MapMeta, "levels"): ("", "resolution levels"),
    (MapMeta, "tile_size"): ("cells", "tile side T at every level"),
    (MapMeta, "map_version"): ("", "registrations applied"),
    (MapMeta, "logodds_min"): ("log-odds", "clamp"),
    (MapMeta, "logodds_max"): ("log-odds", "clamp"),
    (Stats, "stamp"): ("s, Unix time", "when"),
    (Stats, "queue_depth"): ("", "registrations waiting for the writer"),
    (Stats, "registered"): ("map robot -> count", "applied per robot"),
    (Stats, "rejected"): ("map robot -> count", "refused per robot"),
    (Stats, "latency_p50_ms"): ("ms", "capture -> applied, median"),
    (Stats, "latency_p99_ms"): ("ms", "capture -> applied, 99th percentile"),
    (Stats, "latency_excluded"): ("", "registrations left out of the percentiles: a "
                                      "disagreeing clock made their latency negative or "
                                      "absurd"),
}

_WIRE_TYPES = {"float": "float64", "int": "int", "str": "string", "bool": "bool",
               "Pose2": "[float64 x3]", "np.ndarray": "array map", "Scan": "map",
               "dict[str, int]": "map str -> int", "tuple[float, ...]": "[float64]",
               "tuple[Pose2, ...]": "[[float64 x3]]", "tuple[Scan, ...]": "[map]",
               "tuple[Tile, ...]": "[Tile map]"}

_EXAMPLE_KEYS = {
    keys.KeyKind.REGISTER: keys.register_key("default", "r0"),
    keys.KeyKind.ACK: keys.ack_key("default", "r0"),
    keys.KeyKind.POSE: keys.pose_key("default", "r0"),
    keys.KeyKind.TRUTH: keys.truth_key("default", "r0"),
    keys.KeyKind.LAST: keys.last_key("default", "r0"),
    keys.KeyKind.RAW_SCAN: keys.raw_scan_key("default", "r0"),
    keys.KeyKind.RAW_ODOM: keys.raw_odom_key("default", "r0"),
    keys.KeyKind.RAW_FRAMES: keys.raw_frames_key("default", "r0"),
    keys.KeyKind.MAP_META: keys.map_meta_key("default"),
    keys.KeyKind.TILE: keys.tile_key("default", 0, -3, 12),
    keys.KeyKind.VIEW_TILES: keys.view_tiles_key("default", 0),
    keys.KeyKind.CENTER_STATS: keys.center_stats_key("default"),
    keys.KeyKind.ALIVE_CENTER: keys.alive_center_key("default"),
    keys.KeyKind.ALIVE_ROBOT: keys.alive_robot_key("default", "r0"),
    keys.KeyKind.SCAN: keys.scan_key("default", "r0"),
    keys.KeyKind.CORRECTION: keys.correction_key("default", "r0"),
    keys.KeyKind.ALIVE_VIEWER: keys.alive_viewer_key("default", "viewer-1"),
    keys.KeyKind.ALIVE_RECORDER: keys.alive_recorder_key("default", "recorder-1"),
}

PROTOCOL_RULES = """\
## Delivery and exactly-once registration

* Every process opens one Zenoh 1.x session. A robot's agent publishes Registrations on
  `robot/<id>/register` with seq 0, 1, 2, ... per boot (a fresh `boot_id` each start) and keeps
  each one in a durable outbox until it is acknowledged.
* The center applies each (robot, boot, seq) at most once and in seq order: a seq it has applied
  is a duplicate (dropped, acked again), a seq beyond the next one is a gap (refused; the agent
  resends from its oldest unacknowledged). It appends each applied registration to its
  write-ahead log before it acks.
* Acks on `robot/<id>/ack` carry the highest contiguous seq applied for that boot. `durable:
  false` is an *applied notice*, sent before the tiles of the batch that applied seq: a Tile
  with `map_version >= ack.map_version` already holds it. `durable: true` (the default) means
  the log is fsynced: the agent may forget everything up to seq.
* The agent resends everything unacknowledged, in order, after an ack timeout, a reconnect or
  when the center's liveliness token `alive/center` comes back; after its own restart it
  resends its outbox under the original boot ids.
* A full outbox drops its oldest registrations and says so with `floor_seq`: the center may
  skip that boot's stream forward to it instead of waiting for the missing seqs.
* A restarted agent asks `robot/<id>/last` (a Zenoh query) for its last applied Registration
  and resumes from the newer of that one and its outbox's newest.

## Versioning

Every message carries `"v"`, its type's version: protocol version %(version)d writes
%(versions)s. A decoder reads every version from 1 to its type's and refuses any other.
Within a version, a new field always has a default and is optional on the wire (an older
sender omits it, an older receiver ignores it): unknown fields are ignored, missing optional
fields take their default. `Scan.mount` was added that way: a scan without it is a laser at
the base. A change that an older receiver could misread moves that type's `v` up to the new
protocol version; the other types keep theirs, so older receivers go on reading them.
Protocol 2: Tile version 2 (its data lz4-compressed, `"codec": "lz4"`); a protocol-1
receiver refuses such a Tile by its `v` instead of misreading it, and a protocol-2 decoder
still reads Tile version 1 (raw data; the `tile_v1` vector).
"""


def _type_name(f: dataclasses.Field) -> str:
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    t = t.split("=")[0].strip()
    return _WIRE_TYPES.get(t, t)


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        v = f.default
        return json.dumps(list(v) if isinstance(v, tuple) else v)
    if f.default_factory is not dataclasses.MISSING:
        return json.dumps(f.default_factory())
    return "required"


def message_table(cls) -> str:
    rows = [f"### {cls.__name__}", "", " ".join((cls.__doc__ or "").split()), "",
            "| field | type | default | units / frame | meaning |",
            "|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        units, meaning = FIELD_DOCS[(cls, f.name)]
        rows.append(f"| `{f.name}` | {_type_name(f)} | {_default(f)} | {units} | {meaning} |")
    return "\n".join(rows)


def key_table() -> str:
    rows = ["| key (example) | payload | direction | what |", "|---|---|---|---|"]
    for kind in keys.KeyKind:
        direction, what = KEY_DOCS[kind]
        payload = codec.KIND_TYPES.get(kind)
        name = payload.__name__ if payload else ("Registration (query reply)"
                                                 if kind is keys.KeyKind.LAST else "-")
        rows.append(f"| `{_EXAMPLE_KEYS[kind]}` | {name} | {direction} | {what} |")
    return "\n".join(rows)


def render() -> str:
    """The whole of docs/protocol.md."""
    messages = (Scan, Odometry, PoseStamped, Registration, Ack, Tile, TileBatch, MapMeta,
                Stats, Correction, RawFrames)
    parts = [
        "# mrmap wire protocol",
        "",
        "_Generated by `python -m mrmap.protocol.docgen` from `protocol/` (keys.py, messages.py, "
        "codec.py, rmw_zenoh.py); do not edit by hand._",
        "",
        "Everything a robot driver, an agent or a map consumer in another language needs: "
        "the Zenoh key space, the payload of every key (msgpack), the rules of delivery and "
        "versioning, and byte-exact test vectors in `tests/data/vectors/`.",
        "",
        "## Keys",
        "",
        " ".join(keys.__doc__.split("=====")[0].split()),
        "",
        key_table(),
        "",
        "## Encoding",
        "",
        codec.__doc__.strip(),
        "",
        f"Limits: MAX_BEAMS = {codec.MAX_BEAMS}, MAX_TILE_SIZE = {codec.MAX_TILE_SIZE}, "
        f"MAX_STATS_ENTRIES = {codec.MAX_STATS_ENTRIES}, MAX_MOUNT_OFFSET = "
        f"{codec.MAX_MOUNT_OFFSET} m.",
        "",
        "## Messages",
        "",
        f"Protocol version {SCHEMA_VERSION}. Frames: the map frame (x right, y up, theta "
        "counter-clockwise from +x); the odometry frame of each robot; the sensor frame of a "
        "scan (its `mount` in the robot's base frame).",
        "",
        "\n\n".join(message_table(cls) for cls in messages),
        "",
        PROTOCOL_RULES % {"version": SCHEMA_VERSION, "versions": ", ".join(
            f"{name} {v}" for name, v in MESSAGE_VERSIONS.items())},
        "## ROS 2 (rmw_zenoh)",
        "",
        "`mrmap agent --source ros2` reads a ROS 2 robot's topics and `mrmap center --ros2` "
        "publishes /map, /map_metadata, /<robot>/pose and /tf the way ROS 2's Zenoh "
        "middleware does:",
        "",
        rmw_zenoh.__doc__.strip(),
        "",
        "## Test vectors",
        "",
        "`tests/data/vectors/<name>.msgpack` holds the exact bytes of a message and "
        "`<name>.json` its reading: `{\"key\", \"type\", \"fields\"}` with arrays as "
        "`{\"dtype\", \"shape\", \"values\"}` (every value exact in JSON), or, for a payload a "
        "decoder must refuse, `{\"type\", \"error\"}` with a phrase of the error; "
        "`\"read_only\": true` marks an older version's bytes that a decoder must still read "
        "(an encoder writes the current version instead). A decoder "
        "passes when it reads each valid vector to its fields and refuses each bad one; an "
        "encoder when it writes the fields to the same bytes (fields in the order listed "
        "above, `v` and `t` first, msgpack's smallest encodings, floats as float64; a "
        "Tile's lz4 block as python-lz4's `lz4.block.compress(raw, store_size=False)` "
        "writes it: another LZ4 compressor may write other valid blocks, so compare a "
        "Tile's data decompressed).",
        "",
    ]
    return "\n".join(parts)


# ---------------------------------------------------------------------------------------
# test vectors


def to_reading(value):
    """A decoded message (or field) as JSON-ready data."""
    if dataclasses.is_dataclass(value):
        return {f.name: to_reading(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return {"dtype": value.dtype.str, "shape": list(value.shape),
                "values": value.reshape(-1).tolist()}
    if isinstance(value, tuple):
        return [to_reading(v) for v in value]
    if isinstance(value, dict):
        return {k: to_reading(v) for k, v in value.items()}
    return value


def from_reading(cls, fields: dict):
    """The message of a reading (the inverse of to_reading)."""
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in fields:
            continue
        v = fields[f.name]
        if isinstance(v, dict) and "dtype" in v:
            v = np.array(v["values"], dtype=np.dtype(v["dtype"])).reshape(v["shape"])
        elif f.name == "scan":
            v = from_reading(Scan, v)
        elif f.name == "scans":
            v = tuple(from_reading(Scan, s) for s in v)
        elif f.name == "tiles":
            v = tuple(from_reading(Tile, t) for t in v)
        elif f.name in ("odom", "poses", "truth") and v and isinstance(v[0], list):
            # RawFrames: a pose per frame
            v = tuple(tuple(p) for p in v)
        elif isinstance(v, list):
            v = tuple(v)
        kwargs[f.name] = v
    return cls(**kwargs)


def _f32(values, shape=None) -> np.ndarray:
    a = np.array(values, dtype=np.float32)
    return a.reshape(shape) if shape else a


def example_messages() -> dict[str, tuple[str, object]]:
    """name -> (key, message): one of each type; values exact in float32 and JSON."""
    scan = Scan(1700000000.5, -1.5625, 0.25, 0.0625, 30.0,
                _f32([1.0, 2.5, 30.0, 0.0, 12.125]))
    mounted = dataclasses.replace(scan, mount=(0.25, -0.125, 0.5))
    tile = np.zeros((8, 8), dtype=np.float32)
    tile[2, 3], tile[5, 1] = 2.5, -0.75
    return {
        "scan": (keys.raw_scan_key("default", "r0"), scan),
        "scan_mounted": (keys.raw_scan_key("default", "r0"), mounted),
        "odometry": (keys.raw_odom_key("default", "r0"),
                     Odometry("r0", 1700000000.5, (1.5, -2.25, 0.75))),
        "pose": (keys.pose_key("default", "r0"),
                 PoseStamped("r0", 1700000000.5, (10.0, 4.5, -3.0))),
        "pose_scan": (keys.scan_key("default", "r0"), PoseScan("r0", (10.0, 4.5, -3.0), scan)),
        "registration": (keys.register_key("default", "r0"),
                         Registration("r0", "boot-1", 41, 1700000000.5, (10.0, 4.5, -3.0),
                                      (1.5, -2.25, 0.75), mounted, sent_at=1700000000.75,
                                      floor_seq=3)),
        "registration_in_frame": (keys.register_key("default", "r0"),
                                  Registration("r0", "boot-1", 42, 1700000000.75,
                                               (10.5, 4.5, -3.0), (1.5, -2.25, 0.75), scan,
                                               frame=2)),
        "registration_with_match": (keys.register_key("default", "r0"),
                                    Registration("r0", "boot-1", 43, 1700000001.0,
                                                 (10.5, 4.75, -3.0), (1.5, -2.0, 0.75), scan,
                                                 match_cov=(1.5e-5, -2.5e-6, 1.0e-6, 9.0e-6,
                                                            5.0e-7, 1.25e-6),
                                                 match_score=0.875)),
        "correction": (keys.correction_key("default", "r0"),
                       Correction("r0", 2, (0.25, -0.5, 0.125), (0.5, -0.75, 0.25), 980,
                                  1700000002.5)),
        "ack": (keys.ack_key("default", "r0"), Ack("r0", "boot-1", 41, 977, True)),
        "applied_notice": (keys.ack_key("default", "r0"), Ack("r0", "boot-1", 42, 978, False)),
        "tile": (keys.tile_key("default", 0, -3, 12), Tile(0, -3, 12, 7, tile, 977)),
        "tile_batch": (keys.view_tiles_key("default", 0),
                       TileBatch(0, (Tile(0, -3, 12, 7, tile, 977),
                                     Tile(0, -2, 12, 3, tile * 2.0, 976)))),
        "map_meta": (keys.map_meta_key("default"), MapMeta(0.05, 3, 64, 977)),
        "raw_frames": (keys.raw_frames_key("default", "r0"),
                       RawFrames("r0", (1700000000.5, 1700000000.75),
                                 ((1.5, -2.25, 0.75), (1.625, -2.25, 0.8125)),
                                 (scan, dataclasses.replace(scan, stamp=1700000000.75)))),
        "raw_frames_with_poses": (keys.raw_frames_key("default", "r0"),
                                  RawFrames("r0", (1700000000.5, 1700000000.75),
                                            ((1.5, -2.25, 0.75), (1.625, -2.25, 0.8125)),
                                            (scan, dataclasses.replace(scan,
                                                                       stamp=1700000000.75)),
                                            ((3.0, 4.5, 0.25), (3.125, 4.5, 0.3125)),
                                            ((3.0625, 4.5, 0.25), (3.1875, 4.5, 0.3125)))),
        "stats": (keys.center_stats_key("default"),
                  Stats(1700000001.0, 2, {"r0": 41, "r1": 7}, {"r1": 1}, 6.5, 15.25)),
    }


def older_version_messages() -> dict[str, tuple[str, object]]:
    """name -> (key, message) written in an older version a decoder still reads: the tile
    with raw data (Tile version 1, every protocol-1 center's)."""
    return {"tile_v1": example_messages()["tile"]}


def bad_payloads() -> dict[str, tuple[str, bytes, str]]:
    """name -> (type, payload a decoder must refuse, a phrase of the error)."""
    import msgpack

    def scan_with(**changes):
        body = {"v": MESSAGE_VERSIONS["Scan"], "t": "Scan", "stamp": 1.0, "angle_min": 0.0,
                "angle_increment": 0.25, "range_min": 0.0625, "range_max": 30.0,
                "ranges": {"dtype": "<f4", "shape": [2],
                           "data": np.array([1.0, 2.0], dtype="<f4").tobytes()}}
        body.update(changes)
        return msgpack.packb(body, use_bin_type=True)

    return {
        "bad_version": ("Scan", scan_with(v=MESSAGE_VERSIONS["Scan"] + 1), "schema version"),
        "bad_nan_range": ("Scan", scan_with(ranges={
            "dtype": "<f4", "shape": [2],
            "data": np.array([1.0, np.nan], dtype="<f4").tobytes()}), "finite"),
        "bad_short_data": ("Scan", scan_with(ranges={"dtype": "<f4", "shape": [3],
                                                     "data": b"\x00" * 8}),
                           "do not match shape"),
        "bad_mount": ("Scan", scan_with(mount=[0.0, 1.0]), "mount"),
    }


def write_vectors(directory: Path = VECTORS_DIR) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, (key, msg) in example_messages().items():
        (directory / f"{name}.msgpack").write_bytes(codec.encode(msg))
        reading = {"key": key, "type": type(msg).__name__, "fields": to_reading(msg)}
        (directory / f"{name}.json").write_text(json.dumps(reading, indent=1) + "\n")
        written += [directory / f"{name}.msgpack", directory / f"{name}.json"]
    for name, (key, msg) in older_version_messages().items():
        (directory / f"{name}.msgpack").write_bytes(codec.encode(msg, compress_tiles=False))
        reading = {"key": key, "type": type(msg).__name__, "read_only": True,
                   "fields": to_reading(msg)}
        (directory / f"{name}.json").write_text(json.dumps(reading, indent=1) + "\n")
        written += [directory / f"{name}.msgpack", directory / f"{name}.json"]
    for name, (type_name, payload, error) in bad_payloads().items():
        (directory / f"{name}.msgpack").write_bytes(payload)
        (directory / f"{name}.json").write_text(
            json.dumps({"type": type_name, "error": error}, indent=1) + "\n")
        written += [directory / f"{name}.msgpack", directory / f"{name}.json"]
    return written


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv == ["--check"]:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            fresh = write_vectors(Path(tmp))
            stale = [p.name for p in fresh
                     if not (VECTORS_DIR / p.name).is_file()
                     or (VECTORS_DIR / p.name).read_bytes() != p.read_bytes()]
        if not DOC_PATH.is_file() or DOC_PATH.read_text() != render():
            stale.append(str(DOC_PATH))
        if stale:
            print(f"mrmap.protocol.docgen: out of date: {', '.join(stale)}; run python -m "
                  "mrmap.protocol.docgen", file=sys.stderr)
            return 1
        return 0
    if argv:
        print("usage: python -m mrmap.protocol.docgen [--check]", file=sys.stderr)
        return 2
    DOC_PATH.parent.mkdir(parents=True, exist_ok=True)
    DOC_PATH.write_text(render())
    write_vectors()
    return 0


if __name__ == "__main__":
    sys.exit(main())
