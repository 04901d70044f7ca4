"""The ROS 2 messages of the live path, read or written straight as CDR bytes: the two an
agent reads at 40 Hz, sensor_msgs/LaserScan (its ranges a float32 view on the payload, one
copy) and nav_msgs/Odometry (the planar pose only), and the two the bridge writes with every
pose, geometry_msgs/PoseStamped and tf2_msgs/TFMessage. Why: rosbags' generic (de)serializer
builds a message object per field (20-45 us a message plus the conversion to mrmap's
types); these use the fixed layout directly.

CDR as ROS 2 writes it (XCDR1, "plain CDR"): a 4-byte encapsulation header (0x00 0x01:
little endian), then each primitive aligned to its own size relative to the byte after the
header; a string is a uint32 length (including its NUL) and its bytes; a sequence a uint32
count and its elements. Big-endian payloads (0x00 0x00) are left to rosbags (`None`).
"""

from __future__ import annotations

import math
import struct

import numpy as np

from .errors import ProtocolError

CDR_LE = b"\x00\x01"
HEADER_SIZE = 4

_STAMP = struct.Struct("<iI")
_SEVEN_FLOATS = struct.Struct("<7f")
_UINT32 = struct.Struct("<I")
_POSE = struct.Struct("<7d")  # position x, y, z, orientation x, y, z, w


def _align(offset: int, size: int) -> int:
    """offset [bytes after the encapsulation header] rounded up to a multiple of size."""
    return (offset + size - 1) // size * size


def _string_end(body: memoryview, offset: int) -> int:
    """The offset just after the CDR string at `offset` (4-aligned length, then bytes)."""
    offset = _align(offset, 4)
    if offset + 4 > len(body):
        raise ProtocolError("CDR: truncated before a string's length")
    (n,) = _UINT32.unpack_from(body, offset)
    end = offset + 4 + n
    if end > len(body):
        raise ProtocolError(f"CDR: a string of {n} bytes runs past the payload")
    return end


def _body(payload) -> memoryview | None:
    """The bytes after the encapsulation header; None for a big-endian payload."""
    data = memoryview(payload)
    if len(data) < HEADER_SIZE + 8:
        raise ProtocolError(f"CDR: {len(data)} bytes is too short for a stamped message")
    if bytes(data[:2]) != CDR_LE:
        if bytes(data[:2]) == b"\x00\x00":
            return None
        raise ProtocolError(f"CDR: encapsulation {bytes(data[:2]).hex()} is not plain CDR")
    return data[HEADER_SIZE:]


def header_stamp(body: memoryview) -> float:
    """std_msgs/Header's stamp [s] (sec + nanosec, as rosbag.stamp_of reads it)."""
    sec, nanosec = _STAMP.unpack_from(body, 0)
    return sec + nanosec * 1e-9


class LaserScanFields:
    """The LaserScan fields mrmap uses: stamp [s], angles [rad], ranges [m] (float32, a
    private copy), range_min / range_max [m]."""

    __slots__ = ("stamp", "angle_min", "angle_increment", "range_min", "range_max", "ranges")

    def __init__(self, stamp, angle_min, angle_increment, range_min, range_max, ranges):
        self.stamp, self.angle_min, self.angle_increment = stamp, angle_min, angle_increment
        self.range_min, self.range_max, self.ranges = range_min, range_max, ranges


def decode_laser_scan(payload) -> LaserScanFields | None:
    """sensor_msgs/msg/LaserScan CDR -> its fields; None: big endian (decode otherwise).
    Raises ProtocolError when the bytes do not hold a LaserScan."""
    body = _body(payload)
    if body is None:
        return None
    stamp = header_stamp(body)
    offset = _align(_string_end(body, 8), 4)  # after header.frame_id
    if offset + _SEVEN_FLOATS.size + 4 > len(body):
        raise ProtocolError("CDR: LaserScan truncated in its angles")
    (angle_min, _angle_max, angle_increment, _time_increment, _scan_time, range_min,
     range_max) = _SEVEN_FLOATS.unpack_from(body, offset)
    offset += _SEVEN_FLOATS.size
    (n,) = _UINT32.unpack_from(body, offset)
    offset += 4
    if offset + 4 * n > len(body):
        raise ProtocolError(f"CDR: LaserScan's {n} ranges run past the payload")
    ranges = np.frombuffer(body, dtype="<f4", count=n, offset=offset).astype(np.float32)
    return LaserScanFields(stamp, angle_min, angle_increment, range_min, range_max, ranges)


def decode_odometry_pose(payload) -> tuple[float, tuple[float, float, float]] | None:
    """nav_msgs/msg/Odometry CDR -> (stamp [s], (x [m], y [m], yaw [rad])) of its pose;
    None: big endian. Raises ProtocolError when the bytes do not hold an Odometry."""
    body = _body(payload)
    if body is None:
        return None
    stamp = header_stamp(body)
    offset = _string_end(body, 8)  # header.frame_id
    offset = _align(_string_end(body, offset), 8)  # child_frame_id, then float64s
    if offset + _POSE.size > len(body):
        raise ProtocolError("CDR: Odometry truncated in its pose")
    x, y, _z, qx, qy, qz, qw = _POSE.unpack_from(body, offset)
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return stamp, (x, y, yaw)


def _sec_nanosec(stamp: float) -> tuple[int, int]:
    """A stamp [s] as builtin_interfaces/Time (as ros_messages.ros_time rounds it)."""
    sec = math.floor(stamp)
    ns = int(round((stamp - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return int(sec), ns


class _Writer:
    """Plain little-endian CDR after the encapsulation header, aligned as CDR aligns."""

    def __init__(self):
        self.body = bytearray()

    def align(self, size: int) -> None:
        self.body.extend(b"\x00" * (_align(len(self.body), size) - len(self.body)))

    def stamp(self, stamp: float) -> None:
        self.align(4)
        self.body.extend(_STAMP.pack(*_sec_nanosec(stamp)))

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self.align(4)
        self.body.extend(_UINT32.pack(len(data)))
        self.body.extend(data)

    def pose(self, x: float, y: float, yaw: float) -> None:
        """Point (x, y, 0) then the quaternion of `yaw` about z, as float64s."""
        self.align(8)
        self.body.extend(_POSE.pack(x, y, 0.0, 0.0, 0.0, math.sin(yaw / 2.0),
                                    math.cos(yaw / 2.0)))

    def payload(self) -> bytes:
        return CDR_LE + b"\x00\x00" + bytes(self.body)


def encode_pose_stamped(stamp: float, frame_id: str, pose) -> bytes:
    """geometry_msgs/msg/PoseStamped CDR of a planar pose (x [m], y [m], yaw [rad])."""
    w = _Writer()
    w.stamp(stamp)
    w.string(frame_id)
    w.pose(float(pose[0]), float(pose[1]), float(pose[2]))
    return w.payload()


def encode_tf_message(transforms: list[tuple[float, str, str, tuple]]) -> bytes:
    """tf2_msgs/msg/TFMessage CDR of planar transforms (stamp [s], parent, child, pose)."""
    w = _Writer()
    w.body.extend(_UINT32.pack(len(transforms)))
    for stamp, parent, child, pose in transforms:
        w.stamp(stamp)
        w.string(parent)
        w.string(child)
        w.pose(float(pose[0]), float(pose[1]), float(pose[2]))
    return w.payload()
