"""Counters of the center (registrations per robot, refusals per reason), a latency window,
and a rate-limited log for refusals (one line per reason per interval, with the count of
lines suppressed in between)."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque

import numpy as np

log = logging.getLogger("mrmap.center")


class CenterCounters:
    """Thread-safe: refusals are counted on Zenoh's thread, registrations on the writer's."""

    def __init__(self, latency_window: int = 20_000):
        self._lock = threading.Lock()
        self.registered: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self._latency_s: deque[float] = deque(maxlen=latency_window)

    def count_registered(self, robot_id: str, latency_s: float | None) -> None:
        with self._lock:
            self.registered[robot_id] += 1
            if latency_s is not None:
                self._latency_s.append(latency_s)

    def count_rejected(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] += 1

    def snapshot(self) -> tuple[dict[str, int], dict[str, int], float, float]:
        """(registered per robot, rejected per reason, latency p50 [ms], p99 [ms])."""
        with self._lock:
            lat = np.asarray(self._latency_s, dtype=np.float64)
            reg, rej = dict(self.registered), dict(self.rejected)
        if lat.size == 0:
            return reg, rej, 0.0, 0.0
        p50, p99 = np.percentile(lat * 1e3, [50, 99])
        return reg, rej, float(p50), float(p99)


class RateLimitedLog:
    """`warn(reason, text)` logs at most once per `interval_s` per reason."""

    def __init__(self, logger: logging.Logger = log, interval_s: float = 1.0):
        self._logger = logger
        self._interval_s = interval_s
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()

    def warn(self, reason: str, text: str) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(reason, -1e18) < self._interval_s:
                self._suppressed[reason] += 1
                return
            self._last[reason] = now
            skipped = self._suppressed.pop(reason, 0)
        more = f" (+{skipped} more since last line)" if skipped else ""
        self._logger.warning("refused registration [%s]: %s%s", reason, text, more)
