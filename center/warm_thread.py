"""The center's kernel warm-up on a thread of its own, so its main thread keeps answering
signals.

Python runs a signal handler on the main thread between bytecodes; a cold center compiling
RegisterScan on its main thread (~15 CPU s) set its stop event only to go on compiling to
the end, so a SIGTERM waited for the compile (the lead needed SIGKILL). Here the main thread
only waits, waking every POLL_S, and gives up on the warm-up as soon as the stop is set; the
compile thread is a daemon and ends with the process (numba writes each cache file whole,
through a temporary file, so a half-done compile leaves nothing stale behind).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

POLL_S = 0.1  # [s] how often the waiting main thread looks at the stop event


def warm_up_unless_stopped(warm: Callable[[], None], stop: threading.Event) -> bool:
    """Run warm() on a daemon thread until it returns (True) or `stop` is set first (False,
    the thread left running to the process's exit); warm()'s own error is raised here."""
    failure: list[BaseException] = []
    done = threading.Event()

    def run() -> None:
        try:
            warm()
        except BaseException as e:  # noqa: BLE001 - handed to the waiting thread
            failure.append(e)
        finally:
            done.set()

    threading.Thread(target=run, name="center-warm-up", daemon=True).start()
    while not done.wait(POLL_S):  # bounded by warm() or the stop
        if stop.is_set():
            return False
    if failure:
        raise failure[0]
    return True
