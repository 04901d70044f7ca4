"""Typed messages of the key table in docs/design.md.

These are the domain-side plain structs; `protocol.codec` turns them into msgpack bytes and
back, validating on decode. Poses are (x [m], y [m], theta [rad]) tuples in the map frame
(x right, y up, theta counter-clockwise from +x). Stamps are seconds (float).

Schema evolution: a new field must get a default so older senders still decode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SCHEMA_VERSION = 2  # the protocol's version: the newest of MESSAGE_VERSIONS
# the version each message type is written at ("v" on the wire). A change an older receiver
# could misread moves that type's number up to the protocol's; the others keep theirs, so
# older receivers go on reading them. Tile 2: its data lz4-compressed (1: raw float32).
MESSAGE_VERSIONS = {"Scan": 1, "Odometry": 1, "PoseStamped": 1, "Registration": 1, "Ack": 1,
                    "Tile": 2, "MapMeta": 1, "Stats": 1, "PoseScan": 1, "Correction": 1,
                    "RawFrames": 1, "TileBatch": 1}

Pose2 = tuple[float, float, float]


@dataclass(frozen=True)
class Scan:
    """One planar laser scan. Beam k is at angle angle_min + k*angle_increment [rad] in the
    sensor frame; mount is the sensor frame's pose (x [m], y [m], yaw [rad]) in the robot
    (base) frame, (0, 0, 0) when the laser sits at the base. ranges [m], float32; a range
    >= range_max is a no-hit beam."""

    stamp: float
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    mount: Pose2 = (0.0, 0.0, 0.0)  # added in the wire protocol's schema 1, default: none

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))


@dataclass(frozen=True)
class Odometry:
    """Odometry pose (integrated wheel odometry in the odometry frame) at a stamp."""

    robot_id: str
    stamp: float
    pose: Pose2


@dataclass(frozen=True)
class PoseStamped:
    """A robot's pose at a stamp: optimized pose on robot/<id>/pose, truth on robot/<id>/truth."""

    robot_id: str
    stamp: float
    pose: Pose2


@dataclass(frozen=True)
class PoseScan:
    """A robot's scan at its optimized pose (agent -> viewers, on robot/<id>/scan): what a
    viewer draws as the robot's latest scan."""

    robot_id: str
    pose: Pose2
    scan: Scan


@dataclass(frozen=True)
class RawFrames:
    """Consecutive raw frames of one robot, oldest first (agent -> recorders, on
    robot/<id>/raw/frames): frame k is the odometry pose odom[k] at stamps[k] and scans[k].
    An agent whose sensor is simulated or a log sends a recorder its frames in batches: one
    put per batch instead of a scan put and an odometry put per frame. poses[k] (the
    optimized pose in the map frame) and truth[k] (the simulation's true pose) come with
    frame k, so that a recorder needs no 40 Hz pose and truth puts: each either one per
    frame or empty (a log has no truth; an older sender sends neither)."""

    robot_id: str
    stamps: tuple[float, ...]
    odom: tuple[Pose2, ...]
    scans: tuple[Scan, ...]
    poses: tuple[Pose2, ...] = ()
    truth: tuple[Pose2, ...] = ()


@dataclass(frozen=True)
class Registration:
    """A scan to be written into the shared map at an optimized pose (agent -> center)."""

    robot_id: str
    boot_id: str
    seq: int
    stamp: float
    pose: Pose2
    odom: Pose2
    scan: Scan
    sent_at: float = 0.0  # sender's wall clock when captured, for latency figures [s]
    # the sender holds no seq below this for this boot any more (its full outbox dropped
    # them, issue 6): the center may skip the stream forward to it instead of waiting
    floor_seq: int = 0
    # the sender's map frame: how many loop-closure corrections (robot/<id>/correction) it
    # had applied when it estimated pose (0: its starting frame, and every older sender)
    frame: int = 0
    # the tracker's match quality at pose (Hector: sigma^2 H^-1 of the finest level): the
    # covariance's upper triangle (xx, xy, x-theta, yy, y-theta, theta-theta) [m^2, m rad,
    # rad^2] in pose's map frame, () unknown (an older sender, an unmatched scan); the center
    # weighs the robot's chain edge by it (mapping.chain_information)
    match_cov: tuple[float, ...] = ()
    match_score: float = -1.0  # mean endpoint occupancy of the match, 0..1; -1 unknown


@dataclass(frozen=True)
class Ack:
    """Highest contiguous seq durably registered for (robot, boot) (center -> agent).

    durable=False: an *applied* notice, sent before the tiles of the batch that applied seq
    (the durable ack follows after the log's fsync, so it comes after those tiles): it only
    tells the agent's replica by which map version seq is in the center's tiles."""

    robot_id: str
    boot_id: str
    seq: int
    # the center's map version once seq was applied: a Tile with map_version >= this holds
    # it (0: unknown, an older center)
    map_version: int = 0
    durable: bool = True


@dataclass(frozen=True)
class Correction:
    """A loop closure moved a robot's map frame (center -> agent, robot/<id>/correction).

    generation: this correction's number for the robot (1, 2, ...): the frame it leads to.
    transform (x [m], y [m], theta [rad]) maps a pose p of frame generation-1 to
    transform (+) p; since_start maps frame 0 (the robot's starting frame) to this one, so an
    agent that missed one can still move into the newest frame. map_version: the center's
    map version once the re-rendered tiles were in its map (a Tile with map_version >= it
    is drawn in the new frame)."""

    robot_id: str
    generation: int
    transform: Pose2
    since_start: Pose2
    map_version: int = 0
    stamp: float = 0.0  # center's wall clock when sent [s]


@dataclass(frozen=True)
class Tile:
    """One map tile: tile_size x tile_size float32 log-odds, row index = cell y, column = x."""

    level: int
    tx: int
    ty: int
    version: int
    data: np.ndarray
    # the center's map version when the tile was sent: it holds every registration applied
    # before (see Ack.map_version); 0: unknown
    map_version: int = 0


@dataclass(frozen=True)
class TileBatch:
    """The tiles of one level that changed in one observer period, each at its newest
    version (center -> observers, on view/tiles/<level>): one put a period instead of one
    a tile, each tile the Tile the agents were sent."""

    level: int
    tiles: tuple[Tile, ...]


@dataclass(frozen=True)
class MapMeta:
    """The map's geometry and version (center -> all)."""

    resolution: float
    levels: int
    tile_size: int
    map_version: int
    logodds_min: float = -10.0
    logodds_max: float = 10.0


@dataclass(frozen=True)
class Stats:
    """Center statistics (center -> all)."""

    stamp: float
    queue_depth: int
    registered: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    latency_p50_ms: float = 0.0
    latency_p99_ms: float = 0.0
    # registrations whose latency a disagreeing clock made negative or absurd: not in the
    # percentiles (issue 18)
    latency_excluded: int = 0
