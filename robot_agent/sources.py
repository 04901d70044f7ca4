"""Sensor sources behind one interface (`robot_agent.source.Source`): `next_frame(timeout_s)
-> Frame | None`, `finished`, `start_pose`, `warm_up_scan()`, `subscribe()`, `stats()`,
`close()`.

* SimSource: an in-process sim2d body — its own Simulation holding only this robot's spec of
  the world's default fleet (robot k's spec and noise seed do not depend on the fleet size),
  or optionally the whole fleet (then its scans see the other robots' bodies, exactly as in
  the serial pipeline), paced to real time or as fast as possible. SensorTiming counts what
  a paced source captured, dropped (the agent was too late for it) and handed over late.
* ZenohRawSource: raw `robot/<id>/raw/scan` and `raw/odom` topics from a driver; the
  callbacks only decode and enqueue, pairing happens in the consumer (each scan takes the
  odometry at its stamp, interpolated). A frame's capture time is the driver's put (the
  sample's Zenoh timestamp, when the driver stamps it and the clocks agree), else its
  arrival; `stats()["stages_ms"]` says where the time went (robot_agent.stage_times).
"""

from __future__ import annotations

import logging
import queue
import time
from collections import deque
from dataclasses import dataclass

from mrmap.protocol import keys
from mrmap.protocol.codec import decode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Odometry, Pose2, PoseStamped, Scan
from mrmap.protocol.se2 import wrap

from .errors import AgentError
from .stage_times import StageTimes, put_time

log = logging.getLogger("mrmap.agent")
FIRST_WORK = 20  # a paced source's first frames whose work is kept one by one (summary)


@dataclass(frozen=True)
class Frame:
    stamp: float  # sensor time [s]
    scan: Scan
    odom_pose: Pose2
    true_pose: Pose2 | None  # simulation only
    # Unix time [s] of the capture: a paced sim scan's instant on the run's clock, a driver's
    # put when its stamp is plausible (stage_times.put_time), else when the frame reached
    # the agent (so capture -> ack latency includes any backlog)
    captured_at: float


def sensor_frame(frame: Frame) -> Frame:
    """A frame whose scan has a mount (the laser off the base) as the laser's own: its
    odometry (and truth) composed with the mount, the scan's mount then none. The pipeline
    maps the sensor frame, so its poses are the laser's (as a CARMEN log stores them)."""
    mount = frame.scan.mount
    if tuple(mount) == (0.0, 0.0, 0.0):
        return frame
    from dataclasses import replace

    from mrmap.protocol.se2 import compose

    def at_laser(pose):
        return None if pose is None else tuple(float(v) for v in compose(pose, mount))

    return replace(frame, scan=replace(frame.scan, mount=(0.0, 0.0, 0.0)),
                   odom_pose=at_laser(frame.odom_pose), true_pose=at_laser(frame.true_pose))


