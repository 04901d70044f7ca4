"""Write a CARMEN log's scans and odometry as a ROS bag (ROS 1 .bag, ROS 2 sqlite3 or mcap),
with rosbags' writers: how the tests build bags from the real logs, and a way to hand a
CARMEN log to ROS tools. Each scan becomes a LaserScan on ``scan_topic`` (frame ``laser``),
its odometry pose a nav_msgs/Odometry at the same stamp on ``odom_topic`` (odom ->
base_link), and the laser mount one /tf_static transform base_link -> laser. The CARMEN
pose stored with a scan is the laser's, so the base pose written is ``laser (-) mount``."""

from __future__ import annotations

import math
from dataclasses import dataclass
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
    return write_robots_bag(path, [BagRobot(log, first, stop, mount, scan_topic, odom_topic,
                                            frame_prefix, odometry_on_tf)], kind)


@dataclass(frozen=True)
class BagRobot:
    """One robot's part of a bag: scans first..stop-1 of a log on its topics and frames."""

    log: CarmenLog
    first: int = 0
    stop: int | None = None
    mount: Pose2 = (0.0, 0.0, 0.0)
    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    frame_prefix: str = ""
    odometry_on_tf: bool = False


def write_robots_bag(path: str | Path, robots: list[BagRobot], kind: str = "sqlite3") -> Path:
    """Several robots' scans and odometry in one bag, in stamp order; returns the path."""
    if kind not in BAG_KINDS:
        raise FormatError(f"bag kind {kind!r}: one of {', '.join(BAG_KINDS)}")
    path = Path(path)
    ts = rm.ros1_typestore() if kind == "ros1" else rm.ros2_typestore()
    items, statics, msgtypes = [], [], {"/tf_static": rm.TF_TYPE}
    for robot in robots:
        robot_items, static = _robot_items(ts, robot)
        items += robot_items
        statics.append(static)
        msgtypes[robot.scan_topic] = rm.LASER_SCAN_TYPE
        msgtypes.update({"/tf": rm.TF_TYPE} if robot.odometry_on_tf
                        else {robot.odom_topic: rm.ODOMETRY_TYPE})
    items.sort(key=lambda item: item[0])
    items.insert(0, (items[0][0], "/tf_static", rm.tf_message(ts, statics)))
    if kind == "ros1":
        _write_ros1(path, ts, items, msgtypes)
    else:
        _write_ros2(path, ts, items, msgtypes, kind)
    return path


def _robot_items(ts, robot: BagRobot):
    log = robot.log
    stop = len(log.scans) if robot.stop is None else min(robot.stop, len(log.scans))
    frames = {n: f"{robot.frame_prefix}{n}" for n in ("odom", "base_link", "laser")}
    items = []
    for k in range(robot.first, stop):
        scan = log.scans[k]
        base = _base_of(tuple(log.scan_odom[k].tolist()), robot.mount)
        items.append((scan.stamp, robot.scan_topic,
                      rm.laser_scan_msg(ts, scan, frames["laser"], k)))
        if robot.odometry_on_tf:
            items.append((scan.stamp, "/tf", rm.tf_message(ts, [rm.transform_stamped_msg(
                ts, scan.stamp, frames["odom"], frames["base_link"], base)])))
        else:
            items.append((scan.stamp, robot.odom_topic, rm.odometry_msg(
                ts, scan.stamp, base, frames["odom"], frames["base_link"], k)))
    static = rm.transform_stamped_msg(ts, log.scans[robot.first].stamp, frames["base_link"],
                                      frames["laser"], robot.mount)
    return items, static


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
