"""sim2d: a 2-D multi-robot simulator (pymunk physics, numba lidar, the paper's odometry
noise). Depends on nothing of mrmap but ``protocol`` message types."""

from .config import (
    FollowerConfig,
    LidarConfig,
    NoiseForm,
    OdometryNoiseConfig,
    RobotConfig,
    RouteEnd,
    SimConfig,
)
from .errors import RouteError, SimError, WorldError
from .simulation import SensorFrame, Simulation
from .world import RobotSpec, World, load_world

__all__ = [
    "FollowerConfig", "LidarConfig", "NoiseForm", "OdometryNoiseConfig", "RobotConfig",
    "RouteEnd", "SimConfig", "RouteError", "SimError", "WorldError", "SensorFrame",
    "Simulation", "RobotSpec", "World", "load_world",
]
