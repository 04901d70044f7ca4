"""Sensor sources behind one interface: `next_frame(timeout_s) -> Frame | None` plus
`finished` and `close()`.

* SimSource: an in-process sim2d body — its own Simulation holding only this robot's spec of
  the world's default fleet (robot k's spec and noise seed do not depend on the fleet size),
  or optionally the whole fleet (then its scans see the other robots' bodies, exactly as in
  the serial pipeline), paced to real time or as fast as possible.
* ZenohRawSource: raw `robot/<id>/raw/scan` and `raw/odom` topics from a driver; the
  callbacks only decode and enqueue, pairing happens in the consumer (each scan takes the
  latest odometry received before it).
"""

from __future__ import annotations

import logging
import queue
import time
from dataclasses import dataclass

from protocol.codec import decode
from protocol.errors import DecodeError
from protocol.messages import Odometry, Pose2, PoseStamped, Scan

from .errors import AgentError

log = logging.getLogger("mrmap.agent")


@dataclass(frozen=True)
class Frame:
    stamp: float  # sensor time [s]
    scan: Scan
    odom_pose: Pose2
    true_pose: Pose2 | None  # simulation only
    captured_at: float  # wall clock when the frame reached the agent [s]


class SimSource:
    """This robot's sim2d body; `duration_s` of sim time (0: unbounded)."""

    def __init__(self, world_name: str, robot_id: str, fleet_size: int, seed: int,
                 duration_s: float, fast: bool, sim_config=None, drop_late_s: float = 0.0,
                 fleet_bodies: bool = False):
        from sim2d.simulation import Simulation
        from sim2d.world import load_world

        world = load_world(world_name)
        fleet = world.default_robots(fleet_size, seed)
        specs = [s for s in fleet if s.robot_id == robot_id]
        if not specs:
            raise AgentError(f"robot {robot_id!r} is not one of the {fleet_size} default "
                             f"robots of world {world_name!r}")
        self.spec = specs[0]
        self.robot_id = robot_id
        # fleet_bodies: simulate the whole fleet (the same deterministic world as the serial
        # pipeline, other robots' bodies in this robot's scans) and keep this robot's frames;
        # costs the simulation of every robot in every agent
        bodies = fleet if fleet_bodies else [self.spec]
        self._sim = Simulation(world, bodies, seed=seed) if sim_config is None \
            else Simulation(world, bodies, seed=seed, config=sim_config)
        self._duration_s = duration_s
        self._fast = fast
        self._t0_wall: float | None = None
        self._pending: list = []
        self._drop_late_s = drop_late_s
        self.dropped = 0
        self.finished = False

    @property
    def start_pose(self) -> Pose2:
        return tuple(float(v) for v in self.spec.start_pose)

    def peek_scan(self) -> Scan:
        """The first scan, without consuming it (for warming up the matcher)."""
        while not self._pending:
            self._pending = [f for f in self._sim.step() if f.robot_id == self.robot_id]
        return self._pending[0].scan

    def next_frame(self, timeout_s: float = 0.1) -> Frame | None:
        f = None
        while f is None:
            while not self._pending:
                if self._duration_s > 0 and self._sim.time >= self._duration_s:
                    self.finished = True
                    return None
                self._pending = [f for f in self._sim.step() if f.robot_id == self.robot_id]
            f = self._pending.pop(0)
            if self._fast:
                break
            if self._t0_wall is None:
                self._t0_wall = time.monotonic() - float(f.stamp)
            delay = self._t0_wall + float(f.stamp) - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing the sensor to real time: the body's clock
            elif self._drop_late_s > 0 and -delay > self._drop_late_s:
                # like a real driver: a scan the agent is too late for is gone
                self.dropped += 1
                f = None
                continue
            break
        return Frame(float(f.stamp), f.scan, tuple(float(v) for v in f.odom_pose),
                     tuple(float(v) for v in f.true_pose), time.time())

    def close(self) -> None:
        pass


class ZenohRawSource:
    """Frames from raw topics; the agent declares the subscribers with `on_scan`/`on_odom`
    (or `on_truth`)."""

    def __init__(self, robot_id: str, idle_timeout_s: float = 0.0):
        self.robot_id = robot_id
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._odom: Pose2 | None = None
        self._truth: Pose2 | None = None
        self._idle_timeout_s = idle_timeout_s
        self._last_frame: float | None = None  # monotonic time of the last frame
        self.refused = 0
        self.finished = False

    # Zenoh threads: decode + enqueue only
    def on_scan(self, payload: bytes) -> None:
        self._enqueue(payload, Scan, "scan")

    def on_odom(self, payload: bytes) -> None:
        self._enqueue(payload, Odometry, "odom")

    def on_truth(self, payload: bytes) -> None:
        self._enqueue(payload, PoseStamped, "truth")

    def _enqueue(self, payload: bytes, cls, what: str) -> None:
        try:
            msg = decode(payload, expected_type=cls)
        except DecodeError as e:
            self.refused += 1
            log.warning("refused raw %s for %s: %s", what, self.robot_id, e)
            return
        if what != "scan" and msg.robot_id != self.robot_id:
            self.refused += 1
            log.warning("refused raw %s: robot_id %r on %s's key", what, msg.robot_id,
                        self.robot_id)
            return
        self._inbox.put((what, msg, time.time()))

    def next_frame(self, timeout_s: float = 0.1) -> Frame | None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                what, msg, at = self._inbox.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                if self._idle_timeout_s and self._last_frame is not None and \
                        time.monotonic() - self._last_frame > self._idle_timeout_s:
                    self.finished = True
                return None
            if what == "odom":
                self._odom = msg.pose
            elif what == "truth":
                self._truth = msg.pose
            elif self._odom is not None:
                self._last_frame = time.monotonic()
                return Frame(float(msg.stamp), msg, self._odom, self._truth, at)

    def close(self) -> None:
        pass
