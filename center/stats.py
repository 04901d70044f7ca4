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
MAX_LINE_CHARS = 400  # the longest refusal text logged


# a latency outside [0, this] [s] comes from a clock that disagrees with the center's (a
# robot clock 50 ms ahead gave negative ones, sent_at = 1e308 a NaN percentile): excluded
# from the percentiles and counted instead
MAX_LATENCY_S = 3600.0


class CenterCounters:
    """Thread-safe: refusals are counted on Zenoh's thread, registrations on the writer's."""

    def __init__(self, latency_window: int = 20_000):
        self._lock = threading.Lock()
        self.registered: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self._latency_s: deque[float] = deque(maxlen=latency_window)
        self.latency_excluded = 0  # latencies outside [0, MAX_LATENCY_S], not in the window

    def count_registered(self, robot_id: str, latency_s: float | None) -> None:
        with self._lock:
            self.registered[robot_id] += 1
            if latency_s is not None:
                if 0.0 <= latency_s <= MAX_LATENCY_S:  # False for NaN too
                    self._latency_s.append(latency_s)
                else:
                    self.latency_excluded += 1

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
        p50, p99 = (float(v) for v in np.percentile(lat * 1e3, [50, 99]))
        return reg, rej, p50, p99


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
        if len(text) > MAX_LINE_CHARS:  # the texts show values cut already; this bounds all
            text = text[: MAX_LINE_CHARS - 3] + "..."
        self._logger.warning("refused registration [%s]: %s%s", reason, text, more)
