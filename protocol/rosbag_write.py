"""Write a CARMEN log's scans and odometry as a ROS bag (ROS 1 .bag, ROS 2 sqlite3 or mcap),
with rosbags' writers: how the tests build bags from the real logs, and a way to hand a
CARMEN log to ROS tools. Each scan becomes a LaserScan on ``scan_topic`` (frame ``laser``),
its odometry pose a nav_msgs/Odometry at the same stamp on ``odom_topic`` (odom ->
base_link), and the laser mount one /tf_static transform base_link -> laser. The CARMEN
pose stored with a scan is the laser's, so the base pose written is ``laser (-) mount``."""

from __future__ import annotations

import math
from pathlib import Path

from . import ros_messages as rm
from .carmen import CarmenLog
from .errors import FormatError
from .messages import Pose2

BAG_KINDS = ("ros1", "sqlite3", "mcap")


def _base_of(laser: Pose2, mount: Pose2) -> Pose2:
    """laser (-) mount: the base pose whose laser sits at `laser`."""
    t = laser[2] - mount[2]
    c, s = math.cos(t), math.sin(t)
    return (laser[0] - (c * mount[0] - s * mount[1]),
            laser[1] - (s * mount[0] + c * mount[1]), math.atan2(math.sin(t), math.cos(t)))


def write_bag(path: str | Path, log: CarmenLog, kind: str = "sqlite3", *,
              first: int = 0, stop: int | None = None, mount: Pose2 = (0.0, 0.0, 0.0),
              scan_topic: str = "/scan", odom_topic: str = "/odom",
              frame_prefix: str = "", odometry_on_tf: bool = False) -> Path:
    """Scans first..stop-1 of `log` as a bag at `path` (a file for ros1, a directory for
    ROS 2); returns the path. odometry_on_tf: the odometry as /tf odom -> base_link
    transforms instead of Odometry messages."""
    if kind not in BAG_KINDS:
        raise FormatError(f"bag kind {kind!r}: one of {', '.join(BAG_KINDS)}")
    path = Path(path)
    stop = len(log.scans) if stop is None else min(stop, len(log.scans))
    ts = rm.ros1_typestore() if kind == "ros1" else rm.ros2_typestore()
    frames = {n: f"{frame_prefix}{n}" for n in ("odom", "base_link", "laser")}
    items = []
    for k in range(first, stop):
        scan = log.scans[k]
        base = _base_of(tuple(log.scan_odom[k].tolist()), mount)
        items.append((scan.stamp, scan_topic, rm.laser_scan_msg(ts, scan, frames["laser"], k)))
        if odometry_on_tf:
            items.append((scan.stamp, "/tf", rm.tf_message(ts, [rm.transform_stamped_msg(
                ts, scan.stamp, frames["odom"], frames["base_link"], base)])))
        else:
            items.append((scan.stamp, odom_topic, rm.odometry_msg(
                ts, scan.stamp, base, frames["odom"], frames["base_link"], k)))
    t0 = log.scans[first].stamp
    static = rm.tf_message(ts, [rm.transform_stamped_msg(ts, t0, frames["base_link"],
                                                         frames["laser"], mount)])
    items.insert(0, (t0, "/tf_static", static))
    msgtypes = {scan_topic: rm.LASER_SCAN_TYPE, "/tf_static": rm.TF_TYPE}
    msgtypes.update({"/tf": rm.TF_TYPE} if odometry_on_tf else {odom_topic: rm.ODOMETRY_TYPE})
    if kind == "ros1":
        _write_ros1(path, ts, items, msgtypes)
    else:
        _write_ros2(path, ts, items, msgtypes, kind)
    return path


def _write_ros1(path, ts, items, msgtypes):
    from rosbags.rosbag1 import Writer

    with Writer(path) as writer:
        conns = {t: writer.add_connection(t, m, typestore=ts,
                                          latching=1 if t == "/tf_static" else None)
                 for t, m in msgtypes.items()}
        for stamp, topic, msg in items:
            writer.write(conns[topic], int(round(stamp * 1e9)),
                         ts.serialize_ros1(msg, msgtypes[topic]))


def _write_ros2(path, ts, items, msgtypes, kind):
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {t: writer.add_connection(t, m, typestore=ts) for t, m in msgtypes.items()}
        for stamp, topic, msg in items:
            writer.write(conns[topic], int(round(stamp * 1e9)),
                         ts.serialize_cdr(msg, msgtypes[topic]))
