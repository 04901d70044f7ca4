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
    config_from_args,
    parse_json5,
    zenoh_config_json,
)
from mrmap.protocol.errors import EndpointConfigError

JSON5 = """// a zenoh config, json5 style
{
  /* block
     comment */
  mode: 'client',
  connect: { endpoints: ["tcp/10.0.0.1:7447",], timeout_ms: -1 },
  "listen": { endpoints: [] },
  scouting: { multicast: { enabled: true, address: "224.0.0.224:7446" },
              gossip: { enabled: true }, },
  transport: { link: { tx: { lease: 0x2710, x: +1.5e1, y: .5, z: -Infinity } } },
  escaped: "a\\tb\\u0041",
}
"""


def _args(role, argv):
    p = argparse.ArgumentParser()
    add_endpoint_arguments(p, role)
    return p.parse_args(argv)


def test_parse_json5_features():
    conf = parse_json5(JSON5)
    assert conf["mode"] == "client"
    assert conf["connect"] == {"endpoints": ["tcp/10.0.0.1:7447"], "timeout_ms": -1}
    assert conf["transport"]["link"]["tx"] == {"lease": 10000, "x": 15.0, "y": 0.5,
                                               "z": float("-inf")}
    assert conf["escaped"] == "a\tbA"


@pytest.mark.parametrize("bad", ["{a: }", "{a: 1", "[1 2]", "{'a': 'x}", "{a: 1} x", "/* x"])
def test_parse_json5_refuses_garbage(bad):
    with pytest.raises(EndpointConfigError, match="json5 line"):
        parse_json5(bad)


def test_plain_config():
    conf = json.loads(zenoh_config_json(connect=["tcp/127.0.0.1:1234"],
                                        listen=["tcp/127.0.0.1:0"]))
    assert conf == {"mode": "peer", "connect": {"endpoints": ["tcp/127.0.0.1:1234"]},
                    "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
                    "scouting": {"multicast": {"enabled": False}}}


def test_file_overrides_only_what_is_passed(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text(JSON5)
    kept = json.loads(zenoh_config_json(mode=None, config_file=f, multicast=None))
    assert kept["mode"] == "client" and kept["scouting"]["multicast"]["enabled"] is True
    assert kept["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    assert kept["scouting"]["gossip"] == {"enabled": True}
    over = json.loads(zenoh_config_json(mode="peer", config_file=f, multicast=False,
                                         connect=["tcp/127.0.0.1:9"]))
    assert over["mode"] == "peer" and over["scouting"]["multicast"]["enabled"] is False
    assert over["connect"] == {"endpoints": ["tcp/127.0.0.1:9"], "timeout_ms": -1}
    assert over["transport"]["link"]["tx"]["lease"] == 10000


@pytest.mark.parametrize("kw", [{"mode": "server"}, {"connect": ["10.0.0.1:7447"]},
                                {"listen": "tcp/127.0.0.1:0"}, {"connect": ["tcp/ a"]},
                                {"config_file": "/nonexistent/z.json5"}])
def test_bad_arguments_refused(kw):
    with pytest.raises(EndpointConfigError):
        zenoh_config_json(**kw)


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


def test_zenoh_config_file_argument_keeps_file(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text(JSON5)
    conf = json.loads(config_from_args(_args(Role.MEMBER, ["--zenoh-config", str(f)])))
    assert conf["mode"] == "client" and conf["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    conf = json.loads(config_from_args(_args(Role.MEMBER, ["--zenoh-config", str(f),
                                                           "--mode", "peer"])))
    assert conf["mode"] == "peer" and conf["scouting"]["multicast"]["enabled"] is True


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
