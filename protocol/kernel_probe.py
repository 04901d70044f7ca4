"""Load kernels from numba's on-disk cache without ever compiling them here: `cache_only()`.

A compile holds the GIL for seconds at a time, so a thread that compiles stalls every other
thread of its process (a cold center's loop thread compiling its closure search held up the
writer's acks). With this, a thread can find out whether its kernels are cached (they are
then loaded, as a plain call would) and leave the compile to another process otherwise.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator


class NotCached(RuntimeError):
    """A kernel called inside cache_only() was not in numba's cache (nothing was compiled)."""


@contextlib.contextmanager
def cache_only() -> Iterator[None]:
    """While inside, a numba compile started by this thread raises NotCached before it does
    any work (numba fires its `numba:compile` event on a cache miss only, after the cache
    lookup); kernels found in the cache load as usual. Other threads compile as before."""
    from numba.core import event

    me = threading.get_ident()

    class _Refuse(event.Listener):
        def on_start(self, ev) -> None:
            if threading.get_ident() == me:
                dispatcher = ev.data["dispatcher"]
                raise NotCached(f"{dispatcher.py_func.__module__}."
                                f"{dispatcher.py_func.__qualname__} is not in numba's cache")

        def on_end(self, _ev) -> None:
            pass

    with event.install_listener("numba:compile", _Refuse()):
        yield


def load_when_cached(load: Callable[[], None], keep_waiting: Callable[[], bool],
                     period_s: float = 0.25, timeout_s: float = 900.0) -> bool:
    """Run load() under cache_only() until it runs with every kernel it calls loaded from
    numba's cache (True), trying again every period_s [s] while another process compiles
    them into it; False, with nothing compiled here, as soon as keep_waiting() is False or
    timeout_s [s] have passed (the caller then compiles them itself). Why: two processes
    compiling the same kernel at once on 2 cores cost the whole compile twice. load() may
    stop part-way at each try, so it must start from scratch every time."""
    deadline = time.monotonic() + timeout_s
    while True:  # bounded: by the deadline
        try:
            with cache_only():
                load()
            return True
        except Exception as e:  # noqa: BLE001 - anything but a refusal is raised again
            if not _refused(e):
                raise
            if not keep_waiting() or time.monotonic() >= deadline:
                return False
            time.sleep(period_s)


def _refused(error: BaseException) -> bool:
    """Whether NotCached is the error or what caused it (a caller may wrap it: RegisterScan
    turns any failure into its RegisterError)."""
    seen = 0
    while error is not None and seen < 20:  # bounded: a chain of causes
        if isinstance(error, NotCached):
            return True
        error, seen = error.__cause__ or error.__context__, seen + 1
    return False
