"""A --zenoh-config file is read by Zenoh's own json5 loader; flags given are laid over it."""

import argparse
import json

import pytest

from mrmap.deploy.router import upstream_tcp_endpoints
from mrmap.deploy.zenoh_config import config_file_json, config_from_args, config_value
from mrmap.protocol.endpoints import Role, add_endpoint_arguments
from mrmap.protocol.errors import EndpointConfigError

JSON5 = """// a zenoh config, json5 style
{
  /* block
     comment */
  mode: 'client',
  connect: { endpoints: ["tcp/10.0.0.1:7447",], },
  scouting: { multicast: { enabled: true, }, gossip: { enabled: true }, },
  transport: { link: { tx: { lease: 0x2710 } } },
}
"""


def _args(argv):
    p = argparse.ArgumentParser()
    add_endpoint_arguments(p, Role.MEMBER)
    return p.parse_args(argv)


def test_file_read_with_zenoh_semantics(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text(JSON5)
    conf = json.loads(config_file_json(f))
    assert conf["mode"] == "client" and conf["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    assert conf["scouting"]["multicast"]["enabled"] is True
    assert conf["transport"]["link"]["tx"]["lease"] == 10000


def test_flags_override_only_what_is_passed(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text(JSON5)
    kept = json.loads(config_from_args(_args(["--zenoh-config", str(f)])))
    assert kept["mode"] == "client" and kept["scouting"]["multicast"]["enabled"] is True
    over = config_from_args(_args(["--zenoh-config", str(f), "--mode", "peer",
                                   "--connect", "tcp/127.0.0.1:9"]))
    assert config_value(over, "mode") == "peer"
    assert config_value(over, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    assert config_value(over, "scouting/gossip/enabled") is True
    assert upstream_tcp_endpoints(over) == [("127.0.0.1", 9)]


@pytest.mark.parametrize("text", ["{mode: 1", "{mode: 'client'} x", "{no_such_key: 1}",
                                  "{mode: 'server'}"])
def test_bad_file_named_in_the_error(tmp_path, text):
    f = tmp_path / "bad.json5"
    f.write_text(text)
    with pytest.raises(EndpointConfigError, match="bad.json5"):
        config_file_json(f)


def test_missing_file_refused(tmp_path):
    with pytest.raises(EndpointConfigError, match="no such file"):
        config_file_json(tmp_path / "none.json5")
