"""Registration gating: every scan is optimized, but a scan is registered into the map only
once the robot has moved past a distance or an angle since its last registered scan.

Defaults (GatingConfig): 0.1 m / 0.05 rad for both matchers. Measured on the recorded
office_maze run (3 robots, 120 s, 40 Hz lidar, the paper's odometry noise; serial pipeline,
Hector with odometry; avg grid distance truth -> map, ATE RMSE, coverage, registrations of
14,400 scans):

    gate (m / rad)   avg grid dist   ATE      coverage   registered
    0.4  / 0.9       0.0225 m        0.0355   0.916        579   (hector_mapping's defaults)
    0.2  / 0.1       0.0243 m        0.0353   0.928      1,613
    0.1  / 0.05      0.0218 m        0.0352   0.931      3,028   <- chosen
    0.05 / 0.025     0.0244 m        0.0353   0.932      5,798
    0.02 / 0.01      0.0247 m        0.0354   0.933      8,478

The trajectory error does not depend on the gate; the map does: hector's 0.4 m / 0.9 rad
leaves corners seen only at a slant (coverage 0.916), while registering many more scans
adds no accuracy (every registration also costs the single map writer and the network).
0.1 m / 0.05 rad is the best map here at a fifth of the scans.
"""

from __future__ import annotations

import math

from .errors import MappingError


class RegistrationGate:
    """should_register(pose) is True for the first pose, then whenever the pose is at least
    min_distance [m] or min_angle [rad] away from the last pose it said True for (which it
    then remembers)."""

    def __init__(self, min_distance: float, min_angle: float):
        if not (min_distance >= 0.0 and min_angle >= 0.0):
            raise MappingError(f"gate: min_distance {min_distance!r} and min_angle "
                               f"{min_angle!r} must be >= 0")
        self.min_distance = float(min_distance)
        self.min_angle = float(min_angle)
        self.last_registered: tuple[float, float, float] | None = None

    def should_register(self, pose) -> bool:
        x, y, t = (float(v) for v in pose)
        last = self.last_registered
        if last is not None:
            moved = math.hypot(x - last[0], y - last[1])
            turned = abs((t - last[2] + math.pi) % (2.0 * math.pi) - math.pi)
            if moved < self.min_distance and turned < self.min_angle:
                return False
        self.last_registered = (x, y, t)
        return True
