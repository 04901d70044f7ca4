"""Every Zenoh key of docs/design.md's key table, built and parsed in one place.

All keys live under ``mrmap/<fleet>/`` (fleet default "default"). Fleet and robot ids match
``[A-Za-z0-9_-]{1,32}``, so no id can inject ``/``, ``*``, ``$``, ``?``, ``#`` or anything else
Zenoh treats specially. Tile indices are signed decimal integers in canonical form.

=========================================  ==================
key                                        KeyKind
=========================================  ==================
mrmap/<fleet>/robot/<id>/register          REGISTER
mrmap/<fleet>/robot/<id>/pose              POSE
mrmap/<fleet>/robot/<id>/ack               ACK
mrmap/<fleet>/robot/<id>/truth             TRUTH
mrmap/<fleet>/robot/<id>/last              LAST           (queryable: last registered)
mrmap/<fleet>/robot/<id>/raw/scan          RAW_SCAN
mrmap/<fleet>/robot/<id>/raw/odom          RAW_ODOM
mrmap/<fleet>/robot/<id>/raw/frames        RAW_FRAMES     (batched raw, only while a recorder is)
mrmap/<fleet>/robot/<id>/scan              SCAN           (rate-limited, only while a viewer is)
mrmap/<fleet>/robot/<id>/correction        CORRECTION     (center -> agent: loop closure)
mrmap/<fleet>/map/meta                     MAP_META
mrmap/<fleet>/map/tile/<level>/<tx>/<ty>   TILE
mrmap/<fleet>/view/tiles/<level>          VIEW_TILES     (a period's changed tiles, one put)
mrmap/<fleet>/center/stats                 CENTER_STATS
mrmap/<fleet>/alive/center                 ALIVE_CENTER   (liveliness token)
mrmap/<fleet>/alive/robot/<id>             ALIVE_ROBOT    (liveliness token)
mrmap/<fleet>/alive/viewer/<id>            ALIVE_VIEWER   (liveliness token: send scans)
mrmap/<fleet>/alive/recorder/<id>          ALIVE_RECORDER (token: in-process sims send raw)
=========================================  ==================
"""

from __future__ import annotations

import re
from enum import Enum
from typing import NamedTuple

from .errors import KeyExprError

ROOT = "mrmap"
DEFAULT_FLEET = "default"
MAX_LEVEL = 63
MAX_TILE_INDEX = 2**31 - 1

_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
_INT = re.compile(r"-?(0|[1-9][0-9]{0,9})")


class KeyKind(Enum):
    REGISTER = "register"
    POSE = "pose"
    ACK = "ack"
    TRUTH = "truth"
    LAST = "last"  # the center's queryable: this robot's last applied Registration
    RAW_SCAN = "raw/scan"
    RAW_ODOM = "raw/odom"
    RAW_FRAMES = "raw/frames"  # an in-process sensor's raw frames, batched, for recorders
    SCAN = "scan"  # a scan at its optimized pose, for viewers (PoseScan)
    CORRECTION = "correction"  # center -> agent: its map frame moved (Correction)
    MAP_META = "map/meta"
    TILE = "map/tile"
    VIEW_TILES = "view/tiles"  # center -> observers: a period's changed tiles (TileBatch)
    CENTER_STATS = "center/stats"
    ALIVE_CENTER = "alive/center"
    ALIVE_ROBOT = "alive/robot"
    ALIVE_VIEWER = "alive/viewer"
    ALIVE_RECORDER = "alive/recorder"


# kinds of the form robot/<id>/<suffix>
ROBOT_KINDS = (KeyKind.REGISTER, KeyKind.POSE, KeyKind.ACK, KeyKind.TRUTH, KeyKind.RAW_SCAN,
               KeyKind.RAW_ODOM, KeyKind.LAST, KeyKind.SCAN, KeyKind.CORRECTION,
               KeyKind.RAW_FRAMES)
_ROBOT_SUFFIX = {k.value: k for k in ROBOT_KINDS}


class ParsedKey(NamedTuple):
    """What `parse_key` returns; unpacks as ``kind, fields``.

    fields: always "fleet"; "robot_id" for robot and alive/robot keys; "level", "tx", "ty"
    (ints) for tiles; "level" for view/tiles."""

    kind: KeyKind
    fields: dict


