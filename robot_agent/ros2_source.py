"""Ros2Source: a ROS 2 robot's sensor_msgs/LaserScan and nav_msgs/Odometry, read straight off
rmw_zenoh's keys (protocol.rmw_zenoh; little-endian CDR read by protocol.ros_cdr, anything
else by rosbags), with no ROS installed.

It pairs scans with odometry as ZenohRawSource does (each scan takes the odometry at its
stamp, interpolated), except that a scan up to ODOM_EXTRAPOLATE_S past the newest odometry
takes it extrapolated instead of waiting for the next sample (a ROS base publishes odometry
at its own rate: waiting cost up to one odometry period). A frame's capture time is the
publisher's source timestamp from the attachment when plausible (same host, or clocks in
sync; stage_times.put_time), else its arrival. The agent
shows up in the ROS graph as node ``/<namespace>/mrmap_agent_<robot>`` with one
subscription token per topic. A laser mounted off the base (`RosConfig.laser_offset`) is
the scans' mount: the agent then maps the laser's frame (sources.sensor_frame), as the bag
reader does. Subscriptions use rmw_zenoh's key for the exact type hash, so a publisher of
another definition of the type is not heard.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from mrmap.protocol import rmw_zenoh as rz
from mrmap.protocol import ros_cdr
from mrmap.protocol import ros_messages as rm
from mrmap.protocol.errors import ProtocolError
from mrmap.protocol.messages import Odometry, Pose2, Scan
from mrmap.protocol.rosbag import stamp_of, yaw_of

from .config import RosConfig
from .sources import ZenohRawSource

log = logging.getLogger("mrmap.agent")

DEFAULT_SCAN_TOPIC = "scan"
DEFAULT_ODOM_TOPIC = "odom"


def no_hits_at_range_max(ranges: np.ndarray, range_max: float, in_place: bool = False
                         ) -> np.ndarray:
    """float32 ranges [m] with NaN / +inf / beyond range_max -> range_max (no hit) and
    negative -> 0; in place only when asked and the array is writable float32."""
    ranges = np.asarray(ranges, dtype=np.float32)
    if not (in_place and ranges.flags.writeable):
        ranges = ranges.copy()
    rmax = np.float32(range_max)
    np.fmin(ranges, rmax, out=ranges)  # fmin takes the number over a NaN: a no-hit too
    return np.maximum(ranges, np.float32(0.0), out=ranges)


def scan_of_laser_scan(msg, mount: Pose2 | None = None) -> Scan:
    """A Scan of a decoded LaserScan (a rosbags message or ros_cdr.LaserScanFields):
    NaN / +inf / beyond range_max -> no-hit (range_max); mount: the laser's pose on the
    base [m, m, rad] (None: at the base)."""
    ours = isinstance(msg, ros_cdr.LaserScanFields)  # its ranges are a private copy
    stamp = msg.stamp if ours else stamp_of(msg.header)
    ranges = no_hits_at_range_max(msg.ranges, msg.range_max, in_place=ours)
    return Scan(stamp, float(msg.angle_min), float(msg.angle_increment),
                float(msg.range_min), float(msg.range_max), ranges,
                tuple(float(v) for v in mount) if mount is not None else (0.0, 0.0, 0.0))


def laser_scan_of_cdr(typestore, payload, mount: Pose2 | None = None) -> Scan:
    """A Scan of LaserScan CDR bytes (ros_cdr for little endian, rosbags otherwise)."""
    fields = ros_cdr.decode_laser_scan(payload)
    if fields is None:
        fields = typestore.deserialize_cdr(bytes(payload), rm.LASER_SCAN_TYPE)
    return scan_of_laser_scan(fields, mount)


def odometry_pose_of_cdr(typestore, payload) -> tuple[float, Pose2]:
    """(stamp [s], planar pose) of Odometry CDR bytes (ros_cdr, or rosbags for big endian)."""
    got = ros_cdr.decode_odometry_pose(payload)
    if got is not None:
        return got
    msg = typestore.deserialize_cdr(bytes(payload), rm.ODOMETRY_TYPE)
    p = msg.pose.pose
    return stamp_of(msg.header), (float(p.position.x), float(p.position.y),
                                  yaw_of(p.orientation))


def source_time(sample) -> float | None:
    """The publisher's wall clock at the put [s, Unix time], from the rmw_zenoh attachment
    (None: no valid attachment). A frame's capture time: latency then includes the link."""
    att = sample.attachment
    if att is None:
        return None
    try:
        return rz.Attachment.decode(att.to_bytes()).source_timestamp_ns * 1e-9
    except ProtocolError:
        return None


