"""sim2d: a 2-D multi-robot simulator (pymunk physics, numba lidar, the paper's odometry
noise). Depends on nothing of mrmap but ``protocol`` message types.

The names below are imported on first use (PEP 562): `from mrmap.sim2d.world import
load_world` then costs no numba import (the simulation's lidar is a numba kernel), so the
distributed demo's own process starts its children without it."""

from __future__ import annotations

import importlib

# public name -> the submodule defining it
_EXPORTS = {
    "FollowerConfig": "config", "LidarConfig": "config", "NoiseForm": "config",
    "OdometryNoiseConfig": "config", "RobotConfig": "config", "RouteEnd": "config",
    "SimConfig": "config", "RouteError": "errors", "SimError": "errors",
    "WorldError": "errors", "SensorFrame": "simulation", "Simulation": "simulation",
    "RobotSpec": "world", "World": "world", "load_world": "world",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{module}", __name__), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
