"""`mrmap router` with --connect reopens its session when it has had no router link for a
while, and traffic flows through it again once the upstream router is there (real Zenoh
sessions on loopback, multicast off)."""

import json
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")

from deploy.commands.router import _has_connect_endpoints, run_router  # noqa: E402
from deploy.distributed import free_port  # noqa: E402


def _conf(mode, listen=(), connect=()):
    return json.dumps({"mode": mode, "listen": {"endpoints": list(listen)},
                       "connect": {"endpoints": list(connect)},
                       "scouting": {"multicast": {"enabled": False}}})


def test_connect_endpoints_are_detected():
    assert _has_connect_endpoints(_conf("router", connect=["tcp/127.0.0.1:1"]))
    assert not _has_connect_endpoints(_conf("router", listen=["tcp/127.0.0.1:1"]))
    assert not _has_connect_endpoints("{ not json")


def test_router_relinks_and_routes_again(caplog):
    up_port, own_port = free_port(), free_port()
    stop = threading.Event()
    caplog.set_level("INFO", logger="mrmap.router")
    t = threading.Thread(target=run_router, daemon=True, args=(
        _conf("router", [f"tcp/127.0.0.1:{own_port}"], [f"tcp/127.0.0.1:{up_port}"]), stop, 1.0))
    t.start()
    try:
        deadline = time.monotonic() + 20
        while "reopening the session" not in caplog.text and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "reopening the session" in caplog.text  # no upstream: it relinked
        got = []
        with zenoh.open(zenoh.Config.from_json5(
                _conf("router", [f"tcp/127.0.0.1:{up_port}"]))) as upstream, \
             zenoh.open(zenoh.Config.from_json5(
                _conf("client", connect=[f"tcp/127.0.0.1:{own_port}"]))) as client:
            upstream.declare_subscriber("relink/**", lambda s: got.append(1))
            deadline = time.monotonic() + 20
            while not got and time.monotonic() < deadline:
                client.put("relink/x", b"1")
                time.sleep(0.2)
        assert got, "nothing reached the upstream router through the relinked router"
    finally:
        stop.set()
        t.join(timeout=10)
    assert not t.is_alive()
