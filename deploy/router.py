"""A Zenoh router in Python (`mrmap router`), with a watchdog on its upstream link.

Why the watchdog: measured in the partition-10s fault scenario (deploy/netns, Zenoh 1.10.2),
a robot router whose link to the fleet router was black-holed for about one lease (10 s)
never connected again in 3 runs out of 4: after the heal its admin space listed its local
clients only, and the fleet router's link-state graph had lost it, for the rest of the run
(90 s). Zenoh's own reconnection does work when the far end closes the connection (a killed
and restarted fleet router relinks in ~2 s). So a router with connect endpoints checks, every
`poll_s`, whether it has a session with any router; when it has had none for `relink_after_s`
AND an upstream endpoint accepts a TCP connection (the network is back, so Zenoh should have
relinked by itself), it closes its session and opens a fresh one, which relinks at once. The
reachability test keeps it from churning during a partition: reopening drops the local
clients for a moment (they reconnect by themselves), and a robot must keep hearing its own
sensors while it is cut off.

Reopening drops the router's local clients (the driver and the agent) for about their
reconnect period (~1 s; the agent predicts across the gap from odometry). A split into a
local session and a reopened uplink was tried and removed: see
docs/decisions/0002-router-single-session.md.
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections.abc import Callable, Sequence

from mrmap.protocol.endpoints import parse_json5

RELINK_AFTER_S = 4.0  # no router session this long, with the upstream reachable: reopen
POLL_S = 0.5
PROBE_TIMEOUT_S = 1.0

_TCP = re.compile(r"^tcp/(\[[0-9a-fA-F:]+\]|[^:\[\]]+):(\d+)$")
log = logging.getLogger("mrmap.router")


def _endpoints(conf_json5: str, section: str) -> list[str]:
    """The config's `section` ("connect" / "listen") endpoints for a router; [] for a config
    that cannot be read (no watchdog then: Zenoh decides) or has none."""
    try:
        conf = parse_json5(conf_json5)
    except Exception:  # noqa: BLE001 - any unreadable config means: no watchdog
        return []
    endpoints = (conf.get(section) or {}).get("endpoints") or []
    if isinstance(endpoints, dict):  # per-mode endpoints
        endpoints = endpoints.get("router") or []
    return [str(ep) for ep in endpoints]


def _tcp(endpoints: list[str]) -> list[tuple[str, int]]:
    out = []
    for ep in endpoints:
        m = _TCP.match(ep.split("#", 1)[0])
        if m:
            out.append((m.group(1), int(m.group(2))))
    return out


def upstream_tcp_endpoints(conf_json5: str) -> list[tuple[str, int]]:
    """(host, port) of the config's tcp connect endpoints (a router's upstream)."""
    return [(h.strip("[]"), p) for h, p in _tcp(_endpoints(conf_json5, "connect"))]


def tcp_reachable(host: str, port: int, timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """Whether host:port accepts a TCP connection within timeout_s [s] (closed at once)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


class LinkWatch:
    """Decides when a router session should be reopened: `due(linked, now)` is called every
    poll with whether the session has any router peer; it returns True once the session has
    been without one for `relink_after_s` [s] and `reachable()` says the upstream is there."""

    def __init__(self, relink_after_s: float, reachable: Callable[[], bool]):
        self.relink_after_s = relink_after_s
        self._reachable = reachable
        self._unlinked_since: float | None = None
        self.held_back = 0  # polls that were due but found the upstream unreachable

    def due(self, linked: bool, now: float) -> bool:
        if linked:
            self._unlinked_since = None
            return False
        if self._unlinked_since is None:
            self._unlinked_since = now
        if now - self._unlinked_since < self.relink_after_s:
            return False
        if self._reachable():
            return True
        self.held_back += 1  # unlinked long enough, but the upstream is away: a partition
        return False


def run_router(conf_json5: str, stop: threading.Event,
               relink_after_s: float = RELINK_AFTER_S, poll_s: float = POLL_S) -> int:
    """Serve as a Zenoh router until `stop` is set; returns how many times the upstream
    link was reopened by the watchdog (see the module docstring; relink_after_s <= 0
    disables it)."""
    import zenoh

    upstream = upstream_tcp_endpoints(conf_json5) if relink_after_s > 0 else []
    return _serve(zenoh, lambda: _router_config(zenoh, conf_json5), _has_router_link,
                  upstream, stop, relink_after_s, poll_s)


def _router_config(zenoh, conf_json5: str):
    conf = zenoh.Config.from_json5(conf_json5)
    # a read-only admin space (as zenohd has): `@/<zid>/router/**` shows links and routes
    conf.insert_json5("adminspace/enabled", "true")
    return conf


def _serve(zenoh, make_config, linked, upstream, stop, relink_after_s, poll_s) -> int:
    """Keep a session from make_config() open until stop, reopening it when the watchdog
    says so; linked(session) tells whether its upstream link works."""
    reopened = 0
    while not stop.is_set():
        with zenoh.open(make_config()) as session:
            log.info("router %s up", session.zid())
            watch = LinkWatch(relink_after_s, lambda: _any_reachable(upstream))
            while not stop.wait(poll_s):
                if not upstream:
                    continue
                held_back = watch.held_back
                due = watch.due(linked(session), time.monotonic())
                if watch.held_back > held_back:
                    log.debug("no router link and the upstream is unreachable: waiting")
                if due:
                    log.warning("no working router link for %.0f s while the upstream "
                                "accepts connections: reopening the session", relink_after_s)
                    reopened += 1
                    break
    return reopened


def _has_router_link(session) -> bool:
    return bool(list(session.info.routers_zid()))


def _any_reachable(endpoints: Sequence[tuple[str, int]]) -> bool:
    return any(tcp_reachable(h, p) for h, p in endpoints)
