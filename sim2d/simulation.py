"""The simulation: a pymunk world, skid-steer robots, lidars and noisy odometry.

``step()`` advances one physics tick and returns the SensorFrames produced on it (one per
robot at each lidar instant). Each robot's lidar and odometry noise comes from its own
random streams seeded from (seed, robot_id), so robot k's noise does not depend on which
other robots are simulated; given the seed, everything is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymunk

from mrmap.protocol.messages import Scan

from .config import SimConfig
from .driver import RouteFollower, VelocityCommand
from .errors import SimError
from .lidar import Lidar
from .odometry import OdometryNoise
from .raycast import SegmentGrid
from .robot import SkidSteerRobot
from .world import RobotSpec, World, stable_id_hash

STREAM_LIDAR, STREAM_ODOMETRY = 1, 2
_NO_OUTLINES = (np.zeros((0, 4)), np.zeros(0, dtype=np.int64))


@dataclass(frozen=True)
class SensorFrame:
    """One lidar scan with the odometry pose and the true pose at its instant."""

    robot_id: str
    stamp: float  # sim time [s]
    scan: Scan
    odom_pose: tuple[float, float, float]
    true_pose: tuple[float, float, float]


def robot_rng(seed: int, robot_id: str, stream: int) -> np.random.Generator:
    """The random stream `stream` of one robot: depends only on (seed, robot_id, stream)."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, stable_id_hash(robot_id), stream])


def build_space(world: World, friction: float = 0.5) -> pymunk.Space:
    """A pymunk space (no gravity: seen from above) holding the world's static geometry."""
    space = pymunk.Space()
    space.collision_slop = 0.001  # [m]; pymunk's default assumes pixel units
    static = space.static_body
    shapes = [pymunk.Poly(static, [tuple(p) for p in poly]) for poly in world.solids]
    shapes += [pymunk.Segment(static, (s[0], s[1]), (s[2], s[3]), 0.0) for s in world.thin]
    for s in shapes:
        s.friction = friction
        s.elasticity = 0.0
    space.add(*shapes)
    return space


