"""`--secure DIR` on the commands: the Zenoh config each role gets (TLS only, mutual TLS with
its own identity, no scouting, a client below the router) and the one-line errors."""

import argparse
import json

import pytest

from mrmap.deploy.certs import create_fleet
from mrmap.protocol.endpoints import Role, add_endpoint_arguments, config_from_args
from mrmap.protocol.errors import EndpointConfigError


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    create_fleet(d, ["r0"])
    return d


def _conf(role: Role, argv: list[str], robot: str | None = None) -> dict:
    p = argparse.ArgumentParser()
    add_endpoint_arguments(p, role)
    args = p.parse_args(argv)
    if robot is not None:
        args.robot = robot
    return json.loads(config_from_args(args))


def _tls(conf: dict) -> dict:
    return conf["transport"]["link"]["tls"]


def test_an_agent_is_a_tls_client_of_the_default_router_with_its_robot_identity(certs):
    conf = _conf(Role.MEMBER, ["--secure", str(certs)], robot="r0")
    assert conf["mode"] == "client" and "listen" not in conf
    assert conf["connect"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert conf["transport"]["link"]["protocols"] == ["tls"]
    tls = _tls(conf)
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["connect_certificate"] == str(certs / "r0.pem")
    assert tls["connect_private_key"] == str(certs / "r0.key")
    assert tls["root_ca_certificate"] == str(certs / "ca.pem")
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["scouting"]["gossip"]["enabled"] is False


def test_the_center_becomes_a_client_and_the_router_serves_tls(certs):
    center = _conf(Role.CENTER, ["--secure", str(certs)])
    assert center["mode"] == "client" and "listen" not in center
    assert _tls(center)["connect_certificate"] == str(certs / "center.pem")
    router = _conf(Role.ROUTER, ["--secure", str(certs), "--connect", "tcp/10.0.0.1:7447"])
    assert router["mode"] == "router"
    assert router["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert router["connect"]["endpoints"] == ["tls/10.0.0.1:7447"]
    assert _tls(router)["listen_certificate"] == str(certs / "router.pem")


@pytest.mark.parametrize("argv, robot, says", [
    (["--connect", "udp/127.0.0.1:7447"], "r0", "TLS links only"),
    ([], None, "--identity"),
    (["--identity", "r7"], None, "r7.pem missing"),
    (["--multicast"], "r0", "no scouting"),
])
def test_bad_secure_arguments_say_what_to_do(certs, argv, robot, says):
    with pytest.raises(EndpointConfigError, match=says):
        _conf(Role.MEMBER, ["--secure", str(certs), *argv], robot=robot)


def test_the_compose_deployment_is_secure_by_default():
    import yaml
    from test_compose import COMPOSE

    services = yaml.safe_load(COMPOSE.read_text())["services"]
    for name, service in services.items():
        command = service["command"]
        if name == "certs":
            assert command[:2] == ["mrmap", "certs"]
            continue
        assert command[command.index("--secure") + 1] == "/certs", name
        certs = [v for v in service["volumes"] if isinstance(v, dict) and v["source"] == "certs"]
        assert [(v["target"], v["read_only"]) for v in certs] == [("/certs", True)], name
        assert not any(a.startswith("tcp/") for a in command), name


def test_demo_takes_a_fleet_directory(certs):
    from mrmap.deploy.demo_options import add_demo_arguments, options_from_args

    p = argparse.ArgumentParser()
    add_demo_arguments(p)
    opts = options_from_args(p.parse_args(["--secure", str(certs)]))
    assert opts.secure == certs
    assert json.loads(json.dumps(opts.as_dict()))["secure"] == str(certs)
