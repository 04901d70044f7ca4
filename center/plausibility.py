"""Physical plausibility of a registration, checked on the intake thread before the writer
sees it: a value the codec accepts (finite, in range for its type) can still be one no robot
of the fleet produces, and RegisterScan must not be the first to find out (a pose of 1e300 m
crashed it, one of 1e6 m asked for a 364 GiB tile index).

Rules (each failure is one refusal reason, counted like the center's other refusals):
- `implausible_pose`: |x| or |y| of the pose beyond `max_extent_m`;
- `implausible_motion`: farther from both the robot's last accepted pose and its last
  received one than `jump_slack_m + max_speed_m_s * dt` (dt from the robot's own stamps;
  a new boot or map frame starts without a reference). Two references, so that a single
  outlier costs one refusal and a real jump (a robot carried elsewhere) costs one too, then
  tracks again;
- `implausible_clock`: `sent_at` (the sender's wall clock; 0: not given) more than
  `clock_ahead_s` ahead of the center's clock or `clock_behind_s` behind it (resends after a
  long partition are old, so the window behind is wide);
- `implausible_scan`: more beams than `max_beams`, range_max or a range beyond `max_range_m`,
  beam angles outside [-2 pi, 2 pi].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mrmap.protocol.errors import shown
from mrmap.protocol.messages import Registration

_ANGLE_LIMIT = 2.0 * math.pi + 1e-6  # rad, with float slack as the codec's field-of-view rule


@dataclass(frozen=True)
class PlausibilityLimits:
    """What the fleet can physically produce (the center TOML's [limits] table)."""

    max_extent_m: float = 10_000.0  # |x|, |y| of every pose [m]
    max_speed_m_s: float = 30.0  # generous top speed of any robot [m/s]
    jump_slack_m: float = 10.0  # allowed on top of the speed (relocalisation, stamp jitter) [m]
    clock_ahead_s: float = 300.0  # sent_at may lead the center's clock by this [s]
    clock_behind_s: float = 86_400.0  # ... and lag it by this (resends after outages) [s]
    max_range_m: float = 1_000.0  # range_max and every range [m]
    max_beams: int = 16_384

    def __post_init__(self):
        for name in ("max_extent_m", "max_speed_m_s", "jump_slack_m", "clock_ahead_s",
                     "clock_behind_s", "max_range_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"limits.{name}: {shown(v)} must be a finite number > 0")
        if not (isinstance(self.max_beams, int) and self.max_beams >= 1):
            raise ValueError(f"limits.max_beams: {shown(self.max_beams)} must be an "
                             "integer >= 1")


@dataclass
class _Reference:
    boot_id: str
    accepted: tuple[float, float, float] | None  # x, y [m], stamp [s]
    received: tuple[float, float, float]
    frame: int = 0  # the map frame of its poses (a correction or a placement moves it)


class PlausibilityCheck:
    """`check(reg, now)` -> None or (reason, text). Keeps per robot the references of the
    motion rule; call it once per registration, in the order a robot's stream is admitted.
    Not thread-safe (the intake thread owns it)."""

    def __init__(self, limits: PlausibilityLimits | None = None):
        self.limits = limits or PlausibilityLimits()
        self._refs: dict[str, _Reference] = {}

    def check(self, reg: Registration, now: float) -> tuple[str, str] | None:
        problem = self._static(reg, now)
        if problem is not None:
            return problem
        return self._motion(reg)

    def _static(self, reg: Registration, now: float) -> tuple[str, str] | None:
        lim = self.limits
        x, y, _ = reg.pose
        if not (abs(x) <= lim.max_extent_m and abs(y) <= lim.max_extent_m):
            return "implausible_pose", (f"pose ({shown(x)}, {shown(y)}) m is outside the map "
                                        f"extent +-{lim.max_extent_m:g} m")
        sent = reg.sent_at
        if sent != 0.0 and not (now - lim.clock_behind_s <= sent <= now + lim.clock_ahead_s):
            return "implausible_clock", (f"sent_at {shown(sent)} s is {shown(sent - now)} s "
                                         f"from the center's clock (window -"
                                         f"{lim.clock_behind_s:g} .. +{lim.clock_ahead_s:g} s)")
        scan = reg.scan
        n = int(scan.ranges.shape[0])
        if n > lim.max_beams:
            return "implausible_scan", f"{n} beams, more than {lim.max_beams}"
        if not scan.range_max <= lim.max_range_m:
            return "implausible_scan", (f"range_max {shown(scan.range_max)} m is beyond "
                                        f"{lim.max_range_m:g} m")
        longest = float(scan.ranges.max())
        if not longest <= lim.max_range_m:
            return "implausible_scan", (f"a range of {shown(longest)} m is beyond "
                                        f"{lim.max_range_m:g} m")
        a0 = scan.angle_min
        a1 = a0 + (n - 1) * scan.angle_increment
        if not (-_ANGLE_LIMIT <= a0 and a1 <= _ANGLE_LIMIT):
            return "implausible_scan", (f"beam angles {shown(a0)} .. {shown(a1)} rad are "
                                        "outside [-2 pi, 2 pi]")
        return None

    def _motion(self, reg: Registration) -> tuple[str, str] | None:
        x, y, _ = reg.pose
        here = (x, y, reg.stamp)
        ref = self._refs.get(reg.robot_id)
        # a new boot or map frame starts afresh: a placement (center/joining.py) moves a
        # robot's poses from its own frame into the shared one, meters away
        if ref is None or ref.boot_id != reg.boot_id or ref.frame != reg.frame:
            self._refs[reg.robot_id] = _Reference(reg.boot_id, here, here, reg.frame)
            return None
        lim = self.limits
        candidates = [r for r in (ref.accepted, ref.received) if r is not None]
        worst = None
        for rx, ry, rt in candidates:
            dist = math.hypot(x - rx, y - ry)
            allowed = lim.jump_slack_m + lim.max_speed_m_s * max(reg.stamp - rt, 0.0)
            if dist <= allowed:
                ref.accepted = ref.received = here
                return None
            worst = (dist, allowed)
        ref.received = here
        dist, allowed = worst
        return "implausible_motion", (f"moved {shown(dist)} m since its last registration, "
                                      f"more than {shown(allowed)} m at "
                                      f"{lim.max_speed_m_s:g} m/s")
