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

The uplink. Reopening the router's one session dropped its local clients for ~1 s (their
reconnect period): in every partition and fleet-router fault run the robot's agent lost ~40
scans of its own driver, and in one all-in-one run it drifted 5 m from that gap. So a router
that both listens and connects upstream runs two sessions in router mode: the *local* one
holds the listen endpoints (its clients never see a reopen) and the *uplink* connects to the
local one and to the upstream endpoints, and only the uplink is watched and reopened. Zenoh
routers route through each other, so traffic goes client -> local -> uplink -> fleet.
With the uplink, "linked" means more than a router link (see UpstreamProbe): the upstream
router answers the local session's admin-space probe through the uplink.

Why the uplink is not the default: measured in partition-10s re-runs (Zenoh 1.10.2), after a
heal the traffic *toward* the robot (acks, tiles, probe replies) sometimes never came back
through a reopened uplink while its registrations went up (6 reopens in a row did not help;
in another run nothing went through either way): the local router keeps its id across the
reopen, and the fleet router apparently keeps routing to it the stale way. A reopened single
session comes back under a new id and routed in every run measured, at the price of the ~1 s
its clients take to reconnect (`--uplink` turns the split on, for Zenoh versions without
this behaviour).
"""

from __future__ import annotations

import json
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


def local_tcp_endpoints(conf_json5: str) -> list[str]:
    """Endpoints a process on this host can connect to for the config's tcp listen
    endpoints (a wildcard address becomes loopback; port 0 is skipped)."""
    loopback = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}
    return [f"tcp/{loopback.get(h, h)}:{p}" for h, p in _tcp(_endpoints(conf_json5, "listen"))
            if p != 0]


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

    def due(self, linked: bool, now: float) -> bool:
        if linked:
            self._unlinked_since = None
            return False
        if self._unlinked_since is None:
            self._unlinked_since = now
        return now - self._unlinked_since >= self.relink_after_s and self._reachable()


def run_router(conf_json5: str, stop: threading.Event,
               relink_after_s: float = RELINK_AFTER_S, poll_s: float = POLL_S,
               uplink: bool = False) -> int:
    """Serve as a Zenoh router until `stop` is set; returns how many times the upstream
    link was reopened by the watchdog (see the module docstring; relink_after_s <= 0
    disables it). uplink (not the default, see the module docstring): with both tcp listen
    and tcp connect endpoints, only an uplink session is ever reopened."""
    import zenoh

    upstream = upstream_tcp_endpoints(conf_json5) if relink_after_s > 0 else []
    local = local_tcp_endpoints(conf_json5) if upstream and uplink else []
    if not local:
        return _serve(zenoh, lambda: _router_config(zenoh, conf_json5), _has_router_link,
                      "session", upstream, stop, relink_after_s, poll_s)
    local_conf = _router_config(zenoh, conf_json5)
    local_conf.insert_json5("connect/endpoints", "[]")
    with zenoh.open(local_conf) as local_session:
        log.info("router %s up (local)", local_session.zid())
        own = {str(local_session.zid())}

        def uplink_config():
            conf = _router_config(zenoh, conf_json5)
            conf.insert_json5("adminspace/enabled", "false")
            conf.insert_json5("listen/endpoints", "[]")
            ups = _endpoints(conf_json5, "connect")
            conf.insert_json5("connect/endpoints", json.dumps(local + ups))
            return conf

        probe = UpstreamProbe(local_session, own)
        return _serve(zenoh, uplink_config, probe.linked, "uplink", upstream, stop,
                      relink_after_s, poll_s)


def _router_config(zenoh, conf_json5: str):
    conf = zenoh.Config.from_json5(conf_json5)
    # a read-only admin space (as zenohd has): `@/<zid>/router/**` shows links and routes
    conf.insert_json5("adminspace/enabled", "true")
    return conf


def _serve(zenoh, make_config, linked, what: str, upstream, stop, relink_after_s,
           poll_s) -> int:
    """Keep a session from make_config() open until stop, reopening it when the watchdog
    says so; linked(session) tells whether its upstream link works."""
    reopened = 0
    while not stop.is_set():
        with zenoh.open(make_config()) as session:
            log.info("router %s up%s", session.zid(), " (uplink)" if what == "uplink" else "")
            watch = LinkWatch(relink_after_s, lambda: _any_reachable(upstream))
            while not stop.wait(poll_s):
                if not upstream:
                    continue
                if watch.due(linked(session), time.monotonic()):
                    log.warning("no working router link for %.0f s while the upstream "
                                "accepts connections: reopening the %s", relink_after_s, what)
                    reopened += 1
                    break
    return reopened


def _has_router_link(session) -> bool:
    return bool(list(session.info.routers_zid()))


class UpstreamProbe:
    """Whether the uplink's route works. Measured (partition-10s, Zenoh 1.10.2): after a
    heal the uplink sometimes kept its router link while nothing went through for the rest
    of the run (146 registrations never delivered), so a router link alone is not enough:
    a router beyond this process must answer an admin-space query from the local session
    (through the uplink) and list the uplink among its sessions. An upstream that has never
    answered (admin space off: not an `mrmap router`) is judged by the router link alone."""

    def __init__(self, local_session, own: set[str]):
        self._local = local_session
        self._own = own
        self.answered_once = False

    def linked(self, uplink) -> bool:
        if self._answers(str(uplink.zid())):
            self.answered_once = True
            return True
        return not self.answered_once and \
            bool({str(z) for z in uplink.info.routers_zid()} - self._own)

    def _answers(self, uplink_zid: str) -> bool:
        mine = self._own | {uplink_zid}
        try:
            for reply in self._local.get("@/*/router", timeout=PROBE_TIMEOUT_S):
                if reply.ok is None:
                    continue
                zid = str(reply.ok.key_expr).split("/")[1]
                if zid in mine:
                    continue
                info = json.loads(reply.ok.payload.to_bytes())
                if any(str(s.get("peer")) == uplink_zid for s in info.get("sessions") or []):
                    return True
        except Exception as e:  # noqa: BLE001 - a failed probe means: no answer
            log.debug("upstream probe failed: %s", e)
        return False


def _any_reachable(endpoints: Sequence[tuple[str, int]]) -> bool:
    return any(tcp_reachable(h, p) for h, p in endpoints)
