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