def check_id(value, what: str = "robot id") -> str:
    """Return value if it is a valid fleet/robot id, else raise KeyExprError naming it."""
    if not isinstance(value, str) or not _ID.fullmatch(value):
        raise KeyExprError(f"{what} {value!r} must match [A-Za-z0-9_-]{{1,32}}")
    return value


def _check_int(value, what: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise KeyExprError(f"{what} {value!r} must be an integer in [{lo}, {hi}]")
    return value


def fleet_prefix(fleet: str = DEFAULT_FLEET) -> str:
    return f"{ROOT}/{check_id(fleet, 'fleet id')}"


def robot_key(fleet: str, robot_id: str, kind: KeyKind) -> str:
    """The key of one robot's topic (kind one of ROBOT_KINDS)."""
    if kind not in ROBOT_KINDS:
        raise KeyExprError(f"key kind {kind!r} is not a robot/<id>/... key")
    return f"{fleet_prefix(fleet)}/robot/{check_id(robot_id)}/{kind.value}"


def robots_wildcard_key(fleet: str, kind: KeyKind) -> str:
    """Subscribe key for one topic of every robot, e.g. ``mrmap/default/robot/*/register``."""
    if kind not in ROBOT_KINDS:
        raise KeyExprError(f"key kind {kind!r} is not a robot/<id>/... key")
    return f"{fleet_prefix(fleet)}/robot/*/{kind.value}"


def register_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.REGISTER)


def pose_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.POSE)


def ack_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.ACK)


def truth_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.TRUTH)


def last_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.LAST)


def raw_scan_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.RAW_SCAN)


def raw_odom_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.RAW_ODOM)


def raw_frames_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.RAW_FRAMES)


def scan_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.SCAN)


def correction_key(fleet: str, robot_id: str) -> str:
    return robot_key(fleet, robot_id, KeyKind.CORRECTION)


def map_meta_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{fleet_prefix(fleet)}/map/meta"


def tile_key(fleet: str, level: int, tx: int, ty: int) -> str:
    """``mrmap/<fleet>/map/tile/<level>/<tx>/<ty>``; tx, ty may be negative."""
    _check_int(level, "tile level", 0, MAX_LEVEL)
    _check_int(tx, "tile tx", -MAX_TILE_INDEX, MAX_TILE_INDEX)
    _check_int(ty, "tile ty", -MAX_TILE_INDEX, MAX_TILE_INDEX)
    return f"{fleet_prefix(fleet)}/map/tile/{level}/{tx}/{ty}"


def tile_wildcard_key(fleet: str = DEFAULT_FLEET, level: int | None = None) -> str:
    """Subscribe key for every tile (``.../map/tile/**``) or every tile of one level."""
    if level is None:
        return f"{fleet_prefix(fleet)}/map/tile/**"
    _check_int(level, "tile level", 0, MAX_LEVEL)
    return f"{fleet_prefix(fleet)}/map/tile/{level}/*/*"


def view_tiles_key(fleet: str = DEFAULT_FLEET, level: int = 0) -> str:
    """``mrmap/<fleet>/view/tiles/<level>``: one level's changed tiles for observers, a
    batch a period (outside ``map/**``, so neither the agents' tile subscriptions nor the
    map query meet it)."""
    _check_int(level, "tile level", 0, MAX_LEVEL)
    return f"{fleet_prefix(fleet)}/view/tiles/{level}"


def map_query_key(fleet: str = DEFAULT_FLEET) -> str:
    """The center's queryable (``mrmap/<fleet>/map/**``): meta and all current tiles."""
    return f"{fleet_prefix(fleet)}/map/**"


def center_stats_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{fleet_prefix(fleet)}/center/stats"


def alive_center_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{fleet_prefix(fleet)}/alive/center"


def alive_robot_key(fleet: str, robot_id: str) -> str:
    return f"{fleet_prefix(fleet)}/alive/robot/{check_id(robot_id)}"


