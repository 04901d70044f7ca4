"""Open a session whose router may not be up yet: a Zenoh client refuses to open while no
router answers (`ZError: Unable to connect to any of [...]`), so wait and retry, saying so
once, instead of dying (a compose service or a robot booted before its router). No zenoh
import: the caller passes the opener, and the wait recognizes Zenoh's message text."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from typing import TypeVar

from .errors import MrmapError

T = TypeVar("T")

NO_ROUTER_TEXT = "Unable to connect to any of"  # Zenoh 1.x's message for an absent router
RETRY_PERIOD_S = 1.0  # [s] between attempts
DEFAULT_WAIT_S = 300.0  # [s] then give up with an error that names the endpoints

log = logging.getLogger("mrmap.session")


class NoRouterError(MrmapError):
    """No router answered at the connect endpoints within the wait (or the wait was stopped)."""


def connect_endpoints(conf_json5: str) -> list[str]:
    """The connect endpoints of a config text produced by our config builders (JSON); [] if
    the text is not plain JSON or has none."""
    try:
        endpoints = (json.loads(conf_json5).get("connect") or {}).get("endpoints") or []
    except (ValueError, AttributeError):
        return []
    if isinstance(endpoints, dict):  # per-mode endpoints
        endpoints = [e for eps in endpoints.values() for e in (eps or [])]
    return [str(e) for e in endpoints]


def open_waiting(open_session: Callable[[], T], where: str, stop: threading.Event | None = None,
                 wait_s: float = DEFAULT_WAIT_S, period_s: float = RETRY_PERIOD_S) -> T:
    """`open_session()`, retried every `period_s` while it fails because no router answers;
    one log line when the wait starts and one when it ends. Raises NoRouterError after
    `wait_s` or when `stop` is set; any other failure is raised at once."""
    stop = stop or threading.Event()
    deadline = time.monotonic() + wait_s
    t0 = time.monotonic()
    said = False
    while True:
        try:
            session = open_session()
        except Exception as exc:  # Zenoh's ZError; recognized by its text (no zenoh import)
            if NO_ROUTER_TEXT not in str(exc):
                raise
        else:
            if said:
                log.warning("router at %s answered after %.0f s", where, time.monotonic() - t0)
            return session
        if not said:
            log.warning("no router answers at %s yet: retrying every %.0f s (up to %.0f s)",
                        where, period_s, wait_s)
            said = True
        if time.monotonic() + period_s > deadline:
            raise NoRouterError(f"no router answered at {where} within {wait_s:.0f} s: start "
                                "it (mrmap router / zenohd), or check --connect")
        if stop.wait(period_s):
            raise NoRouterError(f"stopped while waiting for a router at {where}")


class BackgroundOpen:
    """`open_session()` (e.g. an open_waiting) on a thread of its own, started at once: a
    process opens its session while it loads its kernels (Zenoh's open waits ~0.3-0.5 s with
    the GIL released) and takes it with result(). A process that fails before taking it
    calls close_unused()."""

    CLOSE_JOIN_S = 2.0  # [s] close_unused waits this long for an open still under way

    def __init__(self, open_session: Callable[[], T]):
        self._value = None
        self._error: BaseException | None = None
        self._taken = False
        self._thread = threading.Thread(target=self._run, args=(open_session,),
                                        name="session-open", daemon=True)
        self._thread.start()

    def _run(self, open_session) -> None:
        try:
            self._value = open_session()
        except BaseException as exc:  # noqa: BLE001 - re-raised by result() in the caller
            self._error = exc

    def result(self):
        """The session (waits for the open); the open's exception if it failed."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        self._taken = True
        return self._value

    def close_unused(self) -> None:
        """Close the session if nobody took it (an open still waiting for a router after
        CLOSE_JOIN_S is left to its daemon thread and the process's exit)."""
        if self._taken:
            return
        self._thread.join(self.CLOSE_JOIN_S)
        if self._value is not None:
            self._value.close()
