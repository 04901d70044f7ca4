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
class SensorConfig:
    """The lidar as the mapping uses it: the one place of the usable range. Readings at or
    beyond it are no-hit beams for matching and registering alike; it is applied once, to
    each scan where it enters (mapping.scan_points.within_usable_range lowers its
    range_max), so no stage keeps its own copy."""

    usable_range: float = 30.0  # [m]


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
    fill_gap: float = 0.1  # adjacent beams whose ends are closer bound one free triangle [m]


@dataclass(frozen=True)
class HectorConfig:
    """Gauss-Newton scan matcher (Eq. 8-10), coarse to fine."""

    # Gauss-Newton steps per level (hector: 1 + 3 on coarse levels, 1 + 5 on the finest);
    # a level stops early once a step is below the convergence thresholds
    iterations_coarse: int = 4
    iterations_fine: int = 6
    max_angle_step: float = 0.2  # [rad] per iteration
    max_translation_step: float = 0.3  # [m] per iteration
    convergence_translation: float = 2e-3  # [m] a step below this and ...
    convergence_angle: float = 2e-3  # [rad] ... below this ends the level
    decimate_coarse: bool = True  # coarse level l uses every 2**l-th endpoint
    min_points: int = 10  # fewer hit endpoints: no match, the guess is returned
    # Rescue of a poor match (real logs: scans whose stamp, hence odometry, is off by up to
    # ~30 deg, stale odometry): a match scoring below rescue_below_score is retried from the
    # guess turned by each rescue_angles [rad], from the constant-velocity guess and from the
    # previous pose; a retry replaces it when it scores rescue_margin higher. 0 disables.
    rescue_below_score: float = 0.6
    rescue_angles: tuple[float, ...] = (-0.7, -0.52, -0.35, -0.17, 0.17, 0.35, 0.52, 0.7)
    rescue_margin: float = 0.05
    rescue_max_shift: float = 0.25  # [m] a retry that moved further from its start is refused
    # Slide check (with a measured increment): a match that moved further than this [m] from
    # the prediction is compared with a finest-level-only refinement of the prediction, and
    # the better-scoring one is kept. In office_maze's corridors the coarse levels threw
    # 66 of 48,000 scans 0.4-1.1 m along the corridor (scoring 0.82-0.87, the scan after
    # slid back at 0.93) and those were registered: ghost walls. 0 disables.
    slide_check_distance: float = 0.15
    # Odometry prior (with odometry only): each Gauss-Newton step also pulls toward the
    # odometry prediction x_hat, costing (offset / sigma)^2 per matched endpoint beside its
    # (1 - M)^2; the map dominates where it constrains the pose, odometry holds along a
    # corridor. Sigmas [m], [rad]; 0 disables that part (see mapping.hector).
    odometry_prior_translation: float = 0.0
    odometry_prior_angle: float = 0.0
    # Cauchy scales of the prior [m], [rad]: its weight is 1 / (1 + (offset / scale)^2), so
    # odometry the map puts far off (stale, time-shifted) stops pulling; 0: plain quadratic
    odometry_prior_translation_scale: float = 0.0
    odometry_prior_angle_scale: float = 0.0
    # an odometry increment of exactly zero after the estimate moved more than this [m] in
    # the last scan is stale odometry, not a stop: no prior for that scan
    odometry_prior_stale_move: float = 0.01


@dataclass(frozen=True)
class GMappingConfig:
    """Single-particle gMapping hill climbing (gmapping's ScanMatcher defaults)."""

    sigma: float = 0.05  # score kernel exp(-d^2 / sigma), d [m] (gmapping's sigma, not squared)
    kernel_size: int = 1  # search +-kernel_size cells around the endpoint for an occupied cell
    lstep: float = 0.05  # [m] initial linear move
    astep: float = 0.05  # [rad] initial angular move
    iterations: int = 5  # step halvings before giving up on improvement
    lsigma: float = 0.075  # likelihood sigma (for the covariance of the probed moves)
    # a cell counts as occupied when its probability is above this; 0.5 (strict) is the
    # analogue of gmapping's fullnessThreshold 0.1 on hit frequency under hector's log-odds
    # factors (a hit outweighs ~5 free passes either way); unknown cells (0.5) are not occupied
    occupied_threshold: float = 0.5
    free_cell_ratio: float = math.sqrt(2.0)  # free check this many cells before the endpoint
    free_cell_check: bool = True
    max_evaluations: int = 400  # hard cap on score evaluations per scan
    min_points: int = 10
    # gmapping's likelihoodSkip (lskip): score only every (likelihood_skip + 1)-th beam
    likelihood_skip: int = 0
    # True: a candidate whose cell behind (away from the sensor) is occupied too is matched at
    # their border, not at its centre (mapping.gmapping). Better in simulation (office_maze
    # ATE 0.039 vs 0.060 m), worse on the real logs (intel, aces, mit-csail), ~30% slower
    thick_wall_border: bool = False
    use_plicp: bool = False  # scan-to-scan PLICP as fake odometry (paper 4.2)
    plicp_max_iterations: int = 30
    plicp_max_correspondence_dist: float = 0.3  # [m]
    plicp_min_inliers: int = 40
    # with wheel odometry and use_plicp: take PLICP's increment only when it differs from the
    # wheel increment by more than this (translation [m] / rotation [rad]), i.e. a wheel slip
    plicp_disagree_distance: float = 0.02
    plicp_disagree_angle: float = 0.02


@dataclass(frozen=True)
class GatingConfig:
    """A scan is registered only after the robot moved past one of these since the last.

    min_distance / min_angle: the thresholds of mappers given their poses (reference maps)
    and of a matcher whose own fields below are None; thresholds(matcher) resolves them.
    The per-matcher values are measured (see mapping.gating).
    """

    min_distance: float = 0.1  # [m]
    min_angle: float = 0.05  # [rad]
    # hector: measured on office_maze (3 robots, seeds 0-2, serial): with 0.1 m / 0.05 rad a
    # robot that turns early registers scans at not-yet-settled poses and keeps a ~8 cm offset
    # (r2: ATE 0.078 m on every seed); 0.2 m / 0.1 rad gives 0.035 m for every robot
    hector_min_distance: float | None = 0.2  # [m]
    hector_min_angle: float | None = 0.1  # [rad]
    # gmapping: measured in mapping.gating (best ATE and map of 0.05 / 0.1 / 0.2 m)
    gmapping_min_distance: float | None = 0.2  # [m]
    gmapping_min_angle: float | None = 0.1  # [rad]

    def thresholds(self, matcher) -> tuple[float, float]:
        """(min_distance [m], min_angle [rad]) for a MatcherKind (or its value string)."""
        name = getattr(matcher, "value", matcher)
        d, a = ((self.gmapping_min_distance, self.gmapping_min_angle) if name == "gmapping"
                else (self.hector_min_distance, self.hector_min_angle))
        return (self.min_distance if d is None else d, self.min_angle if a is None else a)


@dataclass(frozen=True)
class MappingConfig:
    sensor: SensorConfig = field(default_factory=SensorConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    register: RegisterConfig = field(default_factory=RegisterConfig)
    hector: HectorConfig = field(default_factory=HectorConfig)
    gmapping: GMappingConfig = field(default_factory=GMappingConfig)
    gating: GatingConfig = field(default_factory=GatingConfig)

    def to_dict(self) -> dict:
        return asdict(self)
