"""The paper's serial baseline: one process runs N robots' scan streams in turn through
PositionUpdate -> Optimization -> RegisterScan on ONE shared TileStore.

Each robot has its own RobotTracker (PositionUpdate from its odometry, Optimization against
the shared map, the registration gate); a scan the gate passes is written into the shared
map at once, so the next robot's scan is matched against it. This is also the reference the
distributed system is compared with.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mrmap.protocol.messages import Scan

from . import se2
from .config import MappingConfig
from .errors import MappingError
from .gating import RegistrationGate
from .grid import TileStore
from .matching import MatcherKind
from .register import register_scan
from .tracking import RobotTracker, TrackStep


class PipelineError(MappingError):
    """A scan for a robot the pipeline does not know, or a bad initial pose."""


@dataclass
class RobotCounters:
    """Scans per robot: captured (handed in), optimized (matched), registered (in the map)."""

    captured: int = 0
    optimized: int = 0
    registered: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


class SerialMapper:
    """N robots, one map, one thread.

    initial_poses: robot_id -> known initial pose (x [m], y [m], theta [rad]) in the map
    frame, as in the paper. Every scan is optimized; it is registered when the robot's gate
    says so. The estimated pose of every scan is kept (``trajectory``)."""

    def __init__(self, store: TileStore, initial_poses: dict, matcher: MatcherKind,
                 use_odometry: bool = True, config: MappingConfig | None = None):
        self.store = store
        self.config = config or MappingConfig()
        self.matcher = MatcherKind(matcher)
        c = self.config
        self._trackers: dict[str, RobotTracker] = {}
        self.counters: dict[str, RobotCounters] = {}
        self._stamps: dict[str, list[float]] = {}
        self._poses: dict[str, list[tuple[float, float, float]]] = {}
        for rid, pose in initial_poses.items():
            pose = tuple(float(v) for v in pose)
            if len(pose) != 3 or not np.all(np.isfinite(pose)):
                raise PipelineError(f"initial pose of robot {rid!r} must be 3 finite numbers, "
                                    f"got {pose!r}")
            self._trackers[rid] = RobotTracker(pose, self.matcher, use_odometry, c.hector,
                                               c.gmapping, c.gating)
            self.counters[rid] = RobotCounters()
            self._stamps[rid] = []
            self._poses[rid] = []

    @property
    def robot_ids(self) -> list[str]:
        return list(self._trackers)

    def process(self, robot_id: str, scan: Scan, odom_pose) -> TrackStep:
        """PositionUpdate -> Optimization -> (gated) RegisterScan for one scan of a robot."""
        tracker = self._trackers.get(robot_id)
        if tracker is None:
            raise PipelineError(f"scan for unknown robot {robot_id!r} "
                                f"(known: {', '.join(self._trackers)})")
        counters = self.counters[robot_id]
        counters.captured += 1
        step = tracker.step(self.store, scan, odom_pose)
        if step.match is not None:
            counters.optimized += 1
        if step.register:
            register_scan(self.store, step.pose, scan, self.config.register)
            counters.registered += 1
        self._stamps[robot_id].append(float(scan.stamp))
        self._poses[robot_id].append(step.pose)  # the tracker's pose: a tuple of 3 floats
        return step

    def trajectory(self, robot_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(stamps [n] [s], poses [n, 3]) of every scan of a robot, as estimated."""
        return (np.asarray(self._stamps[robot_id], dtype=np.float64),
                np.asarray(self._poses[robot_id], dtype=np.float64).reshape(-1, 3))

    def trajectories(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return {rid: self.trajectory(rid) for rid in self._trackers}


class GatedPoseMapper:
    """Registers scans at poses given from outside (no matching), behind the same distance /
    angle gate as the trackers: the reference maps of a run -- from odometry alone (the
    paper's Figure 1) or from the true poses (the best the map can be)."""

    def __init__(self, store: TileStore, robot_ids, config: MappingConfig | None = None):
        self.store = store
        self.config = config or MappingConfig()
        gate = self.config.gating
        self._gates = {rid: RegistrationGate(gate.min_distance, gate.min_angle)
                       for rid in robot_ids}
        self.counters = {rid: RobotCounters() for rid in robot_ids}
        self._stamps: dict[str, list[float]] = {rid: [] for rid in robot_ids}
        self._poses: dict[str, list[tuple]] = {rid: [] for rid in robot_ids}

    def process(self, robot_id: str, scan: Scan, pose) -> tuple[float, float, float]:
        if robot_id not in self.counters:
            raise PipelineError(f"scan for unknown robot {robot_id!r}")
        pose = tuple(float(v) for v in pose)
        counters = self.counters[robot_id]
        counters.captured += 1
        if self._gates[robot_id].should_register(pose):
            register_scan(self.store, pose, scan, self.config.register)
            counters.registered += 1
        self._stamps[robot_id].append(float(scan.stamp))
        self._poses[robot_id].append(pose)
        return pose

    def trajectories(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return {rid: (np.asarray(self._stamps[rid], dtype=np.float64),
                      np.asarray(self._poses[rid], dtype=np.float64).reshape(-1, 3))
                for rid in self.counters}


class DeadReckoningMapper(GatedPoseMapper):
    """The odometry-only map: each robot's pose is its known initial pose composed with its
    odometry increments since its first scan."""

    def __init__(self, store: TileStore, initial_poses: dict, config: MappingConfig | None = None):
        super().__init__(store, list(initial_poses), config)
        self._initial = {rid: tuple(float(v) for v in p) for rid, p in initial_poses.items()}
        self._odom0: dict[str, tuple] = {}

    def process(self, robot_id: str, scan: Scan, odom_pose) -> tuple[float, float, float]:
        if robot_id not in self._initial:
            raise PipelineError(f"scan for unknown robot {robot_id!r}")
        odom = tuple(float(v) for v in odom_pose)
        odom0 = self._odom0.setdefault(robot_id, odom)
        pose = se2.compose(self._initial[robot_id], se2.between(odom0, odom))
        return super().process(robot_id, scan, pose)
