"""The optional streams for viewers and recorders.

`robot/<id>/scan`: the robot's scans at its optimized poses, for
viewers, at most `max_rate_hz`, every k-th beam (at most `max_beams`), and only while a
viewer's liveliness token is up. `mrmap view` declares none: it draws each robot's latest
registration's scan, which the agent sends anyway; the stream is for a viewer that wants
scans at a steady rate.

Why off by default: a 541-beam scan is ~2.2 KB; 12 robots at 40 Hz would put ~1 MB/s on
the fleet's links for nobody. A viewer announces itself with `alive/viewer/<id>`; the
liveliness subscriber (history on) counts the tokens on Zenoh's thread, and `offer` is
one comparison while none is up. Scans go best effort with congestion drop: a viewer is
never allowed to slow the robot.

`robot/<id>/raw/frames` from an agent whose frames come from an in-process simulation or a
log (a driver publishes `raw/scan` and `raw/odom` itself): every frame, only while a
recorder's token (`alive/recorder/<id>`) is up, so a recording holds the raw data a later
`mrmap replay FILE.mcap` re-runs; best effort too, as many frames a put (one RawFrames
message) as fit one Zenoh batch (RAW_FRAMES_PUT_BYTES; at most RAW_FRAMES_PER_PUT): each
put costs the agent and the recorder's receiving threads a fixed share of CPU, so the
fewer puts the less either pays, and a message beyond a batch would go in fragments
(bench.raw_frames_cost). Each frame's optimized pose and true pose ride in the same batch:
the recorder subscribes to no such robot's 40 Hz pose and truth keys, so the agent's pose
and truth puts go to whoever else asks for them (a `mrmap view --poses stream`) or nowhere
(bench.viewer_recorder_streams).
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import zenoh

from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import PoseScan, RawFrames, Scan

DEFAULT_SCAN_RATE_HZ = 5.0  # a viewer draws the latest scan; more is invisible
# beams per viewer scan at most (every k-th beam): a viewer draws 360 endpoints, and each
# beam costs its decode, endpoint and Foxglove LaserScan work (541 beams: every 2nd)
DEFAULT_SCAN_MAX_BEAMS = 360
# a RawFrames put holds at most this many frames, and no more than fit RAW_FRAMES_PUT_BYTES
# (a 541-beam scan's frame is ~2.4 KB: 23 frames, ~0.6 s of a 40 Hz laser); a recording is
# written by stamps, so holding them that long is harmless
RAW_FRAMES_PER_PUT = 32
# [bytes] a put's scans' ranges plus RAW_FRAME_OVERHEAD_BYTES a frame stay within this: one
# Zenoh batch (65,535 bytes by default) with room for the key and the headers
RAW_FRAMES_PUT_BYTES = 56_000
RAW_FRAME_OVERHEAD_BYTES = 272  # [bytes] a frame's msgpack beside its ranges' (measured ~265)


def decimated(scan: Scan, max_beams: int) -> Scan:
    """The scan with every k-th beam (k the smallest giving <= max_beams), same first
    angle; the scan itself when it has no more."""
    n = len(scan.ranges)
    if max_beams <= 0 or n <= max_beams:
        return scan
    k = -(-n // max_beams)
    return replace(scan, angle_increment=scan.angle_increment * k, ranges=scan.ranges[::k])


def _best_effort(session: zenoh.Session, key: str):
    return session.declare_publisher(key, reliability=zenoh.Reliability.BEST_EFFORT,
                                     congestion_control=zenoh.CongestionControl.DROP)


class _Watchers:
    """The liveliness tokens under one wildcard, counted on Zenoh's thread."""

    def __init__(self, session: zenoh.Session, wildcard: str):
        self._lock = threading.Lock()
        self.keys: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(wildcard, self._on_token,
                                                            history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.keys.add(key)
            else:
                self.keys.discard(key)

    def close(self) -> None:
        self._sub.undeclare()


class RawFrameStream:
    """Raw scan + odometry of every frame while a recorder is up (sim and log sources), with
    its optimized pose and true pose (when every frame of the batch has one), a RawFrames
    put once frames_per_put frames are held or another would take them past put_bytes;
    frames held when the last recorder leaves are dropped, those held at close are sent."""

    def __init__(self, session: zenoh.Session, fleet: str, robot_id: str,
                 frames_per_put: int = RAW_FRAMES_PER_PUT,
                 put_bytes: int = RAW_FRAMES_PUT_BYTES):
        self._robot_id = robot_id
        self._frames_per_put = max(1, frames_per_put)
        self._put_bytes = put_bytes
        self._held_bytes = 0
        self._recorders = _Watchers(session, keys.alive_recorders_wildcard_key(fleet))
        self._pub = _best_effort(session, keys.raw_frames_key(fleet, robot_id))
        self._stamps: list[float] = []
        self._odom: list = []
        self._scans: list[Scan] = []
        self._poses: list = []
        self._truth: list = []
        self.sent = 0  # frames put
        self.puts = 0

    @property
    def recorded(self) -> bool:
        """Whether any recorder's token is up."""
        return bool(self._recorders.keys)

    def offer(self, scan: Scan, stamp: float, odom_pose, pose=None, true_pose=None) -> bool:
        """Hold this frame (pose: its optimized pose, true_pose: the simulation's; None when
        there is none) for the next put if a recorder is up; returns whether it was taken."""
        if not self._recorders.keys:
            self._clear()
            return False
        frame_bytes = scan.ranges.nbytes + RAW_FRAME_OVERHEAD_BYTES
        self._stamps.append(float(stamp))
        self._odom.append(tuple(odom_pose))
        self._scans.append(scan)
        if pose is not None:
            self._poses.append(tuple(pose))
        if true_pose is not None:
            self._truth.append(tuple(true_pose))
        self._held_bytes += frame_bytes
        if len(self._stamps) >= self._frames_per_put \
                or self._held_bytes + frame_bytes > self._put_bytes:
            self.flush()
        return True

    def flush(self) -> int:
        """Put the frames held (if any); returns how many. A pose column goes with them
        only when it has a pose for every frame (RawFrames: one per frame or none)."""
        n = len(self._stamps)
        if n:
            self._pub.put(encode(RawFrames(
                self._robot_id, tuple(self._stamps), tuple(self._odom), tuple(self._scans),
                tuple(self._poses) if len(self._poses) == n else (),
                tuple(self._truth) if len(self._truth) == n else ())))
            self.sent += n
            self.puts += 1
            self._clear()
        return n

    def _clear(self) -> None:
        self._stamps, self._odom, self._scans, self._poses, self._truth = [], [], [], [], []
        self._held_bytes = 0

    def close(self) -> None:
        if self._recorders.keys:
            self.flush()
        self._recorders.close()
        self._pub.undeclare()


class ScanStream:
    def __init__(self, session: zenoh.Session, fleet: str, robot_id: str,
                 max_rate_hz: float = DEFAULT_SCAN_RATE_HZ,
                 max_beams: int = DEFAULT_SCAN_MAX_BEAMS):
        self._robot_id = robot_id
        self._max_beams = max_beams
        self._period_s = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
        self._next_at = float("-inf")  # monotonic [s]
        self.sent = 0
        self._pub = _best_effort(session, keys.scan_key(fleet, robot_id))
        self._viewers = _Watchers(session, keys.alive_viewers_wildcard_key(fleet))

    @property
    def watched(self) -> bool:
        """Whether any viewer's token is up."""
        return bool(self._viewers.keys)

    def offer(self, pose, scan: Scan) -> bool:
        """Publish this scan if a viewer is up and the last one went out at least a period
        ago (wall clock: the rate is the network's, also in fast mode); returns whether it
        was sent."""
        if not self._viewers.keys:
            return False
        now = time.monotonic()
        if now < self._next_at:
            return False
        self._next_at = now + self._period_s
        self._pub.put(encode(PoseScan(self._robot_id, tuple(pose),
                                      decimated(scan, self._max_beams))))
        self.sent += 1
        return True

    def close(self) -> None:
        self._viewers.close()
        self._pub.undeclare()


class ViewerStreams:
    """A tracked frame's scan for viewers (ScanStream, rate-limited) and raw frame for
    recorders (RawFrameStream; None with a driver's stream)."""

    def __init__(self, scan_stream: ScanStream, raw: RawFrameStream | None = None):
        self._scan_stream = scan_stream
        self._raw = raw

    def offer(self, frame, pose) -> None:
        """frame: robot_agent.sources.Frame (stamp, scan, odom_pose)."""
        self._scan_stream.offer(pose, frame.scan)
        if self._raw is not None:
            self._raw.offer(frame.scan, frame.stamp, frame.odom_pose, pose, frame.true_pose)

    def close(self) -> None:
        self._scan_stream.close()
        if self._raw is not None:
            self._raw.close()
