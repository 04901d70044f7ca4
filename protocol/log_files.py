"""One entry point for a recorded robot log: a CARMEN log (plain or gzipped) or a ROS bag
(ROS 1 .bag, ROS 2 .db3 / .mcap), told apart by the path; both read into a CarmenLog whose
corrupt scans are dropped (protocol.log_glitches) and counted in its ``skipped``."""

from __future__ import annotations

import logging
from pathlib import Path

from .carmen import CarmenLog, read_carmen
from .log_glitches import skip_glitches, skipped_summary
from .messages import Pose2
from .rosbag import RobotTopics, is_bag, read_bag

log = logging.getLogger("mrmap.log_files")


def read_log(path: str | Path, *, max_range: float | None = None,
             topics: RobotTopics | None = None, laser_offset: Pose2 | None = None,
             no_return: float | None = None, raw: bool = False) -> CarmenLog:
    """The scans and odometry of a log. max_range: usable-range cutoff [m]; topics and
    laser_offset (x [m], y [m], yaw [rad]) apply to bags only (see protocol.rosbag),
    no_return [m] to CARMEN logs only (protocol.carmen). raw: keep the corrupt scans too
    (by default they are dropped, with one warning line saying how many)."""
    if is_bag(path):
        read = read_bag(path, topics, max_range=max_range, laser_offset=laser_offset)
    else:
        read = read_carmen(path, max_range=max_range, no_return=no_return)
    if raw:
        return read
    clean = skip_glitches(read)
    summary = skipped_summary(clean.skipped)
    if summary:
        log.warning("%s: skipped %s scan(s) of %d as corrupt (protocol/log_glitches.py)",
                    path, summary, len(read.scans))
    return clean
