"""The viewer's state as Foxglove messages, on the channels of one foxglove.Context: a
WebSocket server (`foxglove.start_server`) and/or an MCAP file (`foxglove.open_mcap`) are
sinks of that context.

Topics (frame "map": x right, y up, metres; every timestamp is the wall clock, so the
live 3D panel needs no time sync with the robots' sensor clocks):
  /map                      foxglove.Grid, the shown level's tiles as one RGBA grid
                            (occupied black, free white, never observed transparent):
                            live every SLOW_PERIOD_S, into a recording every
                            RECORD_MAP_PERIOD_S (two channels of one topic, told apart by
                            their metadata, each sink filtering out the other's)
  /tf                       foxglove.FrameTransform map -> <robot id>, per robot
  /robots/<id>/trajectory   foxglove.PosesInFrame
  /robots/<id>/scan         foxglove.LaserScan, the latest scan at its optimized pose
  /center/stats             JSON: the center's stats and the roster
"""

from __future__ import annotations

import math
import threading
import time

import foxglove
import numpy as np
from foxglove.channels import (
    FrameTransformChannel,
    GridChannel,
    LaserScanChannel,
    PosesInFrameChannel,
)
from foxglove.messages import (
    FrameTransform,
    Grid,
    LaserScan,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    PosesInFrame,
    Quaternion,
    Timestamp,
    Vector2,
    Vector3,
)

from .map_image import MapImage, map_rgba
from .state import ViewState

MAP_FRAME = "map"
# the whole-map Grid (~4 bytes a cell), the trajectories (whole trails, thousands of poses
# per robot) and the stats: at most this often
SLOW_PERIOD_S = 1.0
POSE_PERIOD_S = 0.1  # the transforms and new scans
# the recording's whole-map Grid at most this often, and only when a tile changed: once a
# second it was 61-85 % of a recording's payload bytes (its compressed share is small:
# the raw scans were ~80 % of the file, see scan_pack); the final map is written at the end
RECORD_MAP_PERIOD_S = 5.0
# channel metadata naming the one sink a channel is for (absent: every sink)
SINK_METADATA_KEY = "mrmap_sink"
LIVE_SINK, RECORD_SINK = "live", "record"

# a trajectory message holds at most this many poses (every k-th point and the last): a
# PosesInFrame replaces the whole trail each second, so its cost and its bytes in a
# recording would otherwise grow with the run
TRAJECTORY_MAX_POSES = 2000
RGBA_FIELDS = [PackedElementField(name=n, offset=k, type=PackedElementFieldNumericType.Uint8)
               for k, n in enumerate(("red", "green", "blue", "alpha"))]


def for_live(channel: foxglove.ChannelDescriptor) -> bool:
    """The live server's channel filter: every channel but the recording's own."""
    return (channel.metadata or {}).get(SINK_METADATA_KEY) != RECORD_SINK


def for_record(channel: foxglove.ChannelDescriptor) -> bool:
    """The MCAP writer's channel filter: every channel but the live server's own."""
    return (channel.metadata or {}).get(SINK_METADATA_KEY) != LIVE_SINK


def _stamp(t: float) -> Timestamp:
    return Timestamp.from_epoch_secs(t)


