"""LogSource: a recorded CARMEN laser log or ROS bag as a robot's sensor, behind the same
interface as the sources in `robot_agent.sources` (`robot_agent.source.Source`).

The scans keep the real sensor's geometry as the log reader gives it (beam count, angles,
range_max = min(no-return value, usable range)); the odometry pose of each scan is the one
the log stores with it (FLASER ``odom_*`` / ROBOTLASER1 ``robot_pose_*``; in the "recon" logs
that is the ODOM stream interpolated at the scan stamp). The reader drops the log's corrupt scans
(protocol.log_glitches), so scan indices count the kept ones. A segment ``[first, stop)`` of the
log's scans can be replayed alone, as one robot of a log split into time-disjoint parts.
Replayed as fast as the consumer takes the frames, or paced to the log's own clock.
"""

from __future__ import annotations

import time
from pathlib import Path

from mrmap.protocol.log_files import read_log
from mrmap.protocol.messages import Pose2
from mrmap.protocol.rosbag import RobotTopics

from .errors import AgentError
from .sources import Frame


class LogSource:
    """Scans first..stop-1 of a CARMEN log (or a ROS bag: topics, laser_offset), in order.

    usable_range [m]: readings at or beyond it are no-hit beams (None: the sensor's / the
    no-return value). no_return [m]: the FLASER no-return value (None: the reader's default).
    pace: 0 as fast as possible; r > 0 replays r times the log's real time.
    """

    publishes_truth = False  # a log has no truth
    odometry_survives_restart = True  # a restarted agent replays the log's one odometry
    dropped = 0  # the consumer takes every scan

    def __init__(self, path: str | Path, first: int = 0, stop: int | None = None, *,
                 usable_range: float | None = None, no_return: float | None = None,
                 pace: float = 0.0, topics: RobotTopics | None = None,
                 laser_offset: Pose2 | None = None):
        log = read_log(path, max_range=usable_range, topics=topics, laser_offset=laser_offset,
                       no_return=no_return)
        n = len(log.scans)
        stop = n if stop is None else min(int(stop), n)
        if not 0 <= first < stop:
            raise AgentError(f"log {path}: scan range [{first}, {stop}) is empty or outside "
                             f"its {n} scans")
        if pace < 0:
            raise AgentError(f"log source pace must be >= 0, got {pace}")
        self.path = Path(path)
        self._scans = log.scans[first:stop]
        self._odom = [tuple(float(v) for v in row) for row in log.scan_odom[first:stop]]
        self._next = 0
        self._pace = float(pace)
        self._t0_wall: float | None = None
        self.finished = False

    def __len__(self) -> int:
        return len(self._scans)

    @property
    def start_pose(self) -> Pose2:
        """The odometry pose of the first scan: the map frame is the log's odometry frame
        when no initial pose is given."""
        return self._odom[0]

    def next_frame(self, timeout_s: float = 0.1) -> Frame | None:
        if self._next >= len(self._scans):
            self.finished = True
            return None
        k = self._next
        self._next += 1
        scan = self._scans[k]
        if self._pace > 0:
            t0 = float(self._scans[0].stamp)
            if self._t0_wall is None:
                self._t0_wall = time.monotonic()
            delay = self._t0_wall + (float(scan.stamp) - t0) / self._pace - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing to the log's clock
        return Frame(float(scan.stamp), scan, self._odom[k], None, time.time())

    def warm_up_scan(self) -> None:
        return None  # warm again on the first frame (as the zenoh source)

    def subscribe(self, session, fleet: str, robot_id: str) -> list:
        return []

    def stats(self) -> dict:
        return {}

    def close(self) -> None:
        pass