def alive_robots_wildcard_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{fleet_prefix(fleet)}/alive/robot/*"


def alive_viewer_key(fleet: str, viewer_id: str) -> str:
    return f"{fleet_prefix(fleet)}/alive/viewer/{check_id(viewer_id, 'viewer id')}"


def alive_viewers_wildcard_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{fleet_prefix(fleet)}/alive/viewer/*"


def alive_recorder_key(fleet: str, recorder_id: str) -> str:
    return f"{fleet_prefix(fleet)}/alive/recorder/{check_id(recorder_id, 'recorder id')}"


def alive_recorders_wildcard_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{fleet_prefix(fleet)}/alive/recorder/*"


def alive_wildcard_key(fleet: str = DEFAULT_FLEET) -> str:
    """Every liveliness token of the fleet (center and robots)."""
    return f"{fleet_prefix(fleet)}/alive/**"


def fleet_wildcard_key(fleet: str = DEFAULT_FLEET) -> str:
    return f"{fleet_prefix(fleet)}/**"


def _parse_int(text: str, what: str, lo: int, hi: int, key: str) -> int:
    if not _INT.fullmatch(text) or text == "-0":
        raise KeyExprError(f"key {key!r}: {what} {text!r} is not a canonical integer")
    value = int(text)
    if not lo <= value <= hi:
        raise KeyExprError(f"key {key!r}: {what} {value} not in [{lo}, {hi}]")
    return value


def parse_key(key: str) -> ParsedKey:
    """Parse a concrete mrmap key into (kind, fields); KeyExprError for anything else."""
    if not isinstance(key, str):
        raise KeyExprError(f"key {key!r} is not a string")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyExprError(f"key {key!r} is not under {ROOT}/<fleet>/")
    fleet = parts[1]
    if not _ID.fullmatch(fleet):
        raise KeyExprError(f"key {key!r}: fleet id {fleet!r} invalid")
    rest = parts[2:]
    fields: dict = {"fleet": fleet}
    head = rest[0]
    if head == "robot" and len(rest) >= 3:
        robot_id = rest[1]
        if not _ID.fullmatch(robot_id):
            raise KeyExprError(f"key {key!r}: robot id {robot_id!r} invalid")
        kind = _ROBOT_SUFFIX.get("/".join(rest[2:]))
        if kind is not None:
            fields["robot_id"] = robot_id
            return ParsedKey(kind, fields)
    elif head == "map":
        if rest[1:] == ["meta"]:
            return ParsedKey(KeyKind.MAP_META, fields)
        if len(rest) == 5 and rest[1] == "tile":
            fields["level"] = _parse_int(rest[2], "tile level", 0, MAX_LEVEL, key)
            fields["tx"] = _parse_int(rest[3], "tile tx", -MAX_TILE_INDEX, MAX_TILE_INDEX, key)
            fields["ty"] = _parse_int(rest[4], "tile ty", -MAX_TILE_INDEX, MAX_TILE_INDEX, key)
            return ParsedKey(KeyKind.TILE, fields)
    elif head == "view" and len(rest) == 3 and rest[1] == "tiles":
        fields["level"] = _parse_int(rest[2], "tile level", 0, MAX_LEVEL, key)
        return ParsedKey(KeyKind.VIEW_TILES, fields)
    elif head == "center" and rest[1:] == ["stats"]:
        return ParsedKey(KeyKind.CENTER_STATS, fields)
    elif head == "alive":
        if rest[1:] == ["center"]:
            return ParsedKey(KeyKind.ALIVE_CENTER, fields)
        if len(rest) == 3 and rest[1] == "robot":
            if not _ID.fullmatch(rest[2]):
                raise KeyExprError(f"key {key!r}: robot id {rest[2]!r} invalid")
            fields["robot_id"] = rest[2]
            return ParsedKey(KeyKind.ALIVE_ROBOT, fields)
        if len(rest) == 3 and rest[1] == "viewer" and _ID.fullmatch(rest[2]):
            fields["viewer_id"] = rest[2]
            return ParsedKey(KeyKind.ALIVE_VIEWER, fields)
        if len(rest) == 3 and rest[1] == "recorder" and _ID.fullmatch(rest[2]):
            fields["recorder_id"] = rest[2]
            return ParsedKey(KeyKind.ALIVE_RECORDER, fields)
    raise KeyExprError(f"key {key!r} is not an mrmap key")


def tile_of(key: str) -> tuple[int, int, int] | None:
    """(level, tx, ty) if `key` names exactly one tile, else None (a wildcard, another kind
    of key, a malformed one): the one tile-key parser, so every reader agrees on it."""
    try:
        parsed = parse_key(key)
    except KeyExprError:
        return None
    if parsed.kind is not KeyKind.TILE:
        return None
    f = parsed.fields
    return f["level"], f["tx"], f["ty"]
