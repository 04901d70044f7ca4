"""Load kernels from numba's on-disk cache without ever compiling them here: `cache_only()`.

A compile holds the GIL for seconds at a time, so a thread that compiles stalls every other
thread of its process (a cold center's loop thread compiling its closure search held up the
writer's acks). With this, a thread can find out whether its kernels are cached (they are
then loaded, as a plain call would) and leave the compile to another process otherwise.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator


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
