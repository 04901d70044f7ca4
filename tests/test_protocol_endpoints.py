"""Zenoh config text from arguments: defaults per role, file overrides, and real sessions."""

import argparse
import json
import socket
import time

import pytest

from mrmap.protocol.endpoints import (
    DEFAULT_CENTER_ENDPOINT,
    LOOPBACK_EPHEMERAL_ENDPOINT,
    Role,
    add_endpoint_arguments,
    check_endpoint,
    config_from_args,
    zenoh_config_json,
)
from mrmap.protocol.errors import EndpointConfigError


def _args(role, argv):
    p = argparse.ArgumentParser()
    add_endpoint_arguments(p, role)
    return p.parse_args(argv)


def test_plain_config():
    conf = json.loads(zenoh_config_json(connect=["tcp/127.0.0.1:1234"],
                                        listen=["tcp/127.0.0.1:0"]))
    assert conf == {"mode": "peer", "connect": {"endpoints": ["tcp/127.0.0.1:1234"]},
                    "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
                    "scouting": {"multicast": {"enabled": False}}}


@pytest.mark.parametrize("kw", [{"mode": "server"}, {"connect": ["10.0.0.1:7447"]},
                                {"listen": "tcp/127.0.0.1:0"}, {"connect": ["tcp/ a"]}])
def test_bad_arguments_refused(kw):
    with pytest.raises(EndpointConfigError):
        zenoh_config_json(**kw)


@pytest.mark.parametrize("bad", ["tcp/127.0.0.1", "tcp/127.0.0.1:abc", "tcp/127.0.0.1:70000",
                                 "udp//", "tcp/:7447", "7447", "tcp/10.0.0.1:"])
def test_bad_endpoints_refused_at_parse_time(bad, capsys):
    """Zenoh accepts a portless endpoint and then waits in silence: refused by argparse."""
    with pytest.raises(SystemExit):
        _args(Role.MEMBER, ["--connect", bad])
    assert "endpoint" in capsys.readouterr().err
    with pytest.raises(EndpointConfigError):
        check_endpoint(bad)


@pytest.mark.parametrize("good", ["tcp/127.0.0.1:7447", "tcp/[::1]:0", "udp/robot-1.lan:7447",
                                  "tcp/10.0.0.1:7447#iface=eth0", "unixsock-stream//tmp/z"])
def test_good_endpoints_pass(good):
    assert check_endpoint(good) == good


def test_role_defaults():
    center = json.loads(config_from_args(_args(Role.CENTER, [])))
    assert center["listen"]["endpoints"] == [DEFAULT_CENTER_ENDPOINT]
    assert center["connect"]["endpoints"] == [] and center["mode"] == "peer"
    assert center["scouting"]["multicast"]["enabled"] is False
    agent = json.loads(config_from_args(_args(Role.MEMBER, [])))
    assert agent["connect"]["endpoints"] == [DEFAULT_CENTER_ENDPOINT]
    assert agent["listen"]["endpoints"] == [LOOPBACK_EPHEMERAL_ENDPOINT]
    router = json.loads(config_from_args(_args(Role.ROUTER, [])))
    assert router["mode"] == "router"
    given = json.loads(config_from_args(_args(Role.MEMBER, [
        "--connect", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447",
        "--mode", "client", "--multicast"])))
    assert given["connect"]["endpoints"] == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert given["mode"] == "client" and given["scouting"]["multicast"]["enabled"] is True


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.integration
def test_center_and_members_find_each_other_over_loopback():
    """The no-flags scheme, on a free port instead of 7447: members connect to the center's
    port (even when started first), and see each other's publications."""
    zenoh = pytest.importorskip("zenoh")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    member_conf = zenoh_config_json(connect=[endpoint], listen=[LOOPBACK_EPHEMERAL_ENDPOINT])
    center_conf = zenoh_config_json(listen=[endpoint])
    got = {}
    sessions = []
    try:
        for name in ("a", "b"):  # members first: they must retry until the center is up
            s = zenoh.open(zenoh.Config.from_json5(member_conf))
            sessions.append(s)
            got[name] = set()
            s.declare_subscriber("mrmaptest/**",
                                 lambda smp, n=name: got[n].add(str(smp.key_expr)))
        center = zenoh.open(zenoh.Config.from_json5(center_conf))
        sessions.append(center)
        got["c"] = set()
        center.declare_subscriber("mrmaptest/**", lambda smp: got["c"].add(str(smp.key_expr)))
        want = {"mrmaptest/a", "mrmaptest/b", "mrmaptest/c"}
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not all(v >= want for v in got.values()):
            for name, s in zip(("a", "b", "c"), sessions, strict=True):
                s.put(f"mrmaptest/{name}", b"x")
            time.sleep(0.1)
        assert all(v >= want for v in got.values()), got
    finally:
        for s in sessions:
            s.close()
