"""Defence in depth behind the routers' access control: per robot, registrations larger than
the center accepts, faster than the robot's configured rate, or new ones of a boot the robot
has since replaced are refused (the intake counts each under its reason).

Stale boots. A restarted agent first resends its old boot's unacknowledged registrations
(its outbox keeps them in creation order), then sends its new boot's. So when a robot's new
boot first arrives, the old boot's stream is closed at the highest seq offered so far: later
registrations of the old boot up to that seq are resends (the ledger applies or re-acks
them), any above it are refused as ``stale_boot``: a second, older process of the same robot
(a zombie agent, or a replay of its old boot) cannot keep writing the map. A boot first seen
*after* the current one (its resends delayed, or a center that restarted since) is not a
replacement when its registration was captured (``sent_at``, the robot's own clock) before
the current boot's earliest one: it is older, and only what it captured before then is
admitted; otherwise the robot's live boot would be cut off by its own old records.

Rate. A token bucket per robot: ``max_rate_hz`` tokens a second, ``burst_s`` seconds of them
at most, so the resend after a partition (an outbox backlog at once) passes while a flood at
many times the rate is cut to the rate. Duplicates the ledger will refuse are not charged.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass

# 0: no limit of its own (the codec's bounds decide); the default keeps the refusal reasons
# of an unconfigured center as they were ("decode" for garbage of any size)
DEFAULT_MAX_REGISTRATION_BYTES = 0
# what the secure deployments configure: above a 16,384-beam scan (the codec's MAX_BEAMS),
# so only payloads no valid registration reaches are refused before they are decoded
SECURE_MAX_REGISTRATION_BYTES = 96 * 1024
DEFAULT_BURST_S = 30.0  # [s] of the configured rate a robot may send at once
OLD_BOOTS_KEPT = 16  # closed streams remembered per robot


@dataclass(frozen=True)
class AdmissionLimits:
    max_registration_bytes: int = DEFAULT_MAX_REGISTRATION_BYTES
    rate_hz: Mapping[str, float] | None = None  # robot -> registrations/s (absent: no limit)
    burst_s: float = DEFAULT_BURST_S


class _Bucket:
    def __init__(self, rate_hz: float, burst_s: float, now: float):
        self.rate_hz = rate_hz
        self.capacity = max(1.0, rate_hz * burst_s)
        self.tokens = self.capacity
        self.at = now

    def take(self, now: float) -> bool:
        self.tokens = min(self.capacity, self.tokens + (now - self.at) * self.rate_hz)
        self.at = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class _Boots:
    """One robot's current boot, the highest seq offered in it and its earliest capture
    time seen, its closed old boots, and the older boots found after their replacement."""

    def __init__(self):
        self.current: str | None = None
        self.offered = -1
        self.current_since: float | None = None  # earliest sent_at of the current boot [s]
        self.closed: OrderedDict[str, int] = OrderedDict()  # old boot -> last seq it may use
        # older boot seen late -> it may send what it captured before this instant [s]
        self.older: OrderedDict[str, float] = OrderedDict()

    def refusal(self, boot_id: str, seq: int, sent_at: float = 0.0) -> str | None:
        """sent_at: the registration's capture time [s, the robot's clock]; 0: not given."""
        if boot_id == self.current:
            self.offered = max(self.offered, seq)
            if sent_at > 0:
                self.current_since = min(self.current_since or sent_at, sent_at)
            return None
        if boot_id in self.closed:
            return "stale_boot" if seq > self.closed[boot_id] else None
        if boot_id in self.older:
            return None if 0 < sent_at < self.older[boot_id] else "stale_boot"
        if self.current_since is not None and 0 < sent_at < self.current_since:
            self.older[boot_id] = self.current_since  # captured before the current boot
            _bound(self.older)
            return None
        if self.current is not None:  # a new boot: the current one is closed where it is
            self.closed[self.current] = self.offered
            _bound(self.closed)
        self.current, self.offered = boot_id, seq
        self.current_since = sent_at if sent_at > 0 else None
        return None


def _bound(boots: OrderedDict) -> None:
    while len(boots) > OLD_BOOTS_KEPT:
        boots.popitem(last=False)


class RegistrationAdmission:
    """Thread-safe (called on the intake thread; tests call it directly)."""

    def __init__(self, limits: AdmissionLimits = AdmissionLimits(),
                 clock: Callable[[], float] = time.monotonic):
        self._limits = limits
        self._clock = clock
        self._lock = threading.Lock()
        self._boots: dict[str, _Boots] = {}
        self._buckets: dict[str, _Bucket] = {}

    def oversized(self, payload_bytes: int) -> bool:
        limit = self._limits.max_registration_bytes
        return 0 < limit < payload_bytes

    def refusal(self, robot_id: str, boot_id: str, seq: int,
                sent_at: float = 0.0) -> str | None:
        """None to admit a (not duplicate) registration, else the reason to refuse it.
        sent_at: its capture time [s] (0: not given; boots are then ordered by arrival)."""
        with self._lock:
            stale = self._boots.setdefault(robot_id, _Boots()).refusal(boot_id, seq, sent_at)
            if stale:
                return stale
            rate = (self._limits.rate_hz or {}).get(robot_id)
            if not rate:
                return None
            now = self._clock()
            bucket = self._buckets.get(robot_id)
            if bucket is None:
                bucket = self._buckets[robot_id] = _Bucket(rate, self._limits.burst_s, now)
            return None if bucket.take(now) else "over_rate"


def admission_of(config) -> RegistrationAdmission:
    """The admission of a CenterConfig: its size limit and its robots' configured rates."""
    rates = {r.robot_id: r.max_rate_hz for r in config.robots if r.max_rate_hz}
    return RegistrationAdmission(AdmissionLimits(config.max_registration_bytes, rates))
