"""The optional `robot/<id>/scan` stream: the robot's scans at its optimized poses, for
viewers, at most `max_rate_hz`, and only while a viewer's liveliness token is up.

Why off by default: a 541-beam scan is ~2.2 KB; 12 robots at 40 Hz would put ~1 MB/s on
the fleet's links for nobody. A viewer announces itself with `alive/viewer/<id>`; the
liveliness subscriber (history on) counts the tokens on Zenoh's thread, and `offer` is
one comparison while none is up. Scans go best effort with congestion drop: a viewer is
never allowed to slow the robot.
"""

from __future__ import annotations

import threading
import time

import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.messages import PoseScan, PoseStamped, Scan

DEFAULT_SCAN_RATE_HZ = 5.0  # a viewer draws the latest scan; more is invisible


class ScanStream:
    def __init__(self, session: zenoh.Session, fleet: str, robot_id: str,
                 max_rate_hz: float = DEFAULT_SCAN_RATE_HZ):
        self._robot_id = robot_id
        self._period_s = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
        self._lock = threading.Lock()
        self._viewers: set[str] = set()
        self._next_at = float("-inf")  # monotonic [s]
        self.sent = 0
        self._pub = session.declare_publisher(
            keys.scan_key(fleet, robot_id), reliability=zenoh.Reliability.BEST_EFFORT,
            congestion_control=zenoh.CongestionControl.DROP)
        self._sub = session.liveliness().declare_subscriber(
            keys.alive_viewers_wildcard_key(fleet), self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._viewers.add(key)
            else:
                self._viewers.discard(key)

    @property
    def watched(self) -> bool:
        """Whether any viewer's token is up."""
        return bool(self._viewers)

    def offer(self, pose, scan: Scan) -> bool:
        """Publish this scan if a viewer is up and the last one went out at least a period
        ago (wall clock: the rate is the network's, also in fast mode); returns whether it
        was sent."""
        if not self._viewers:
            return False
        now = time.monotonic()
        if now < self._next_at:
            return False
        self._next_at = now + self._period_s
        self._pub.put(encode(PoseScan(self._robot_id, tuple(pose), scan)))
        self.sent += 1
        return True

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()


class PosePublisher:
    """robot/<id>/pose for every frame, and the scan for viewers (ScanStream, rate-limited)."""

    def __init__(self, pose_pub, scan_stream: ScanStream):
        self._pose_pub = pose_pub
        self._scan_stream = scan_stream

    def publish(self, robot_id: str, stamp: float, pose, scan: Scan) -> None:
        self._pose_pub.put(encode(PoseStamped(robot_id, stamp, pose)))
        self._scan_stream.offer(pose, scan)
