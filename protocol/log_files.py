"""One entry point for a recorded robot log: a CARMEN log (plain or gzipped) or a ROS bag
(ROS 1 .bag, ROS 2 .db3 / .mcap), told apart by the path; both read into a CarmenLog."""

from __future__ import annotations

from pathlib import Path

from .carmen import CarmenLog, read_carmen
from .messages import Pose2
from .rosbag import RobotTopics, is_bag, read_bag


def read_log(path: str | Path, *, max_range: float | None = None,
             topics: RobotTopics | None = None, laser_offset: Pose2 | None = None
             ) -> CarmenLog:
    """The scans and odometry of a log. max_range: usable-range cutoff [m]; topics and
    laser_offset (x [m], y [m], yaw [rad]) apply to bags only (see protocol.rosbag)."""
    if is_bag(path):
        return read_bag(path, topics, max_range=max_range, laser_offset=laser_offset)
    return read_carmen(path, max_range=max_range)
