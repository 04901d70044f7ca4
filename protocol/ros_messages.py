"""ROS messages built from mrmap's types, as ``rosbags`` message objects of a typestore (ROS 1
Noetic for .bag files, ROS 2 Humble for ROS 2 bags and rmw_zenoh), ready for the typestore's
serialize_cdr / serialize_ros1. Poses are planar (z = 0, rotation about z); stamps [s]."""

from __future__ import annotations

import math

import numpy as np

from .messages import Pose2, Scan

LASER_SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
TF_TYPE = "tf2_msgs/msg/TFMessage"
OCCUPANCY_GRID_TYPE = "nav_msgs/msg/OccupancyGrid"
MAP_METADATA_TYPE = "nav_msgs/msg/MapMetaData"
POSE_STAMPED_TYPE = "geometry_msgs/msg/PoseStamped"


def ros2_typestore():
    """The ROS 2 Humble typestore (message classes, CDR, RIHS01 hashes)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def ros1_typestore():
    """The ROS 1 Noetic typestore, with tf2_msgs/TFMessage (not in rosbags' Noetic set)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_TYPE))
    return ts


def ros_time(ts, stamp: float):
    """builtin_interfaces/Time of a stamp [s] (nanoseconds rounded; split before scaling,
    since a float of ns since the epoch is only good to ~256 ns)."""
    sec = math.floor(stamp)
    ns = int(round((stamp - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return ts.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=ns)


def header(ts, stamp: float, frame_id: str, seq: int = 0):
    cls = ts.types["std_msgs/msg/Header"]
    if "seq" in cls.__dataclass_fields__:  # ROS 1
        return cls(seq=seq, stamp=ros_time(ts, stamp), frame_id=frame_id)
    return cls(stamp=ros_time(ts, stamp), frame_id=frame_id)


def quaternion(ts, yaw: float):
    return ts.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2.0),
                                                    w=math.cos(yaw / 2.0))


def pose_msg(ts, pose: Pose2):
    point = ts.types["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0)
    return ts.types["geometry_msgs/msg/Pose"](position=point,
                                              orientation=quaternion(ts, float(pose[2])))


def laser_scan_msg(ts, scan: Scan, frame_id: str = "laser", seq: int = 0):
    """sensor_msgs/LaserScan of a Scan (its no-hit beams keep the value range_max)."""
    n = len(scan.ranges)
    return ts.types["sensor_msgs/msg/LaserScan"](
        header=header(ts, scan.stamp, frame_id, seq), angle_min=float(scan.angle_min),
        angle_max=float(scan.angle_min + (n - 1) * scan.angle_increment),
        angle_increment=float(scan.angle_increment), time_increment=0.0, scan_time=0.0,
        range_min=float(scan.range_min), range_max=float(scan.range_max),
        ranges=np.asarray(scan.ranges, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32))


def odometry_msg(ts, stamp: float, pose: Pose2, frame_id: str = "odom",
                 child_frame_id: str = "base_link", seq: int = 0):
    """nav_msgs/Odometry: the pose only (zero twist, zero covariances)."""
    cov = np.zeros(36, dtype=np.float64)
    pwc = ts.types["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg(ts, pose), covariance=cov)
    vec = ts.types["geometry_msgs/msg/Vector3"]
    twist = ts.types["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0),
                                                angular=vec(x=0.0, y=0.0, z=0.0))
    twc = ts.types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov.copy())
    return ts.types["nav_msgs/msg/Odometry"](header=header(ts, stamp, frame_id, seq),
                                             child_frame_id=child_frame_id, pose=pwc,
                                             twist=twc)


def transform_stamped_msg(ts, stamp: float, parent: str, child: str, pose: Pose2):
    vec = ts.types["geometry_msgs/msg/Vector3"](x=float(pose[0]), y=float(pose[1]), z=0.0)
    tf = ts.types["geometry_msgs/msg/Transform"](translation=vec,
                                                 rotation=quaternion(ts, float(pose[2])))
    return ts.types["geometry_msgs/msg/TransformStamped"](
        header=header(ts, stamp, parent), child_frame_id=child, transform=tf)


def tf_message(ts, transforms: list):
    return ts.types["tf2_msgs/msg/TFMessage"](transforms=transforms)


def pose_stamped_msg(ts, stamp: float, pose: Pose2, frame_id: str = "map"):
    return ts.types["geometry_msgs/msg/PoseStamped"](header=header(ts, stamp, frame_id),
                                                     pose=pose_msg(ts, pose))


def map_metadata_msg(ts, stamp: float, resolution: float, width: int, height: int,
                     origin: Pose2):
    return ts.types["nav_msgs/msg/MapMetaData"](
        map_load_time=ros_time(ts, stamp), resolution=float(resolution), width=int(width),
        height=int(height), origin=pose_msg(ts, origin))


def occupancy_grid_msg(ts, stamp: float, resolution: float, origin: Pose2,
                       cells: np.ndarray, frame_id: str = "map"):
    """nav_msgs/OccupancyGrid of an int8 [height, width] array (row = y, -1 unknown,
    0 free, 100 occupied); origin is the pose of cell (0, 0)'s corner [m, rad]."""
    height, width = cells.shape
    return ts.types["nav_msgs/msg/OccupancyGrid"](
        header=header(ts, stamp, frame_id),
        info=map_metadata_msg(ts, stamp, resolution, width, height, origin),
        data=np.ascontiguousarray(cells, dtype=np.int8).reshape(-1))
