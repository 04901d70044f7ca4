"""What an agent needs from a robot's sensor source, whichever it is (`SimSource`,
`ZenohRawSource`, `LogSource`): the agent asks the source, never its type.
"""

from __future__ import annotations

from typing import Protocol

import zenoh

from mrmap.protocol.messages import Pose2, Scan

from .sources import Frame


class Source(Protocol):
    # no more frames will come (the sim's duration is over, the log is at its end, a
    # driver's stream went idle); next_frame then returns None
    finished: bool
    # the agent publishes the frames' true pose on robot/<id>/truth (an in-process sim body;
    # a driver publishes its own)
    publishes_truth: bool
    # the robot's odometry runs on across an agent restart (a driver's, a log's): a resumed
    # agent composes the center's last pose with the odometry since; an in-process sim body
    # restarts at its start pose with fresh odometry
    odometry_survives_restart: bool

    @property
    def start_pose(self) -> Pose2 | None:
        """Where the robot starts in the map frame, if the source knows (None: it must be
        given, e.g. --initial-pose)."""

    @property
    def dropped(self) -> int:
        """Scans the source dropped because the agent was late for them."""

    def warm_up_scan(self) -> Scan | None:
        """A scan of this sensor before the run starts (to compile the kernels on, and take
        the first view from), or None: the agent warms up again on the first frame."""

    def subscribe(self, session: zenoh.Session, fleet: str, robot_id: str) -> list:
        """Declare what the source listens to on the session; returns the subscribers
        (undeclared by the agent at exit)."""

    def next_frame(self, timeout_s: float = 0.1) -> Frame | None:
        """The next frame, or None after about timeout_s without one [s]."""

    def stats(self) -> dict:
        """The source's own figures for the agent's summary (`source`)."""

    def close(self) -> None: ...