class SensorTiming:
    """Real-time accounting of a paced sensor stream (what "dropped" means).

    Every scan has a capture instant: the wall-clock time its sensor produced it (a paced
    sim body: the run's start plus the scan's stamp). It is *captured* once that instant has
    passed while the agent runs. The agent then either takes it (handed over; its *lag* is
    hand-over time minus capture instant) or, when it comes for it more than `drop_late_s`
    after the capture instant, the scan is *dropped*: never optimized because the agent fell
    behind real time, as a driver whose queue holds drop_late_s / period scans overwrites
    the oldest (drop_late_s = one scan period: a queue of one, the newest scan only).
    drop_late_s = 0 never drops (the agent falls behind instead); a scan handed over more
    than one scan period late is counted *late* either way. work: wall time from a hand-over
    to the agent's next request (its matching, tile installs, publishing). CPU: CPU time
    [s] of the whole process (all threads: matching, Zenoh, tile installs) from the first
    capture instant to the last hand-over: cpu_percent is the agent's load on one core.
    """

    def __init__(self, period_s: float, drop_late_s: float = 0.0):
        self.period_s = float(period_s)
        self.drop_late_s = float(drop_late_s)
        self.captured = 0
        self.dropped = 0
        self.late = 0
        self.lags_s: list[float] = []
        self.work_s: list[float] = []
        self.dropped_at_s: list[float] = []  # when (since start) the first 100 drops were
        # the first FIRST_WORK frames' work on this thread [CPU s]: beside first_work_ms'
        # wall time, whether a slow start computes or waits for a core
        self.first_work_cpu_s: list[float] = []
        self._handed_at: float | None = None
        self._handed_cpu: float | None = None
        self._cpu0: float | None = None
        self._wall0: float | None = None
        self._cpu = 0.0
        self._wall = 0.0
        self.ready_lag_s = 0.0  # ready this long after the first capture instant (< 0: early)
        self.start_epoch_s = 0.0  # the first capture instant [s, Unix time]

    def start(self, ready_lag_s: float = 0.0) -> None:
        """At the first capture instant; the source was ready ready_lag_s after it."""
        self._cpu0, self._wall0 = time.process_time(), time.monotonic()
        self.ready_lag_s = float(ready_lag_s)
        self.start_epoch_s = time.time() - max(0.0, self.ready_lag_s)

    def asked(self) -> None:
        """The agent asks for its next scan: the time since the last hand-over was its work
        on that scan (matching, tile installs, publishing) [wall s]."""
        if self._handed_at is not None:
            self.work_s.append(time.monotonic() - self._handed_at)
            self._handed_at = None
        if self._handed_cpu is not None:
            self.first_work_cpu_s.append(time.thread_time() - self._handed_cpu)
            self._handed_cpu = None

    def take(self, lag_s: float) -> bool:
        """A scan whose capture instant passed lag_s ago is asked for: True to hand it over,
        False when it is dropped."""
        self.captured += 1
        if self.drop_late_s > 0 and lag_s > self.drop_late_s:
            self.dropped += 1
            if self._wall0 is not None and len(self.dropped_at_s) < 100:
                self.dropped_at_s.append(round(time.monotonic() - self._wall0, 3))
            return False
        self.late += lag_s > self.period_s
        self.lags_s.append(max(0.0, lag_s))
        self._handed_at = time.monotonic()
        if len(self.first_work_cpu_s) < FIRST_WORK:
            self._handed_cpu = time.thread_time()
        if self._cpu0 is not None:
            self._cpu = time.process_time() - self._cpu0
            self._wall = time.monotonic() - self._wall0
        return True

    def summary(self) -> dict:
        return {"captured": self.captured, "dropped": self.dropped, "late": self.late,
                "drop_late_ms": round(1e3 * self.drop_late_s, 3),
                "dropped_at_s": self.dropped_at_s,
                "first_work_ms": [round(1e3 * w, 2) for w in self.work_s[:FIRST_WORK]],
                "first_work_cpu_ms": [round(1e3 * w, 2) for w in self.first_work_cpu_s],
                "lag_ms": _ms_percentiles(self.lags_s),
                "work_ms": _ms_percentiles(self.work_s),
                "ready_lag_s": round(self.ready_lag_s, 3),
                "start_epoch_s": round(self.start_epoch_s, 3),
                "cpu_s": round(self._cpu, 3), "wall_s": round(self._wall, 3),
                "cpu_percent": round(100.0 * self._cpu / self._wall, 2) if self._wall else 0.0}


