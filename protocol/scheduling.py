"""Thread scheduling: a lower priority for background work (the center's loop-closure
thread), so that on a saturated machine it yields to the threads that must keep real time
(the agents' matching loops, the center's writer).

Linux's setpriority on a thread id changes that thread's nice value alone. Measured and not
kept: asking EEVDF for a short time slice (sched_setattr, 0.3 ms) for the agents' matching
threads; their work per scan (1-2 ms) was then cut into several slices and the 12-robot
fleet dropped more (docs/results.md, 2026-12-20 fleet section).
"""

from __future__ import annotations

import logging
import os
import sys
import threading

log = logging.getLogger("mrmap.scheduling")


def lower_thread_priority(increment: int) -> bool:
    """Add `increment` (> 0) to the calling thread's nice value, this thread only (Linux's
    setpriority on a thread id); returns whether it was done (False elsewhere: there the
    call would renice the whole process)."""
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
