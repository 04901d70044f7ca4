"""Ros2Source: a ROS 2 robot's sensor_msgs/LaserScan and nav_msgs/Odometry, read straight off
rmw_zenoh's keys (protocol.rmw_zenoh; CDR decoded by rosbags), with no ROS installed.

It pairs scans with odometry as ZenohRawSource does (each scan takes the odometry at its
stamp, interpolated); only the decoding differs, and a frame's capture time is the
publisher's source timestamp from the attachment (same host, or clocks in sync). The agent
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
from mrmap.protocol import ros_messages as rm
from mrmap.protocol.errors import ProtocolError
from mrmap.protocol.messages import Odometry, Pose2, Scan
from mrmap.protocol.rosbag import stamp_of, yaw_of

from .config import RosConfig
from .sources import ZenohRawSource

log = logging.getLogger("mrmap.agent")

DEFAULT_SCAN_TOPIC = "scan"
DEFAULT_ODOM_TOPIC = "odom"


def scan_of_laser_scan(msg, mount: Pose2 | None = None) -> Scan:
    """A Scan of a decoded LaserScan: NaN / +inf / beyond range_max -> no-hit (range_max);
    mount: the laser's pose on the base [m, m, rad] (None: at the base)."""
    ranges = np.asarray(msg.ranges, dtype=np.float32)
    rmax = np.float32(msg.range_max)
    ranges = np.where(np.isnan(ranges) | (ranges > rmax), rmax, ranges)
    ranges = np.where(ranges < 0.0, np.float32(0.0), ranges).astype(np.float32)
    return Scan(stamp_of(msg.header), float(msg.angle_min), float(msg.angle_increment),
                float(msg.range_min), float(msg.range_max), ranges,
                tuple(float(v) for v in mount) if mount is not None else (0.0, 0.0, 0.0))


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

    def __init__(self, ros: RosConfig, robot_id: str = "r0", idle_timeout_s: float = 0.0):
        super().__init__(robot_id, idle_timeout_s=idle_timeout_s)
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
    def on_laser_scan(self, payload: bytes, at: float | None = None) -> None:
        try:
            scan = scan_of_laser_scan(self._ts.deserialize_cdr(payload, rm.LASER_SCAN_TYPE),
                                      self._mount)
        except Exception as e:  # noqa: BLE001 - any malformed CDR is refused, not raised
            self._refuse("LaserScan", e)
            return
        self._inbox.put(("scan", scan, time.time() if at is None else at))

    def on_ros_odometry(self, payload: bytes, at: float | None = None) -> None:
        try:
            msg = self._ts.deserialize_cdr(payload, rm.ODOMETRY_TYPE)
            p = msg.pose.pose
            pose = (float(p.position.x), float(p.position.y), yaw_of(p.orientation))
        except Exception as e:  # noqa: BLE001 - any malformed CDR is refused, not raised
            self._refuse("Odometry", e)
            return
        self._inbox.put(("odom", Odometry(self.robot_id, stamp_of(msg.header), pose),
                         time.time() if at is None else at))

    def _refuse(self, what: str, e: Exception) -> None:
        self.refused += 1
        log.warning("refused ROS 2 %s for %s: %s", what, self.robot_id, e)
