"""Typed configuration of the simulator, with every default in this one place.

Units: metres, seconds, radians. The algorithm code receives plain numbers taken from these
objects; the objects themselves are resolved once at the edge (CLI / benchmark) and may be
saved beside results with ``dataclasses.asdict``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum


@dataclass(frozen=True)
class LidarConfig:
    """A half-resolution Hokuyo UTM-30LX, the paper's sensor."""

    fov: float = math.radians(270.0)  # field of view [rad], centred on the robot's heading
    beams: int = 541
    range_min: float = 0.1  # [m]
    range_max: float = 30.0  # [m]; no-hit beams report exactly this
    rate_hz: float = 40.0
    noise_sigma: float = 0.005  # additive Gaussian range noise, std [m] (paper §4.1)

    @property
    def angle_min(self) -> float:
        return -0.5 * self.fov

    @property
    def angle_increment(self) -> float:
        return self.fov / (self.beams - 1)


class NoiseForm(Enum):
    """How Eq. 12's b = alpha_i|delta| + alpha_j|delta| sets the noise of epsilon_b."""

    STD = "std"  # b is the standard deviation (one reading of §4.1's prose)
    # b is the variance: N(0, b) in the usual notation, and Probabilistic Robotics' sample(b).
    # The default: its drift does not depend on the odometry rate (variance grows with the
    # distance and rotation travelled), while the STD reading averages out at 40 Hz (3 cm of
    # drift in 60 s), far below the drift of the paper's Figure 1.
    VARIANCE = "variance"


@dataclass(frozen=True)
class OdometryNoiseConfig:
    """The paper's Eq. 11-13 odometry noise, alpha1 (rad/rad), alpha2 (rad/m), alpha3 (m/m),
    alpha4 (m/rad); `form` says whether b of Eq. 12 is a variance (default) or a std."""

    alpha1: float = 0.0002
    alpha2: float = 0.0001
    alpha3: float = 0.002
    alpha4: float = 0.001
    form: NoiseForm = NoiseForm.VARIANCE

    @property
    def alphas(self) -> tuple[float, float, float, float]:
        return (self.alpha1, self.alpha2, self.alpha3, self.alpha4)


@dataclass(frozen=True)
class RobotConfig:
    """A skid-steer robot modelled on a Pioneer 3-AT."""

    length: float = 0.508  # along the heading [m]
    width: float = 0.497  # [m]
    mass: float = 14.0  # [kg] with a laser payload
    v_max: float = 0.7  # [m/s]
    w_max: float = 2.0  # [rad/s]
    a_max: float = 1.0  # commanded linear acceleration limit [m/s^2]
    alpha_max: float = 4.0  # commanded angular acceleration limit [rad/s^2]
    motor_tau: float = 0.05  # wheel speed tracking time constant [s]
    traction_accel: float = 2.5  # max forward accel the wheels can transmit [m/s^2]
    lateral_accel: float = 1.5  # lateral grip [m/s^2]: sideslip grows beyond it (skids)
    wall_friction: float = 0.3  # Coulomb friction of the body against walls / robots


class RouteEnd(Enum):
    """What a route follower does at the end of its route."""

    REVERSE = "reverse"  # drive the route back, and so on
    STOP = "stop"


@dataclass(frozen=True)
class FollowerConfig:
    """Route follower with a reactive (lidar) obstacle controller."""

    cruise_speed: float = 0.7  # [m/s]
    waypoint_tolerance: float = 0.35  # a waypoint is reached within this distance [m]
    lookahead: float = 0.8  # pure-pursuit carrot distance along the route [m]
    heading_gain: float = 2.5  # w = gain * heading error [1/s]
    turn_in_place_angle: float = math.radians(55.0)  # stop and turn above this heading error
    stop_clearance: float = 0.22  # free space in front of the bumper to keep [m]
    slow_clearance: float = 0.8  # start slowing down when the front gap falls below [m]
    side_clearance: float = 0.25  # push away from side obstacles closer than this [m]
    stuck_time: float = 4.0  # no progress for this long -> back off [s]
    route_end: RouteEnd = RouteEnd.REVERSE


@dataclass(frozen=True)
class SimConfig:
    physics_rate_hz: float = 120.0  # pymunk ticks per second; a multiple of the sensor rates
    odometry_rate_hz: float = 40.0  # odometry samples (noise increments) per second
    lidar: LidarConfig = field(default_factory=LidarConfig)
    odometry: OdometryNoiseConfig = field(default_factory=OdometryNoiseConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    # bucket size of the ray caster's segment grid [m]: a speed knob only, the casts do not
    # depend on it (the nearest hit among the segments a ray passes); about a corridor's
    # width, a beam walks few buckets and a wall sits in few of them (docs/results.md)
    raycast_cell: float = 1.0
