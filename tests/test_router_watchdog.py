"""`mrmap router`'s upstream-link watchdog (deploy.router): it reopens the session only when it
has had no router link for a while AND the upstream accepts TCP connections, and traffic
flows through the reopened router (real Zenoh sessions on loopback, multicast off)."""

import json
import logging
import socket
import threading
import time

import pytest

from mrmap.deploy.distributed import free_port
from mrmap.deploy.router import (
    LinkWatch,
    run_router,
    tcp_reachable,
    upstream_tcp_endpoints,
)

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)


def _conf(mode, listen=(), connect=()):
    return json.dumps({"mode": mode, "listen": {"endpoints": list(listen)},
                       "connect": {"endpoints": list(connect)},
                       "scouting": {"multicast": {"enabled": False}}})


def test_upstream_endpoints_are_the_tcp_connect_ones():
    conf = _conf("router", ["tcp/127.0.0.1:1"],
                 ["tcp/10.0.0.1:7447", "tcp/[::1]:7448#retry_period_init_ms=100", "udp/x:1"])
    assert upstream_tcp_endpoints(conf) == [("10.0.0.1", 7447), ("::1", 7448)]
    assert upstream_tcp_endpoints(_conf("router", ["tcp/127.0.0.1:1"])) == []
    assert upstream_tcp_endpoints("{ not json") == []


def test_link_watch_waits_for_the_time_and_the_upstream():
    reachable = [False]
    w = LinkWatch(2.0, lambda: reachable[0])
    assert not w.due(False, 0.0)
    assert not w.due(False, 5.0)  # long unlinked but the network is still cut: keep going
    assert w.held_back == 1
    reachable[0] = True
    assert w.due(False, 5.0)
    assert not w.due(True, 6.0)  # linked again: the clock restarts
    assert not w.due(False, 7.0)
    assert w.due(False, 9.0)


def test_tcp_reachable():
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        assert tcp_reachable("127.0.0.1", srv.getsockname()[1])
    assert not tcp_reachable("127.0.0.1", free_port(), timeout_s=0.5)


def _start(conf, stop, relink_after_s):
    out = {}
    t = threading.Thread(target=lambda: out.update(n=run_router(conf, stop, relink_after_s,
                                                                0.1)), daemon=True)
    t.start()
    return t, out


def _await_port(port: int, timeout_s: float) -> None:
    """Wait (bounded) until the router in its thread listens on port: a client opened
    before that fails to open (seen in a loaded CI run)."""
    deadline = time.monotonic() + timeout_s
    while not tcp_reachable("127.0.0.1", port) and time.monotonic() < deadline:
        time.sleep(0.05)


def _await_log(caplog, text: str, timeout_s: float) -> bool:
    """Wait (bounded) until the captured log holds text."""
    deadline = time.monotonic() + timeout_s
    while text not in caplog.text and time.monotonic() < deadline:
        time.sleep(0.05)
    return text in caplog.text


def test_no_reopen_while_the_upstream_is_unreachable(caplog):
    caplog.set_level(logging.DEBUG, logger="mrmap.router")
    stop = threading.Event()
    t, out = _start(_conf("router", [f"tcp/127.0.0.1:{free_port()}"],
                          [f"tcp/127.0.0.1:{free_port()}"]), stop, 0.3)
    waiting = "the upstream is unreachable: waiting"
    try:
        # the watchdog was due to reopen three times and held back each time
        deadline = time.monotonic() + 20
        while caplog.text.count(waiting) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert caplog.text.count(waiting) >= 3, caplog.text
    finally:
        stop.set()
        t.join(timeout=10)
    assert not t.is_alive()
    assert out["n"] == 0, caplog.text


def test_reopens_when_reachable_but_unlinked_and_then_routes(caplog):
    caplog.set_level(logging.INFO, logger="mrmap.router")
    what = "session"
    up_port, own_port = free_port(), free_port()
    stop = threading.Event()
    # the upstream port accepts TCP but speaks no Zenoh: reachable, never linked
    with socket.socket() as fake:
        fake.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        fake.bind(("127.0.0.1", up_port))
        fake.listen(16)
        t, out = _start(_conf("router", [f"tcp/127.0.0.1:{own_port}"],
                              [f"tcp/127.0.0.1:{up_port}"]), stop, 0.3)
        _await_log(caplog, f"reopening the {what}", 20)
    try:
        assert f"reopening the {what}" in caplog.text
        _await_port(own_port, 20)
        got = []
        with zenoh.open(zenoh.Config.from_json5(
                _conf("router", [f"tcp/127.0.0.1:{up_port}"]))) as upstream, \
             zenoh.open(zenoh.Config.from_json5(
                _conf("client", connect=[f"tcp/127.0.0.1:{own_port}"]))) as client:
            upstream.declare_subscriber("watchdog/**", lambda s: got.append(1))
            deadline = time.monotonic() + 20
            while not got and time.monotonic() < deadline:
                client.put("watchdog/x", b"1")
                time.sleep(0.2)
        assert got, "nothing reached the upstream router through the reopened router"
    finally:
        stop.set()
        t.join(timeout=10)
    assert not t.is_alive()
    assert out["n"] >= 1


@pytest.mark.parametrize("admin", [True, False])
def test_no_reopen_while_the_upstream_router_works(caplog, admin):
    """A working route is never reopened, however short relink_after is, whether the
    upstream is an `mrmap router` (admin space on) or another router."""
    caplog.set_level(logging.INFO, logger="mrmap.router")
    up_port, own_port = free_port(), free_port()
    stop = threading.Event()
    up_conf = zenoh.Config.from_json5(_conf("router", [f"tcp/127.0.0.1:{up_port}"]))
    up_conf.insert_json5("adminspace/enabled", "true" if admin else "false")
    with zenoh.open(up_conf):
        t, out = _start(_conf("router", [f"tcp/127.0.0.1:{own_port}"],
                              [f"tcp/127.0.0.1:{up_port}"]), stop, 0.3)
        try:
            _await_log(caplog, "up", 10)
            time.sleep(3.0)  # 10x relink_after with the route working
        finally:
            stop.set()
            t.join(timeout=10)
    assert "router" in caplog.text
    assert out["n"] == 0, caplog.text