def _ms_percentiles(values_s: list[float]) -> dict:
    v = sorted(values_s)
    if not v:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {"p50": round(1e3 * v[len(v) // 2], 3),
            "p99": round(1e3 * v[min(len(v) - 1, int(0.99 * len(v)))], 3),
            "max": round(1e3 * v[-1], 3)}


class SimSource:
    """This robot's sim2d body; `duration_s` of sim time (0: unbounded).

    Paced (not fast): scan k is captured at start + stamp_k (start: `start_at` [s, Unix
    time] if given, so that every agent of a run senses on one clock, else the first call);
    an agent not ready by start_at has its missed scans dropped (drop_late_s > 0) or late.
    Frame.captured_at is that capture instant. See SensorTiming for dropped/late.

    stop_at [s, Unix time] (paced only): no scan is captured at or after it, so every source
    of a fleet given one stop_at ends at one instant; past it (or past its duration, if that
    came first) the source yields nothing and reports `finished` only SETTLE_AFTER_STOP_S
    after stop_at, so no process of the fleet closes (summary files, sessions) while
    another's last registrations are in flight."""

    SETTLE_AFTER_STOP_S = 1.0  # [s] far above a registration's round trip (p99 tens of ms)

    publishes_truth = True  # the agent publishes this body's true pose
    odometry_survives_restart = False  # a restarted agent's body starts over

    def __init__(self, world_name: str, robot_id: str, fleet_size: int, seed: int,
                 duration_s: float, fast: bool, sim_config=None, drop_late_s: float = 0.0,
                 fleet_bodies: bool = False, start_at: float | None = None,
                 stop_at: float | None = None):
        from mrmap.sim2d.simulation import Simulation
        from mrmap.sim2d.world import load_world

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
        self._only = None if fleet_bodies else 0  # own body alone: its frame is frames[0]
        self._duration_s = duration_s
        self._fast = fast
        self._start_at = start_at
        self._stop_at = None if stop_at is None or fast else float(stop_at)
        self._t0_wall: float | None = None  # monotonic clock of sim time 0
        self._t0_epoch = 0.0  # the same instant on the Unix clock
        self._pending: list = []
        self.timing = SensorTiming(1.0 / self._sim.config.lidar.rate_hz, drop_late_s)
        self.finished = False

    @property
    def dropped(self) -> int:
        return self.timing.dropped

    @property
    def captured(self) -> int:
        return self.timing.captured

    def stats(self) -> dict:
        """SensorTiming.summary() (captured, dropped, late, lag, CPU)."""
        return self.timing.summary()

    @property
    def start_pose(self) -> Pose2:
        return tuple(float(v) for v in self.spec.start_pose)

    def _own_frames(self) -> list:
        frames = self._sim.step()
        if self._only is not None:
            return frames
        return [f for f in frames if f.robot_id == self.robot_id]

    def peek_scan(self) -> Scan:
        """The first scan, without consuming it (for warming up the matcher)."""
        while not self._pending:
            self._pending = self._own_frames()
        return self._pending[0].scan

    def warm_up_scan(self) -> Scan:
        """The first scan (peek_scan): the kernels warm on this sensor's own geometry."""
        return self.peek_scan()

    def subscribe(self, session, fleet: str, robot_id: str) -> list:
        return []  # in-process: nothing to listen to

    def _start_clock(self) -> None:
        now_mono, now_epoch = time.monotonic(), time.time()
        start = now_epoch if self._start_at is None or self._fast else float(self._start_at)
        self._t0_wall = now_mono + (start - now_epoch)
        self._t0_epoch = start
        if self._t0_wall > now_mono:
            time.sleep(self._t0_wall - now_mono)  # every agent of the run starts together
        self.timing.start(ready_lag_s=now_epoch - start)

    def next_frame(self, timeout_s: float = 0.1) -> Frame | None:
        self.timing.asked()
        while True:
            while not self._pending:
                if self._duration_s > 0 and self._sim.time >= self._duration_s:
                    if self._stop_at is not None:  # done early: it still ends with the fleet
                        return self._settle(timeout_s)
                    self.finished = True
                    return None
                self._pending = self._own_frames()
            if self._t0_wall is None:
                self._start_clock()
            if self._stop_at is not None and \
                    self._t0_epoch + float(self._pending[0].stamp) >= self._stop_at:
                return self._settle(timeout_s)
            f = self._pending.pop(0)
            if self._fast:
                self.timing.take(0.0)
                return self._frame(f, time.time())
            due = self._t0_wall + float(f.stamp)
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)  # pacing the sensor to real time: the body's clock
            if self.timing.take(time.monotonic() - due):
                return self._frame(f, self._t0_epoch + float(f.stamp))

    def _settle(self, timeout_s: float) -> None:
        """Past stop_at: wait (at most timeout_s) and finish SETTLE_AFTER_STOP_S after it."""
        left = self._stop_at + self.SETTLE_AFTER_STOP_S - time.time()
        if left <= 0:
            self.finished = True
        else:
            time.sleep(min(timeout_s, left))
        return None

    @staticmethod
    def _frame(f, captured_at: float) -> Frame:
        odom, true = f.odom_pose, f.true_pose
        return Frame(float(f.stamp), f.scan, (float(odom[0]), float(odom[1]), float(odom[2])),
                     (float(true[0]), float(true[1]), float(true[2])), captured_at)

    def close(self) -> None:
        pass


# a stamp this far [s] behind a stream's newest: its clock started over, not a late sample
TIME_RESTART_S = 1.0


class StampedPoses:
    """The recent poses of one stream (odometry or truth) by stamp, looked up at a scan's
    stamp: the pose of that stamp, linear between the two around it (angle the short way),
    or None while no pose at or after it has come (`latest` then gives the newest)."""

    def __init__(self, keep: int = 400):
        self._poses: deque[tuple[float, Pose2]] = deque(maxlen=keep)

    def add(self, stamp: float, pose: Pose2) -> None:
        if self._poses and stamp <= self._poses[-1][0]:
            if stamp == self._poses[-1][0]:
                self._poses[-1] = (stamp, pose)
                return
            if stamp > self._poses[-1][0] - TIME_RESTART_S:
                return  # out of order: the stream is read forward only
            self._poses.clear()  # its clock started over (a restarted driver)
        self._poses.append((float(stamp), pose))

    def __bool__(self) -> bool:
        return bool(self._poses)

    def latest(self) -> Pose2 | None:
        return self._poses[-1][1] if self._poses else None

    def ahead(self, stamp: float) -> bool:
        """No pose at or after `stamp` yet (it may still come)."""
        return not self._poses or self._poses[-1][0] < stamp

    def extrapolated(self, stamp: float, max_ahead_s: float) -> Pose2 | None:
        """The pose at `stamp` up to max_ahead_s [s] after the newest, at the velocity of
        the newest two (None: fewer than two, or too far ahead). Why: a driver's odometry
        runs at its own rate, and waiting for the sample after a scan costs up to one
        odometry period of latency; over a period the velocity hardly changes."""
        poses = self._poses
        if len(poses) < 2:
            return None
        (t0, p0), (t1, p1) = poses[-2], poses[-1]
        ahead = stamp - t1
        if ahead < 0.0 or ahead > max_ahead_s or t1 <= t0:
            return None
        a = ahead / (t1 - t0)
        return (p1[0] + a * (p1[0] - p0[0]), p1[1] + a * (p1[1] - p0[1]),
                wrap(p1[2] + a * wrap(p1[2] - p0[2])))

    def at(self, stamp: float) -> Pose2 | None:
        """The pose at `stamp`, or None if it is not between the oldest and newest kept."""
        poses = self._poses
        if not poses or poses[-1][0] < stamp or stamp < poses[0][0]:
            return None
        after = len(poses) - 1
        while after > 0 and poses[after - 1][0] >= stamp:
            after -= 1
        t1, p1 = poses[after]
        if t1 == stamp:
            return p1
        t0, p0 = poses[after - 1]
        a = (stamp - t0) / (t1 - t0)
        dt = wrap(p1[2] - p0[2])
        theta = wrap(p0[2] + a * dt)
        return (p0[0] + a * (p1[0] - p0[0]), p0[1] + a * (p1[1] - p0[1]), theta)


class ZenohRawSource:
    """Frames from raw topics; the agent declares the subscribers with `on_scan`/`on_odom`
    (or `on_truth`). Each scan takes the odometry (and truth) at its own stamp, interpolated
    between the two around it: a driver's odometry runs at its own rate (a ROS base at 50 Hz
    beside a 40 Hz lidar: the latest odometry was up to 20 ms off the scan), and Zenoh keeps
    the order within a key, not across keys (the fault topology's first frame came before
    its truth). A scan waits up to PAIR_WAIT_S for odometry at or after its stamp, then takes
    the newest (counted as `unpaired`); a scan older than all kept odometry is discarded.
    With ODOM_EXTRAPOLATE_S > 0 a scan up to that far past the newest odometry does not
    wait: it takes the odometry extrapolated to its stamp (counted as `extrapolated`)."""

    PAIR_WAIT_S = 0.1
    ODOM_EXTRAPOLATE_S = 0.0  # [s] 0: wait for the odometry after the scan (msgpack drivers)
    publishes_truth = False  # the driver publishes its own
    odometry_survives_restart = True  # the driver runs on across an agent restart
    start_pose = None  # unknown: the agent must be given --initial-pose

    def __init__(self, robot_id: str, idle_timeout_s: float = 0.0, drop_late_s: float = 0.0):
        """drop_late_s > 0: a scan captured more than that long ago [s] is dropped when a
        newer one is already waiting (an agent behind real time catches up on the newest
        scan instead of working through a backlog); 0: every scan is handed over."""
        self.robot_id = robot_id
        self.drop_late_s = float(drop_late_s)
        self.dropped = 0  # scans dropped for a newer one (drop_late_s)
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._odom = StampedPoses()
        self._truth = StampedPoses()
        self._waiting: deque[tuple[Scan, float, float]] = deque()  # (scan, at, since)
        self._idle_timeout_s = idle_timeout_s
        self._last_frame: float | None = None  # monotonic time of the last frame
        self.refused = 0
        self.unpaired = 0  # scans that took the newest odometry, not their stamp's
        self.extrapolated = 0  # scans that took the odometry extrapolated to their stamp
        self.stages = StageTimes()
        self.finished = False

    def warm_up_scan(self) -> None:
        return None  # no scan before the driver's first: warm again on it

    def subscribe(self, session, fleet: str, robot_id: str) -> list:
        """The driver's raw scan, odometry and truth keys of this robot."""
        return [session.declare_subscriber(
                    keys.raw_scan_key(fleet, robot_id),
                    lambda s: self.on_scan(s.payload.to_bytes(), sample_put_time(s))),
                session.declare_subscriber(keys.raw_odom_key(fleet, robot_id),
                                           lambda s: self.on_odom(s.payload.to_bytes())),
                session.declare_subscriber(keys.truth_key(fleet, robot_id),
                                           lambda s: self.on_truth(s.payload.to_bytes()))]

    # Zenoh threads: decode + enqueue only
    def on_scan(self, payload: bytes, put_at: float | None = None) -> None:
        """put_at: the driver's put [s, Unix time] (None: unknown, the arrival counts)."""
        self._enqueue(payload, Scan, "scan", put_at)

    def on_odom(self, payload: bytes) -> None:
        self._enqueue(payload, Odometry, "odom")

    def on_truth(self, payload: bytes) -> None:
        self._enqueue(payload, PoseStamped, "truth")

    def _enqueue(self, payload: bytes, cls, what: str, put_at: float | None = None) -> None:
        received = time.time()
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
        self._queue(what, msg, put_at, received)

    def _queue(self, what: str, msg, put_at: float | None, received: float) -> None:
        """Hand a decoded message to the consumer; a scan's stages are recorded."""
        at = put_time(put_at, received)
        if what == "scan":
            if at != received:
                self.stages.add("link", received - at)
            self.stages.add("decode", time.time() - received)
        self._inbox.put((what, msg, at))

    def next_frame(self, timeout_s: float = 0.1) -> Frame | None:
        deadline = time.monotonic() + timeout_s
        self._take_queued()  # everything that came: a backlog shows as waiting scans
        while True:
            frame = self._paired()
            if frame is not None:
                self._last_frame = time.monotonic()
                self.stages.add("to_agent", time.time() - frame.captured_at)
                return frame
            now = time.monotonic()
            if now >= deadline:  # also while samples keep coming: the caller checks its stop
                if self._idle_timeout_s and self._last_frame is not None and \
                        now - self._last_frame > self._idle_timeout_s:
                    self.finished = True
                return None
            wait = deadline - now
            if self._waiting:  # wake when the oldest scan has waited long enough
                wait = min(wait, self._waiting[0][2] + self.PAIR_WAIT_S - now)
            try:
                self._take(*self._inbox.get(timeout=max(0.0, wait)))
            except queue.Empty:
                continue

    def _take(self, what: str, msg, at: float) -> None:
        if what == "odom":
            self._odom.add(msg.stamp, msg.pose)
        elif what == "truth":
            self._truth.add(msg.stamp, msg.pose)
        else:
            self._waiting.append((msg, at, time.monotonic()))

    def _take_queued(self, limit: int = 10_000) -> None:
        """Move what the callbacks queued into the pairing state (at most `limit` items)."""
        for _ in range(limit):
            try:
                self._take(*self._inbox.get_nowait())
            except queue.Empty:
                return

    def _paired(self) -> Frame | None:
        """The oldest waiting scan with its stamp's odometry (and truth, if that stream has
        any), or, once it has waited PAIR_WAIT_S, with the newest; a scan older than every
        odometry kept is discarded. None: it waits on."""
        while self._waiting:
            scan, at, since = self._waiting[0]
            if self.drop_late_s > 0 and len(self._waiting) > 1 and \
                    time.time() - at > self.drop_late_s:
                self._waiting.popleft()  # late, and a newer scan waits behind it
                self.dropped += 1
                continue
            stamp = float(scan.stamp)
            odom, truth = self._odom.at(stamp), self._truth.at(stamp)
            if odom is None and self.ODOM_EXTRAPOLATE_S > 0:
                odom = self._odom.extrapolated(stamp, self.ODOM_EXTRAPOLATE_S)
                self.extrapolated += odom is not None
            early = odom is None and self._odom.ahead(stamp) or (
                truth is None and self._truth and self._truth.ahead(stamp))
            if early and time.monotonic() - since < self.PAIR_WAIT_S:
                return None
            self._waiting.popleft()
            if odom is None:
                odom = self._odom.latest() if self._odom.ahead(stamp) else None
                self.unpaired += 1
                if odom is None:
                    continue  # no odometry for it (none yet, or all newer): not usable
            if truth is None and self._truth.ahead(stamp):
                truth = self._truth.latest()
            return sensor_frame(Frame(stamp, scan, odom, truth, at))
        return None

    def stats(self) -> dict:
        return {"unpaired": self.unpaired, "refused": self.refused, "dropped": self.dropped,
                "extrapolated": self.extrapolated, "stages_ms": self.stages.summary()}

    def close(self) -> None:
        pass


def sample_put_time(sample) -> float | None:
    """The Zenoh timestamp of a sample [s, Unix time] (the publisher's put when it stamps
    its samples; None: unstamped)."""
    ts = sample.timestamp
    return None if ts is None else ts.get_time().timestamp()


def frames_until(source, stop):
    """Every frame of `source` until it finishes or `stop` (a threading.Event) is set; its
    next_frame returns None while it waits between frames (a driver's publishing loop)."""
    while not stop.is_set():
        frame = source.next_frame()
        if frame is None:
            if source.finished:
                return
            continue
        yield frame
