"""Python's cyclic garbage collector paused while a process loads its kernels from numba's
cache, back on at once if numba has to compile one.

A warm process's first dispatch starts numba's target (its registries, a few hundred thousand
long-lived objects) and loads cached kernels: collecting through them is wasted work on a
warm start. A compile is the other case: it makes
cyclic garbage by the hundreds of MB, so the collector must run through it (numba's
"numba:compile" event, which fires only on a cache miss, turns it back on).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

from numba.core import event


class _CompileWatch(event.Listener):
    """Turns the collector back on (if it was on before the pause) at a compile's start."""

    def __init__(self, collector_was_enabled: bool):
        self.collector_was_enabled = collector_was_enabled
        self.compiled = False

    def on_start(self, ev: event.Event) -> None:
        self.compiled = True
        if self.collector_was_enabled:
            gc.enable()

    def on_end(self, ev: event.Event) -> None:
        pass


@contextmanager
def collector_paused_for_kernel_loads() -> Iterator[None]:
    """No automatic cyclic collection inside the block unless numba compiles; on leaving it
    with no compile, the objects alive are frozen (gc.freeze: out of every later collection's
    way, numba's registries among them); after a compile nothing is frozen (its garbage would
    stay for good). The collector ends as it was at entry."""
    was_enabled = gc.isenabled()
    watch = _CompileWatch(was_enabled)
    gc.disable()
    try:
        with event.install_listener("numba:compile", watch):
            yield
    finally:
        if not watch.compiled:
            gc.freeze()
        if was_enabled:
            gc.enable()


__all__ = ["collector_paused_for_kernel_loads"]
