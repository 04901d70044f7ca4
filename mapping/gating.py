"""Registration gating: every scan is optimized, but a scan is registered into the map only
once the robot has moved past a distance or an angle since its last registered scan.

Defaults (GatingConfig): 0.2 m / 0.1 rad for both matchers. Measured on the recorded
office_maze run (3 robots, 120 s, 40 Hz lidar, the paper's odometry noise, seed 0; serial
pipeline with odometry; avg grid distance truth -> map, ATE RMSE, coverage, registrations of
14,400 scans):

    Hector           avg grid dist   ATE      coverage   registered
    0.4  / 0.9       0.0225 m        0.0355   0.916        579   (hector_mapping's defaults)
    0.2  / 0.1       0.0243 m        0.0353   0.928      1,613
    0.1  / 0.05      0.0218 m        0.0352   0.931      3,028
    0.05 / 0.025     0.0244 m        0.0353   0.932      5,798
    0.02 / 0.01      0.0247 m        0.0354   0.933      8,478
    gMapping
    0.2  / 0.1       0.0066 m        0.0494   0.926      1,623   <- chosen
    0.1  / 0.05      0.0068 m        0.0530   0.928      2,981
    0.05 / 0.025     0.0083 m        0.0593   0.928      5,529

On this seed Hector's map and trajectory hardly depend on the gate below hector_mapping's
0.4 m / 0.9 rad (which leaves corners seen only at a slant: coverage 0.916), so the choice
rests on other seeds: over seeds 0-2 with 0.1 m / 0.05 rad one robot that turns early keeps
registering scans at not-yet-settled poses and holds an ~8 cm offset (ATE 0.078 m), while
0.2 m / 0.1 rad gives 0.035 m for every robot (measured beside the serial demo). gMapping's
flat score (exp(-d^2 / 0.05)) leaves each match a little loose, and registering more often
writes that jitter into the map: 0.2 m / 0.1 rad is best on both metrics, at a ninth of the
scans. Fewer registrations also unload the single map writer and the network.
"""

from __future__ import annotations

import math

from mrmap.protocol.se2 import wrap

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
        x, y, t = float(pose[0]), float(pose[1]), float(pose[2])
        last = self.last_registered
        if last is not None and math.hypot(x - last[0], y - last[1]) < self.min_distance \
                and abs(wrap(t - last[2])) < self.min_angle:
            return False
        self.last_registered = (x, y, t)
        return True
