"""Lowering one of the center's background threads below the registration path (Linux: a
thread's nice value is its own, `setpriority` on its thread id).

Why: the periodic map save (map files, the tile snapshot, the checkpoint, every save
period) competes for the same two cores as the writer, the intake and the
agents; at a higher nice value it takes a core only when one is free, so a registration
arriving during a save waits less for its turn.
"""

from __future__ import annotations

import logging
import os
import threading

log = logging.getLogger("mrmap.center")

BACKGROUND_NICE = 10  # added to the process's nice value (a thread cannot lower it back)


def lower_this_thread(increment: int = BACKGROUND_NICE) -> bool:
    """Raise the calling thread's nice value by `increment` (never call it on the writer);
    False where the platform has no per-thread priority or it was refused."""
    if not hasattr(os, "setpriority"):
        return False
    tid = threading.get_native_id()
    try:
        now = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, now + increment))
    except OSError as e:
        log.debug("thread %d keeps its priority: %s", tid, e)
        return False
    return True
