"""The calling thread's scheduler account (Linux `/proc/thread-self/schedstat`): how long it
ran on a CPU and how long it waited runnable in the run queue [ns, since it started].

Why: a slow writer batch is either its own work (on CPU), the machine's other processes'
turns (run queue: runnable, no core free) or neither (blocked: the GIL held by another of
the center's threads, an fsync, a put waiting); the difference of two readings says which.
"""

from __future__ import annotations

_PATH = "/proc/thread-self/schedstat"


def thread_sched_ns() -> tuple[int, int] | None:
    """(on-CPU ns, run-queue wait ns) of the calling thread, or None where the kernel does
    not keep them (not Linux, schedstats off)."""
    try:
        with open(_PATH, "rb") as f:
            fields = f.read().split()
        return int(fields[0]), int(fields[1])
    except (OSError, ValueError, IndexError):
        return None
