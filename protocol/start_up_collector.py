"""Python's cyclic garbage collector paused while a process starts.

A start-up (imports of numpy and numba, numba's target start-up at the first dispatch, the
kernels' cache load) allocates a few hundred thousand objects that live as long as the
process and almost no cyclic garbage, yet the collector keeps tracing them, a sizeable share
of a warm start. So a process pauses it for its start-up, and at the end freezes what
exists then (moved out of every later collection's way, as the agent does after its
warm-up) and turns it back on.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def collector_paused_for_start_up() -> Iterator[None]:
    """No automatic cyclic collection inside the block; on leaving it (also by an exception)
    the objects alive are frozen (gc.freeze) and the collector is on again if it was on at
    entry, so a nested pause leaves the outer one in force."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if was_enabled:
            gc.enable()


__all__ = ["collector_paused_for_start_up"]
