"""Named presets of the mapping config, beside the configs they fill in.

- `simulation`: the defaults (tuned on office_maze with sim2d's odometry noise).
- `real_logs`: the CARMEN logs (intel, aces, mit-csail): Hector's odometry prior on (it acts
  only with odometry), one 0.1 m / 0.05 rad registration gate for both matchers (measured
  better on the real logs than the simulation-tuned hector gate: intel 0.035 vs 0.35 m), and
  one usable-range cutoff. Also the profile of a driver's stream (`mrmap agent --source zenoh`),
  whose robot sees only its own body.
"""

from __future__ import annotations

from dataclasses import replace
from enum import Enum

from .config import GatingConfig, GridConfig, HectorConfig, MappingConfig

LOG_USABLE_RANGE = 30.0  # [m] intel's largest real reading is 26.4 m; see the datasets README
LOG_GATE = (0.1, 0.05)  # [m], [rad] registration gate on the real logs, both matchers
# Hector's odometry prior on the real logs (HectorConfig.odometry_prior_*): sigma 1 m /
# 0.5 rad per matched endpoint, Cauchy scales 5 cm / 0.05 rad. The simulation keeps it off:
# on office_maze it moves the serial demo from 0.0210 / 0.0355 m (avg grid distance / ATE)
# to 0.0217 / 0.0359 m.
LOG_ODOMETRY_PRIOR = {"odometry_prior_translation": 1.0, "odometry_prior_angle": 0.5,
                      "odometry_prior_translation_scale": 0.05,
                      "odometry_prior_angle_scale": 0.05}


class Preset(Enum):
    SIMULATION = "simulation"
    REAL_LOGS = "real_logs"


def with_odometry_prior(hector: HectorConfig) -> HectorConfig:
    """Hector with the real logs' odometry prior LOG_ODOMETRY_PRIOR on."""
    return replace(hector, **LOG_ODOMETRY_PRIOR)


def with_usable_range(config: MappingConfig, usable_range: float | None) -> MappingConfig:
    """The config with one usable-range cutoff [m] for matching and registering (None: as
    it is)."""
    if usable_range is None:
        return config
    return replace(config, sensor=replace(config.sensor, usable_range=float(usable_range)))


def with_gate(config: MappingConfig, gate: tuple[float, float] | None) -> MappingConfig:
    """The config with one registration gate (metres, radians) for every matcher (None: the
    per-matcher defaults)."""
    if gate is None:
        return config
    return replace(config, gating=GatingConfig(
        min_distance=float(gate[0]), min_angle=float(gate[1]), hector_min_distance=None,
        hector_min_angle=None, gmapping_min_distance=None, gmapping_min_angle=None))


def simulation() -> MappingConfig:
    """The simulation preset: the defaults."""
    return MappingConfig()


def real_logs(odometry_prior: bool = True, gate: tuple[float, float] = LOG_GATE,
              usable_range: float = LOG_USABLE_RANGE,
              grid: GridConfig | None = None) -> MappingConfig:
    """The real-log preset (see the module docstring); each part can be turned or set."""
    base = MappingConfig() if grid is None else replace(MappingConfig(), grid=grid)
    if odometry_prior:
        base = replace(base, hector=with_odometry_prior(base.hector))
    return with_gate(with_usable_range(base, usable_range), gate)


def preset(kind: Preset | str) -> MappingConfig:
    """A preset by name ("simulation", "real_logs")."""
    return {Preset.SIMULATION: simulation, Preset.REAL_LOGS: real_logs}[Preset(kind)]()
