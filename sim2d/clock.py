"""Sim clocks: pace simulated time to the wall clock, or run as fast as possible."""

from __future__ import annotations

import time
from enum import Enum


class Pacing(Enum):
    REALTIME = "realtime"
    FAST = "fast"


class SimClock:
    """``wait(sim_time)`` blocks until ``sim_time / speed`` wall seconds have passed since the
    first call (REALTIME), or returns at once (FAST). ``lag`` is how far behind the wall
    clock the simulation is [s] (REALTIME only, 0 when keeping up)."""

    def __init__(self, pacing: Pacing = Pacing.REALTIME, speed: float = 1.0,
                 wall=time.monotonic, sleep=time.sleep):
        if speed <= 0:
            raise ValueError(f"clock speed must be > 0, got {speed}")
        self.pacing = pacing
        self.speed = float(speed)
        self._wall = wall
        self._sleep = sleep
        self._start: float | None = None
        self.lag = 0.0

    def wait(self, sim_time: float) -> None:
        now = self._wall()
        if self._start is None:
            self._start = now - sim_time / self.speed
        if self.pacing is Pacing.FAST:
            return
        due = self._start + sim_time / self.speed
        if due > now:
            self._sleep(due - now)
            self.lag = 0.0
        else:
            self.lag = (now - due) * self.speed

    def elapsed(self) -> float:
        """Wall seconds since the first ``wait``."""
        return 0.0 if self._start is None else self._wall() - self._start
