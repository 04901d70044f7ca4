"""What a viewer knows of the fleet: the shown map level's tiles (as occupancy bytes), each
robot's pose, trajectory and latest scan, the roster (liveliness) and the center's stats.

Writers (the Zenoh side) and readers (the page's and Foxglove's pushers) run on different
threads; every access takes the one lock and readers get copies. Each change gets a number
from one counter, so a reader asks "what changed after n" and never misses or repeats one.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import MapMeta, Scan, Stats

# occupancy byte of a tile cell: 0..254 = round(254 * p(occupied)), UNKNOWN for a cell
# never observed (log-odds exactly 0): the page leaves those transparent
UNKNOWN = 255
# a trajectory point is kept when the robot moved this far [m] or turned this much [rad]:
# the page redraws every point each frame, and 40 Hz poses are 4,800 points in 2 minutes
TRAIL_MIN_STEP_M = 0.05
TRAIL_MIN_TURN_RAD = 0.1
TRAIL_MAX_POINTS = 20_000  # per robot; beyond, the oldest go
SCAN_MAX_POINTS = 360  # endpoints of a robot's latest scan kept for drawing


def occupancy_bytes(logodds: np.ndarray) -> np.ndarray:
    """Log-odds tile (float32, row = cell y) -> uint8 occupancy bytes (see UNKNOWN), same
    layout: 254 * p(occupied), with p = 1 / (1 + exp(-logodds))."""
    lo = np.asarray(logodds, dtype=np.float32)
    t = np.clip(lo, -30.0, 30.0)  # one scratch array, worked in place: ~2x fewer passes
    np.negative(t, out=t)
    np.exp(t, out=t)
    t += 1.0
    np.divide(254.0, t, out=t)
    np.rint(t, out=t)
    out = t.astype(np.uint8)
    out[lo == 0.0] = UNKNOWN
    return out


def scan_endpoints(pose, angles: np.ndarray, ranges: np.ndarray, range_min: float,
                   range_max: float, max_points: int = SCAN_MAX_POINTS) -> np.ndarray:
    """World endpoints [m] (k x 2) of a scan's hit beams at pose (x, y, theta), at most
    max_points (every n-th beam)."""
    ranges = np.asarray(ranges, dtype=np.float64)
    hit = (ranges >= range_min) & (ranges < range_max)
    idx = np.flatnonzero(hit)
    if idx.size > max_points:
        idx = idx[:: math.ceil(idx.size / max_points)]
    x, y, th = pose
    a = angles[idx] + th
    r = ranges[idx]
    return np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)


@dataclass
class RobotView:
    robot_id: str
    stamp: float = 0.0
    pose: tuple[float, float, float] | None = None
    trail: list[tuple[float, float]] = field(default_factory=list)
    trail_dropped: int = 0  # points dropped from the trail's front (TRAIL_MAX_POINTS)
    scan: np.ndarray | None = None  # world endpoints (k x 2) of the latest scan
    scan_pose: tuple[float, float, float] | None = None
    scan_raw: Scan | None = None  # the latest scan itself (ranges), for LaserScan
    alive: bool = False
    changed: int = 0  # the change counter at its last change


@dataclass(frozen=True)
class TileView:
    tx: int
    ty: int
    version: int
    occupancy: np.ndarray  # uint8 (T x T), row = cell y (see occupancy_bytes)
    changed: int
    # the tile -> page path's stamps [s, Unix]: its sample taken from Zenoh's channel by the
    # viewer's thread, and installed here (decoded): what a page asked for timing is sent
    taken_at: float = 0.0
    installed_at: float = 0.0


class ViewState:
    def __init__(self, level: int = 0):
        self.level = level
        self._lock = threading.Lock()
        self._counter = 0
        self._tiles: dict[tuple[int, int], TileView] = {}
        self._robots: dict[str, RobotView] = {}
        self.meta: MapMeta | None = None
        self.stats: Stats | None = None
        self.center_alive = False
        self.tiles_received = 0  # tile versions installed
        self.tile_samples_taken = 0  # tile samples taken from Zenoh (installed or coalesced)

    def _bump(self) -> int:
        self._counter += 1
        return self._counter

    @property
    def counter(self) -> int:
        with self._lock:
            return self._counter

    def geometry(self) -> TileGeometry:
        m = self.meta
        return TileGeometry(m.resolution, m.levels, m.tile_size) if m else TileGeometry()

    # -- writers ----------------------------------------------------------------------------
    def set_meta(self, meta: MapMeta) -> None:
        with self._lock:
            self.meta = meta

    def put_tile(self, tx: int, ty: int, version: int, logodds: np.ndarray,
                 taken_at: float = 0.0) -> bool:
        """Install a tile of the shown level unless an equal or newer version is in;
        taken_at: when its sample left Zenoh's channel [s, Unix] (TileView)."""
        occupancy = occupancy_bytes(logodds)
        with self._lock:
            old = self._tiles.get((tx, ty))
            if old is not None and old.version >= version:
                return False
            self._tiles[(tx, ty)] = TileView(tx, ty, version, occupancy, self._bump(),
                                             taken_at, time.time())
            self.tiles_received += 1
            return True

    def _robot(self, robot_id: str) -> RobotView:
        robot = self._robots.get(robot_id)
        if robot is None:
            robot = self._robots[robot_id] = RobotView(robot_id)
        return robot

    def put_pose(self, robot_id: str, stamp: float, pose) -> None:
        pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        with self._lock:
            robot = self._robot(robot_id)
            if robot.pose is not None and stamp < robot.stamp:
                robot.trail.clear()  # a restarted run: a new trajectory
            last = robot.pose
            robot.pose, robot.stamp = pose, stamp
            if (last is None or not robot.trail
                    or math.hypot(pose[0] - robot.trail[-1][0], pose[1] - robot.trail[-1][1])
                    >= TRAIL_MIN_STEP_M
                    or abs(math.remainder(pose[2] - last[2], math.tau)) >= TRAIL_MIN_TURN_RAD):
                robot.trail.append((pose[0], pose[1]))
                if len(robot.trail) > TRAIL_MAX_POINTS:
                    del robot.trail[0]
                    robot.trail_dropped += 1
            robot.changed = self._bump()

    def put_scan(self, robot_id: str, pose, scan: Scan) -> None:
        endpoints = scan_endpoints(pose, scan.angles, scan.ranges, scan.range_min,
                                   scan.range_max)
        with self._lock:
            robot = self._robot(robot_id)
            robot.scan, robot.scan_pose, robot.scan_raw = endpoints, tuple(pose), scan
            robot.changed = self._bump()

    def set_alive(self, robot_id: str, alive: bool) -> None:
        with self._lock:
            robot = self._robot(robot_id)
            robot.alive = alive
            robot.changed = self._bump()

    def set_stats(self, stats: Stats) -> None:
        with self._lock:
            self.stats = stats
            self._bump()

    def set_center_alive(self, alive: bool) -> None:
        with self._lock:
            self.center_alive = alive
            self._bump()

    # -- readers ----------------------------------------------------------------------------
    def tiles_since(self, after: int) -> list[TileView]:
        """Tiles changed after change number `after` (TileView is immutable: shared)."""
        with self._lock:
            return [t for t in self._tiles.values() if t.changed > after]

    def robots(self, trail_from: dict[str, int] | None = None,
               trails: bool = True) -> list[RobotView]:
        """Copies of every robot's view. Its trail is copied whole, or with trail_from (robot
        id -> trail points already taken, the dropped ones counted) only the points after
        those (the copy's trail_dropped is then its first point's number; a trail shorter
        than that is a new one, copied whole), or with trails False not at all (empty).
        Why: a trail grows to TRAIL_MAX_POINTS a robot, and a page and Foxglove ask ten
        times a second (a whole copy of 12 such trails is ~3 ms)."""
        with self._lock:
            return [RobotView(r.robot_id, r.stamp, r.pose, *self._trail_copy(r, trail_from,
                                                                             trails),
                              r.scan, r.scan_pose, r.scan_raw, r.alive, r.changed)
                    for r in self._robots.values()]

    @staticmethod
    def _trail_copy(robot: RobotView, trail_from: dict[str, int] | None,
                    trails: bool) -> tuple[list, int]:
        """(trail points, the first one's number) for robots(); under the lock."""
        if not trails:
            return [], robot.trail_dropped + len(robot.trail)
        start = robot.trail_dropped if trail_from is None \
            else trail_from.get(robot.robot_id, 0)
        if not robot.trail_dropped <= start <= robot.trail_dropped + len(robot.trail):
            start = robot.trail_dropped  # before the kept points, or a new trajectory: whole
        return robot.trail[start - robot.trail_dropped:], start

    def robot_ids(self) -> list[str]:
        with self._lock:
            return list(self._robots)

    def tile_count(self) -> int:
        with self._lock:
            return len(self._tiles)
