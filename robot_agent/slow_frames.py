"""The agent loop's slow frames: those whose work took longer than a scan period, each with
its stages' wall times, the matching thread's CPU over it and what the frame did, so a run's
dropped scans can be told apart: the frame computed (CPU near its wall time: our work), it
waited runnable for a core (`runq_ms`, Linux's /proc/thread-self/schedstat: the machine's
other threads' turns) or neither (blocked: a lock, the GIL another thread held).

    clock.start(); ...; clock.mark("installs"); ...; clock.end(installs=3, registered=True)
    ...; clock.summary(); clock.close()

Every frame costs a few microseconds: the run-queue counter is read with one pread of a file
kept open (opening it each frame cost ~20 us, 1.5 % of an agent's frame), and the collector's
runs are counted by a gc callback from the first start() to close() (gc.get_stats() builds a
dict per generation, at every frame). start() must be called from the thread measured: the
file is the calling thread's, opened at the first call.

A stage's time runs from the previous mark (or the start) to its mark [ms in the summary].
"""

from __future__ import annotations

import gc
import os
import time

SLOW_S = 0.025  # one 40 Hz scan period [s]: a frame longer than this can drop the next scan
MAX_KEPT = 100  # the first this many slow frames are kept one by one
_SCHEDSTAT = "/proc/thread-self/schedstat"


class SlowFrames:
    def __init__(self, slow_s: float = SLOW_S, max_kept: int = MAX_KEPT):
        self.slow_s = float(slow_s)
        self.max_kept = int(max_kept)
        self.frames = 0
        self.slow = 0
        self.kept: list[dict] = []
        self._t0 = self._c0 = 0.0
        self._gc0 = 0
        self._runq0: int | None = None
        self._marks: list[tuple[str, float]] = []
        self._schedstat: int | None = None  # the measured thread's schedstat, open
        self._schedstat_tried = False
        self.collections = 0  # the collector's runs since the first start() (any generation)

    def start(self) -> None:
        if not self._schedstat_tried:
            self._schedstat_tried = True
            try:
                self._schedstat = os.open(_SCHEDSTAT, os.O_RDONLY)
            except OSError:
                self._schedstat = None
            gc.callbacks.append(self._on_collect)
        self._marks = []
        self._gc0 = self.collections
        self._runq0 = _runq_ns(self._schedstat)
        self._c0 = time.thread_time()
        self._t0 = time.perf_counter()

    def mark(self, stage: str) -> None:
        self._marks.append((stage, time.perf_counter()))

    def end(self, **did) -> None:
        """The frame is done; did: what it did (counts, flags), kept with a slow one."""
        now = time.perf_counter()
        self.frames += 1
        wall = now - self._t0
        if wall <= self.slow_s:
            return
        self.slow += 1
        if len(self.kept) >= self.max_kept:
            return
        cpu = time.thread_time() - self._c0
        runq = _runq_ns(self._schedstat)
        stages, last = {}, self._t0
        for name, t in self._marks:
            stages[name] = round(1e3 * (t - last), 2)
            last = t
        self.kept.append({"at_epoch_s": round(time.time() - wall, 3),
                          "wall_ms": round(1e3 * wall, 2), "cpu_ms": round(1e3 * cpu, 2),
                          "runq_ms": None if runq is None or self._runq0 is None
                          else round((runq - self._runq0) / 1e6, 2),
                          "stages_ms": stages, "collections": self.collections - self._gc0,
                          **did})

    def summary(self) -> dict:
        return {"slow_ms": 1e3 * self.slow_s, "frames": self.frames, "slow": self.slow,
                "kept": self.kept}

    def close(self) -> None:
        """Close the schedstat file and stop counting collections (the loop is done)."""
        if self._schedstat is not None:
            os.close(self._schedstat)
            self._schedstat = None
        if self._on_collect in gc.callbacks:
            gc.callbacks.remove(self._on_collect)

    def _on_collect(self, phase: str, info: dict) -> None:
        """gc callback: one more collection (counted at its end, as gc.get_stats() does)."""
        if phase == "stop":
            self.collections += 1


def _runq_ns(fd: int | None) -> int | None:
    """The measured thread's time waiting runnable in the run queue [ns, since it started],
    from its open schedstat file; None where the kernel does not keep it."""
    if fd is None:
        return None
    try:
        return int(os.pread(fd, 128, 0).split()[1])
    except (OSError, ValueError, IndexError):
        return None
