"""The two ROS 2 messages an agent reads at 40 Hz, decoded straight from their CDR bytes:
sensor_msgs/LaserScan (its ranges a float32 view on the payload, one copy) and
nav_msgs/Odometry (the planar pose only). Why: rosbags' generic deserializer builds a
message object per field (20-30 us a message plus the conversion to mrmap's types); these
read the fixed layout directly.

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