def _quaternion(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pose(x: float, y: float, theta: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_quaternion(theta))


class TrailPoses:
    """One robot's trail as foxglove Poses, built once per point: making a Pose is ~3 us,
    and a whole trail is sent every SLOW_PERIOD_S."""

    def __init__(self):
        self.poses: list[Pose] = []
        self.taken = 0  # trail points taken so far, the dropped front ones included

    def update(self, trail: list[tuple[float, float]], dropped: int) -> list[Pose]:
        """The poses of `trail` (RobotView.trail; `dropped` points gone from its front),
        decimated to at most TRAJECTORY_MAX_POSES."""
        total = dropped + len(trail)
        if total < self.taken:  # a new trajectory (the robot's stamps started over)
            self.poses, self.taken = [], dropped
        start = max(self.taken, dropped) - dropped
        self.poses += [_pose(x, y, 0.0) for x, y in trail[start:]]
        self.taken = total
        if len(self.poses) > len(trail):
            del self.poses[:len(self.poses) - len(trail)]
        if len(self.poses) <= TRAJECTORY_MAX_POSES:
            return self.poses
        step = math.ceil(len(self.poses) / (TRAJECTORY_MAX_POSES - 1))
        return self.poses[::step] + self.poses[-1:]


def map_grid(state: ViewState, now: float, kept: MapImage | None = None) -> Grid | None:
    """The shown level's tiles as one RGBA foxglove.Grid (None: no tile yet); kept: the
    image kept between calls (MapImage)."""
    image = map_rgba(state, kept)
    if image is None:
        return None
    rgba, (x0, y0), cell = image
    cols = rgba.shape[1]
    return Grid(timestamp=_stamp(now), frame_id=MAP_FRAME, pose=_pose(x0, y0, 0.0),
                column_count=cols, cell_size=Vector2(x=cell, y=cell), row_stride=cols * 4,
                cell_stride=4, fields=RGBA_FIELDS, data=rgba.tobytes())


class ResendOnSubscribe(foxglove.ServerListener):
    """The server's listener: a subscription asks the bridge to publish everything anew."""

    def __init__(self, resend: threading.Event):
        self._resend = resend

    def on_subscribe(self, client, channel) -> None:
        self._resend.set()


class _MapOutput:
    """One sink's /map channel: the Grid at most every `period_s`, when tiles changed."""

    def __init__(self, context: foxglove.Context, sink: str, period_s: float):
        self.channel = GridChannel("/map", context=context,
                                   metadata={SINK_METADATA_KEY: sink})
        self.sink = sink
        self.period_s = period_s
        self.counter = -1  # the state's change number published up to
        self.next_at = 0.0  # monotonic [s]
        self.published = 0


class FoxgloveBridge:
    """Publishes `state` on `context`'s channels from its own thread (start/close); `live`
    and `record`: which sinks the context has (the map's rate differs between them)."""

    def __init__(self, state: ViewState, context: foxglove.Context, live: bool = True,
                 record: bool = False):
        self._state = state
        self._context = context
        self._maps = [_MapOutput(context, sink, period) for sink, period, wanted in (
            (LIVE_SINK, SLOW_PERIOD_S, live), (RECORD_SINK, RECORD_MAP_PERIOD_S, record))
            if wanted]
        self._tf = FrameTransformChannel("/tf", context=context)
        self._stats = foxglove.Channel("/center/stats", context=context)
        self._trajectories: dict[str, PosesInFrameChannel] = {}
        self._trails: dict[str, TrailPoses] = {}
        self._scans: dict[str, LaserScanChannel] = {}
        self._scan_sent: dict[str, object] = {}
        self._map_image = MapImage()
        # a client that subscribes gets the map and the latest scans at the next tick: they
        # are published only when they change, and a sink keeps no backlog
        self.resend = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = {"grid": 0, "transform": 0, "trajectory": 0, "scan": 0, "stats": 0}

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="viewer-foxglove", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_map = 0.0
        while not self._stop.is_set():
            now = time.time()
            if self.resend.is_set():  # a live client subscribed
                self.resend.clear()
                self._scan_sent, next_map = {}, 0.0
                for out in self._maps:
                    if out.sink == LIVE_SINK:
                        out.counter, out.next_at = -1, 0.0
            self.publish_map(now)
            slow = time.monotonic() >= next_map
            if slow:
                next_map = time.monotonic() + SLOW_PERIOD_S
                self.publish_stats(now)
            self.publish_robots(now, trajectories=slow)
            self._stop.wait(POSE_PERIOD_S)

    def publish_map(self, now: float, final: bool = False, clock: float | None = None) -> None:
        """The Grid to each sink whose period is up (final: to every sink) and whose last
        one misses a tile change; drawn once for all of them. now: its stamp [s, Unix];
        clock: monotonic now [s] (None: read it)."""
        grid = None
        clock = time.monotonic() if clock is None else clock
        for out in self._maps:
            if (not final and clock < out.next_at) or not out.channel.has_sinks():
                continue  # not due, or no one takes it: a live server with no client
            tiles_changed = max((t.changed for t in self._state.tiles_since(out.counter)),
                                default=None)
            if tiles_changed is None:
                continue
            if grid is None:
                grid = map_grid(self._state, now, self._map_image)
                if grid is None:
                    return
            out.channel.log(grid)
            out.counter, out.next_at = tiles_changed, clock + out.period_s
            out.published += 1
            self.published["grid"] += 1

    def grids_published(self) -> dict[str, int]:
        """Grids logged so far, by sink (live, record)."""
        return {out.sink: out.published for out in self._maps}

    def publish_robots(self, now: float, trajectories: bool = True) -> None:
        """Each robot's transform, trajectory (trajectories, or a new robot) and new scan,
        each made only for a channel that a sink takes (channels are made on a robot's
        first sight either way, so that a client sees them advertised). The trails are
        copied only when a trajectory is to be made (ViewState.robots)."""
        new_robot = not set(self._state.robot_ids()) <= self._trajectories.keys()
        trails = new_robot or (trajectories and any(channel.has_sinks() for channel
                                                    in self._trajectories.values()))
        for r in self._state.robots(trails=trails):
            if r.pose is None:
                continue
            x, y, th = r.pose
            if self._tf.has_sinks():
                self._tf.log(FrameTransform(timestamp=_stamp(now), parent_frame_id=MAP_FRAME,
                                            child_frame_id=r.robot_id,
                                            translation=Vector3(x=x, y=y, z=0.0),
                                            rotation=_quaternion(th)))
                self.published["transform"] += 1
            if trails and (trajectories or r.robot_id not in self._trajectories):
                # a new robot's at once
                self._log_trajectory(r.robot_id, r.trail, r.trail_dropped, now)
            scan_channel = self._scan_channel(r.robot_id)
            if (r.scan_raw is not None and self._scan_sent.get(r.robot_id) is not r.scan_raw
                    and scan_channel.has_sinks()):
                self._scan_sent[r.robot_id] = r.scan_raw
                self._log_scan(scan_channel, r.scan_pose, r.scan_raw, now)

    def _log_trajectory(self, robot_id: str, trail, dropped: int, now: float) -> None:
        channel = self._trajectories.get(robot_id)
        if channel is None:
            channel = self._trajectories[robot_id] = PosesInFrameChannel(
                f"/robots/{robot_id}/trajectory", context=self._context)
            self._trails[robot_id] = TrailPoses()
        if not channel.has_sinks():
            return
        poses = self._trails[robot_id].update(trail, dropped)
        channel.log(PosesInFrame(timestamp=_stamp(now), frame_id=MAP_FRAME, poses=poses))
        self.published["trajectory"] += 1

    def _scan_channel(self, robot_id: str) -> LaserScanChannel:
        channel = self._scans.get(robot_id)
        if channel is None:
            channel = self._scans[robot_id] = LaserScanChannel(f"/robots/{robot_id}/scan",
                                                               context=self._context)
        return channel

    def _log_scan(self, channel: LaserScanChannel, pose, scan, now: float) -> None:
        n = len(scan.ranges)
        ranges = np.where(np.asarray(scan.ranges) < scan.range_max, scan.ranges, np.inf)
        channel.log(LaserScan(timestamp=_stamp(now), frame_id=MAP_FRAME, pose=_pose(*pose),
                              start_angle=float(scan.angle_min),
                              end_angle=float(scan.angle_min + (n - 1) * scan.angle_increment),
                              ranges=ranges.astype(np.float64).tolist()))
        self.published["scan"] += 1

    def publish_stats(self, now: float) -> None:
        if not self._stats.has_sinks():
            return
        s = self._state.stats
        robots = self._state.robots(trails=False)
        doc = {"stamp": now, "center_alive": self._state.center_alive,
               "robots_alive": sorted(r.robot_id for r in robots if r.alive),
               "tiles": self._state.tile_count()}
        if s is not None:
            doc.update({"queue_depth": s.queue_depth, "registered": s.registered,
                        "rejected": s.rejected, "latency_p50_ms": s.latency_p50_ms,
                        "latency_p99_ms": s.latency_p99_ms})
        self._stats.log(doc)
        self.published["stats"] += 1

    def close(self) -> None:
        """Stop the publishing thread, then publish the final map, robots and stats once
        (a short run's recording ends with the state it reached)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10.0)
            if not self._thread.is_alive():
                now = time.time()
                self.publish_map(now, final=True)
                self.publish_stats(now)
                self.publish_robots(now)
