"""One typed config per stage, defaults in one place.

Resolved once at the edge (CLI / process start) and saved beside results; algorithms receive
plain numbers taken from these, never the config objects themselves.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field


def _logodds(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class GridConfig:
    resolution: float = 0.05  # finest cell [m]
    levels: int = 3  # level l has cells of resolution * 2**l
    tile_size: int = 64  # cells per tile side


@dataclass(frozen=True)
class RegisterConfig:
    """RegisterScan (Eq. 2, first factor): hector's update factors as log-odds, clamped."""

    logodds_free: float = _logodds(0.4)  # ~ -0.405 per free observation
    logodds_occupied: float = _logodds(0.9)  # ~ +2.197 per hit
    logodds_min: float = -10.0
    logodds_max: float = 10.0
    max_range_clear: float = 8.0  # no-hit beams clear free space up to this distance [m]
    usable_range: float = 30.0  # ranges beyond this are treated as no-hit [m]


@dataclass(frozen=True)
class HectorConfig:
    """Gauss-Newton scan matcher (Eq. 8-10), coarse to fine."""

    use_odometry: bool = True  # x_hat = x_{t-1} (+) u (the paper's improvement) vs x_{t-1}
    iterations_coarse: int = 3
    iterations_fine: int = 5
    max_angle_step: float = 0.2  # [rad] per iteration
    max_translation_step: float = 0.3  # [m] per iteration


@dataclass(frozen=True)
class GMappingConfig:
    """Single-particle gMapping hill climbing (gmapping's ScanMatcher defaults)."""

    sigma: float = 0.05
    kernel_size: int = 1
    lstep: float = 0.05
    astep: float = 0.05
    iterations: int = 5
    lsigma: float = 0.075
    use_plicp: bool = False  # scan-to-scan PLICP as fake odometry (paper 4.2)


@dataclass(frozen=True)
class GatingConfig:
    """A scan is registered only after the robot moved past one of these since the last."""

    min_distance: float = 0.1  # [m]
    min_angle: float = 0.05  # [rad]


@dataclass(frozen=True)
class MappingConfig:
    grid: GridConfig = field(default_factory=GridConfig)
    register: RegisterConfig = field(default_factory=RegisterConfig)
    hector: HectorConfig = field(default_factory=HectorConfig)
    gmapping: GMappingConfig = field(default_factory=GMappingConfig)
    gating: GatingConfig = field(default_factory=GatingConfig)

    def to_dict(self) -> dict:
        return asdict(self)
