"""Thread scheduling: a short time slice for a latency-bound loop (an agent's matching
thread), a lower priority for background work (the center's loop-closure thread).

A paced agent wakes 40 times a second and works ~1-2 ms; a scan it comes for more than one
period late is lost. On a shared machine its wake-ups wait behind whatever runs (the center's
writer and loop threads run for tens of ms at a time). Linux's EEVDF scheduler (6.6+) lets a
thread ask for a shorter slice (`sched_setattr`, `sched_runtime` with SCHED_OTHER): its
virtual deadline comes sooner, so a wake-up preempts a long-running thread (6.12+), while
its share of the CPU stays what its nice value gives. Nothing else changes (no real-time
policy, no root needed). A background thread can instead take a higher nice value for
itself alone (Linux: setpriority on a thread id), so that on a saturated machine it yields
to the threads that must keep real time.
"""

from __future__ import annotations

import ctypes
import logging
import sys

log = logging.getLogger("mrmap.scheduling")

_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}  # syscall numbers
_SCHED_OTHER = 0
SLICE_MIN_S = 100e-6  # the kernel refuses slices outside [0.1 ms, 100 ms]
SLICE_MAX_S = 0.1


class _SchedAttr(ctypes.Structure):
    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32),
                ("sched_flags", ctypes.c_uint64), ("sched_nice", ctypes.c_int32),
                ("sched_priority", ctypes.c_uint32), ("sched_runtime", ctypes.c_uint64),
                ("sched_deadline", ctypes.c_uint64), ("sched_period", ctypes.c_uint64),
                ("sched_util_min", ctypes.c_uint32), ("sched_util_max", ctypes.c_uint32)]


def request_slice(slice_s: float) -> bool:
    """Ask for a time slice of slice_s [s] (clipped to [SLICE_MIN_S, SLICE_MAX_S]) for the
    calling thread, keeping its policy (SCHED_OTHER) and nice value. Returns whether the
    kernel took it (False: not Linux, an unknown architecture, or refused)."""
    import os
    import platform

    number = _SYS_SCHED_SETATTR.get(platform.machine())
    if not sys.platform.startswith("linux") or number is None:
        return False
    attr = _SchedAttr()
    attr.size = ctypes.sizeof(_SchedAttr)
    attr.sched_policy = _SCHED_OTHER
    attr.sched_nice = os.getpriority(os.PRIO_PROCESS, 0)
    attr.sched_runtime = int(1e9 * min(max(float(slice_s), SLICE_MIN_S), SLICE_MAX_S))
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(number, 0, ctypes.byref(attr), 0) != 0:
        log.debug("sched_setattr refused a %.3f ms slice: errno %d", 1e3 * slice_s,
                  ctypes.get_errno())
        return False
    return True


def lower_thread_priority(increment: int) -> bool:
    """Add `increment` (> 0) to the calling thread's nice value, this thread only (Linux's
    setpriority on a thread id); returns whether it was done (False elsewhere: there the
    call would renice the whole process)."""
    import os
    import threading

    if not sys.platform.startswith("linux") or increment <= 0:
        return False
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid,
                       min(19, os.getpriority(os.PRIO_PROCESS, tid) + int(increment)))
    except OSError as e:
        log.debug("setpriority refused for thread %d: %s", tid, e)
        return False
    return True
