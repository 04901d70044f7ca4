"""Registration gating: every scan is optimized, but a scan is registered into the map only
once the robot has moved past a distance or an angle since its last registered scan.

Defaults (GatingConfig): 0.2 m / 0.1 rad for both matchers: registering more often wrote
unsettled poses and match jitter into the map (docs/decisions/0004-registration-gate.md).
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