class Simulation:
    def __init__(self, world: World, robots: list[RobotSpec], seed: int,
                 config: SimConfig = SimConfig()):  # noqa: B008 (frozen, immutable)
        c = config
        self.world = world
        self.config = c
        self.seed = int(seed)
        self._dt = 1.0 / c.physics_rate_hz
        self._scan_every = _ratio(c.physics_rate_hz, c.lidar.rate_hz, "lidar.rate_hz")
        self._odom_every = _ratio(c.physics_rate_hz, c.odometry_rate_hz, "odometry_rate_hz")
        ids = [r.robot_id for r in robots]
        if len(set(ids)) != len(ids):
            raise SimError(f"robot ids must be unique, got {ids}")
        self.space = build_space(world, c.robot.wall_friction)
        self.grid = SegmentGrid.build(world.segments, c.raycast_cell)
        self._robots: list[SkidSteerRobot] = []
        self._lidars: list[Lidar] = []
        self._odoms: list[OdometryNoise] = []
        self._drivers: list = []
        self._last_scan: list[Scan | None] = []
        self._index = {}
        for k, spec in enumerate(robots):
            robot = SkidSteerRobot(self.space, spec.robot_id, k, spec.start_pose, c.robot)
            lidar = Lidar(c.lidar, robot_rng(seed, spec.robot_id, STREAM_LIDAR))
            self._robots.append(robot)
            self._lidars.append(lidar)
            self._odoms.append(OdometryNoise(c.odometry, robot_rng(seed, spec.robot_id,
                                                                   STREAM_ODOMETRY),
                                             robot.pose))
            if len(spec.route):
                driver = RouteFollower(spec.route, c.follower, c.robot.v_max, c.robot.w_max,
                                       robot.half_length, robot.half_width, lidar.beam_angles,
                                       planner=self._plan,
                                       backoff_time=1.0 + 0.35 * (stable_id_hash(spec.robot_id)
                                                                  % 4))
            else:
                driver = VelocityCommand()
            self._drivers.append(driver)
            self._last_scan.append(None)
            self._index[spec.robot_id] = k
        self._owner = np.repeat(np.arange(len(robots), dtype=np.int64), 4)
        self._tick = 0
        self._command_all()

    # ---- public ---------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self._tick * self._dt

    @property
    def dt(self) -> float:
        """Physics tick [s]."""
        return self._dt

    @property
    def robot_ids(self) -> list[str]:
        return [r.robot_id for r in self._robots]

    @property
    def robots(self) -> tuple[SkidSteerRobot, ...]:
        """The robots' bodies, in robot_ids order (index k = owner k of the outlines)."""
        return tuple(self._robots)

    def robot_outlines(self) -> tuple[np.ndarray, np.ndarray]:
        """All robots' box edges now [4n, 4] (x0, y0, x1, y1) [m] and their owner index [4n]:
        the moving geometry the lidars see."""
        if not self._robots:
            return np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
        return np.concatenate([r.outline() for r in self._robots]), self._owner

    def true_pose(self, robot_id: str) -> tuple[float, float, float]:
        return self._robots[self._k(robot_id)].pose

    def odom_pose(self, robot_id: str) -> tuple[float, float, float]:
        return self._odoms[self._k(robot_id)].pose

    def driver(self, robot_id: str):
        return self._drivers[self._k(robot_id)]

    def set_velocity(self, robot_id: str, v: float, w: float) -> None:
        """Drive a robot by velocity command from now on: v [m/s], w [rad/s] (clipped to the
        robot's limits; acceleration limits apply)."""
        k = self._k(robot_id)
        if not isinstance(self._drivers[k], VelocityCommand):
            self._drivers[k] = VelocityCommand()
        self._drivers[k].v, self._drivers[k].w = float(v), float(w)
        self._robots[k].set_command(v, w)

    def step(self) -> list[SensorFrame]:
        """Advance one physics tick; return the frames produced on it (maybe none)."""
        dt = self._dt
        for robot in self._robots:
            robot.apply_forces(dt)
        self.space.step(dt)
        self._tick += 1
        if self._tick % self._odom_every == 0:
            for robot, odom in zip(self._robots, self._odoms, strict=True):
                odom.update(robot.pose)
        if self._tick % self._scan_every:
            return []
        return self._scan_all()

    def run(self, duration: float):
        """Yield every frame for ``duration`` more simulated seconds."""
        end_tick = self._tick + int(round(duration / self._dt))
        while self._tick < end_tick:
            yield from self.step()

    # ---- internals ------------------------------------------------------------------
    def _k(self, robot_id: str) -> int:
        try:
            return self._index[robot_id]
        except KeyError:
            raise SimError(f"no robot {robot_id!r} in this simulation "
                           f"(robots: {', '.join(self._index)})") from None

    def _plan(self, start_xy, goal_xy) -> np.ndarray:
        from .routes import plan_grid, plan_path

        return plan_path(plan_grid(self.world), start_xy, goal_xy)

    def _scan_all(self) -> list[SensorFrame]:
        stamp = self.time
        # a lone robot's lidar ignores its own body: no moving geometry to build (an agent
        # simulating its own body saves ~30 us per scan)
        outlines, owners = self.robot_outlines() if len(self._robots) > 1 else _NO_OUTLINES
        frames = []
        for k, (robot, lidar) in enumerate(zip(self._robots, self._lidars, strict=True)):
            pose = robot.pose
            scan = lidar.scan(stamp, pose, self.grid, outlines, owners, k)
            self._last_scan[k] = scan
            frames.append(SensorFrame(robot.robot_id, stamp, scan, self._odoms[k].pose, pose))
        self._command_all()
        return frames

    def _command_all(self) -> None:
        t = self.time
        for k, robot in enumerate(self._robots):
            v, w = self._drivers[k].command(t, robot.pose, self._last_scan[k])
            robot.set_command(v, w)


def _ratio(high: float, low: float, name: str) -> int:
    n = high / low
    if low <= 0 or abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise SimError(f"physics_rate_hz {high} must be a whole multiple of {name} {low}")
    return int(round(n))