class Ros2Source(ZenohRawSource):
    """Frames from a ROS 2 robot over rmw_zenoh; the agent calls `subscribe(session)`."""

    ODOM_EXTRAPOLATE_S = 0.05  # [s] covers one period of a base's odometry down to 20 Hz

    def __init__(self, ros: RosConfig, robot_id: str = "r0", idle_timeout_s: float = 0.0,
                 drop_late_s: float = 0.0):
        super().__init__(robot_id, idle_timeout_s=idle_timeout_s, drop_late_s=drop_late_s)
        self.ros = ros
        self._ts = rm.ros2_typestore()
        self._mount = ros.laser_offset
        ns = ros.namespace
        self.topics = {
            "scan": (rz.fully_qualified(ns, ros.scan_topic or DEFAULT_SCAN_TOPIC),
                     rm.LASER_SCAN_TYPE, rz.SENSOR_QOS),
            "odom": (rz.fully_qualified(ns, ros.odom_topic or DEFAULT_ODOM_TOPIC),
                     rm.ODOMETRY_TYPE, rz.DEFAULT_QOS)}
        self.keys = {what: rz.topic_key(ros.domain, fqn, t, rz.type_hash(self._ts, t))
                     for what, (fqn, t, _q) in self.topics.items()}

    @property
    def start_pose(self) -> Pose2:
        """The map frame starts at the robot's first pose (as slam_toolbox's does)."""
        return (0.0, 0.0, 0.0)

    def subscribe(self, session, fleet: str = "", robot_id: str = "") -> list:
        """Declare the subscribers and the graph's tokens on `session` (ROS 2 keys: no
        fleet); returns what the caller undeclares."""
        zid = str(session.info.zid())
        node = f"mrmap_agent_{self.robot_id}"
        out = [session.liveliness().declare_token(
            rz.node_token(self.ros.domain, zid, 0, self.ros.namespace, node))]
        handlers = {"scan": self.on_laser_scan, "odom": self.on_ros_odometry}
        for eid, (what, (fqn, msgtype, qos)) in enumerate(self.topics.items(), start=1):
            h = rz.type_hash(self._ts, msgtype)
            out.append(session.liveliness().declare_token(rz.endpoint_token(
                "MS", self.ros.domain, zid, 0, eid, self.ros.namespace, node, fqn, msgtype,
                h, qos)))
            handler = handlers[what]
            out.append(session.declare_subscriber(
                self.keys[what], lambda s, f=handler: f(s.payload.to_bytes(), source_time(s))))
        log.info("robot %s: ROS 2 scan on %s, odometry on %s", self.robot_id,
                 self.keys["scan"], self.keys["odom"])
        return out

    # Zenoh threads: decode + enqueue only
    def on_laser_scan(self, payload, at: float | None = None) -> None:
        """payload: LaserScan CDR; at: the publisher's put [s, Unix time] (None: unknown)."""
        received = time.time()
        try:
            scan = laser_scan_of_cdr(self._ts, payload, self._mount)
        except Exception as e:  # noqa: BLE001 - any malformed CDR is refused, not raised
            self._refuse("LaserScan", e)
            return
        self._queue("scan", scan, at, received)

    def on_ros_odometry(self, payload, at: float | None = None) -> None:
        received = time.time()
        try:
            stamp, pose = odometry_pose_of_cdr(self._ts, payload)
        except Exception as e:  # noqa: BLE001 - any malformed CDR is refused, not raised
            self._refuse("Odometry", e)
            return
        self._queue("odom", Odometry(self.robot_id, stamp, pose), at, received)

    def _refuse(self, what: str, e: Exception) -> None:
        self.refused += 1
        log.warning("refused ROS 2 %s for %s: %s", what, self.robot_id, e)
