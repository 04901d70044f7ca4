"""A planar lidar: ray casts from the robot's centre, additive Gaussian range noise."""

from __future__ import annotations

import numpy as np

from mrmap.protocol.messages import Scan

from .config import LidarConfig
from .lidar_kernel import noisy_ranges
from .normal_stream import NormalStream
from .raycast import SegmentGrid, cast_rays

NOISE_BLOCK_SCANS = 16  # scans whose range noise one numpy call draws (normal_stream)


class Lidar:
    """Scans with the config's beams; no-hit beams (nothing within range_max, or a noisy
    range at or beyond it) report exactly range_max; hits are clipped below at range_min."""

    def __init__(self, config: LidarConfig, rng: np.random.Generator):
        self._c = config
        self._noise = NormalStream(rng, NOISE_BLOCK_SCANS * config.beams)
        self._beam_angles = config.angle_min + config.angle_increment * np.arange(config.beams)

    @property
    def beam_angles(self) -> np.ndarray:
        """Beam angles in the robot frame [rad]."""
        return self._beam_angles

    def true_ranges(self, pose, grid: SegmentGrid, dynamic, dynamic_owner, owner: int):
        """Noise-free distances [m] (inf for no hit) from pose (x, y, theta) along each beam."""
        return cast_rays(grid, pose[:2], self._beam_angles + pose[2], self._c.range_max,
                         dynamic, dynamic_owner, owner)

    def scan(self, stamp: float, pose, grid: SegmentGrid, dynamic, dynamic_owner,
             owner: int) -> Scan:
        c = self._c
        noise = self._noise.array(self._beam_angles.shape[0])
        ranges = noisy_ranges(grid, pose, self._beam_angles, noise, c.noise_sigma,
                              c.range_min, c.range_max, dynamic, dynamic_owner, owner)
        return Scan(stamp=float(stamp), angle_min=c.angle_min, angle_increment=c.angle_increment,
                    range_min=c.range_min, range_max=c.range_max, ranges=ranges)
