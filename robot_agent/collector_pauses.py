"""Pauses of Python's cyclic garbage collector in this process, per generation.

A full (generation 2) collection stops the thread that triggered it for tens of ms, and
identical agents allocate alike, so theirs can fall at the same instant: the agent's summary
reports when they were, beside its dropped scans' instants."""

from __future__ import annotations

import gc
import time

KEEP_INSTANTS = 50  # the first this many full collections' instants are kept


class CollectorPauses:
    """Counts and times collections through gc.callbacks until `close`."""

    def __init__(self):
        self._started: float | None = None
        self.count = [0, 0, 0]
        self.total_s = [0.0, 0.0, 0.0]
        self.max_s = [0.0, 0.0, 0.0]
        self.full_at_epoch_s: list[float] = []  # Unix time [s] of the first full collections
        gc.callbacks.append(self._on_collect)

    def _on_collect(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._started = time.perf_counter()
            return
        if self._started is None:
            return
        took = time.perf_counter() - self._started
        self._started = None
        g = min(int(info.get("generation", 0)), 2)
        self.count[g] += 1
        self.total_s[g] += took
        self.max_s[g] = max(self.max_s[g], took)
        if g == 2 and len(self.full_at_epoch_s) < KEEP_INSTANTS:
            self.full_at_epoch_s.append(round(time.time() - took, 3))

    def close(self) -> None:
        if self._on_collect in gc.callbacks:
            gc.callbacks.remove(self._on_collect)

    def summary(self) -> dict:
        return {"collections": list(self.count),
                "total_ms": [round(1e3 * t, 2) for t in self.total_s],
                "max_ms": [round(1e3 * t, 2) for t in self.max_s],
                "full_at_epoch_s": list(self.full_at_epoch_s)}
