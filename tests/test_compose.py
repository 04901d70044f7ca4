"""deploy/docker-compose.yml parses, and every command in it is a real `mrmap` subcommand whose
`--help` works and whose arguments that subcommand's parser accepts.
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mrmap.deploy.cli import SUBCOMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "deploy" / "docker-compose.yml"
DOCKERFILE = ROOT / "deploy" / "Dockerfile"


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load(COMPOSE.read_text())


def test_topology_fleet_router_center_and_three_robot_hosts(compose):
    services = compose["services"]
    assert {"fleet-router", "center"} <= set(services)
    for i in range(3):
        for part in ("router", "driver", "agent"):
            assert f"robot{i}-{part}" in services
        # a robot host = its router's network namespace, shared by its driver and agent
        for part in ("driver", "agent"):
            assert services[f"robot{i}-{part}"]["network_mode"] == f"service:robot{i}-router"
    assert services["center"]["network_mode"] == "service:fleet-router"
    networked = [n for n, s in services.items() if "networks" in s]
    assert sorted(networked) == sorted(["fleet-router", *(f"robot{i}-router" for i in range(3))])
    for name in networked:
        assert set(services[name]["networks"]) <= set(compose["networks"])
    # the map is written to a named volume
    volumes = services["center"]["volumes"]
    assert any(isinstance(v, str) and v.split(":")[0] in compose["volumes"] for v in volumes)
    assert "--out" in services["center"]["command"]


def _commands(compose):
    return {name: s["command"] for name, s in compose["services"].items()}


def test_every_command_is_an_mrmap_subcommand(compose):
    for name, command in _commands(compose).items():
        assert isinstance(command, list) and command[:1] == ["mrmap"], name
        assert command[1] in SUBCOMMANDS, f"{name}: {command[1]!r} is not an mrmap subcommand"


def test_every_subcommand_help_works_and_accepts_the_arguments(compose):
    subs = sorted({command[1] for command in _commands(compose).values()})
    failures = []
    for sub in subs:
        done = subprocess.run([sys.executable, "-m", "mrmap.deploy.cli", sub, "--help"], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            failures.append(f"mrmap {sub} --help: exit {done.returncode}: "
                            f"{done.stderr.strip()[-500:]}")
    assert not failures, "\n".join(failures)
    for name, command in _commands(compose).items():
        try:
            build_parser(load=command[1]).parse_args(command[1:])
        except SystemExit as exc:
            pytest.fail(f"service {name}: `{' '.join(command)}` is refused by its parser ({exc})")


def test_dockerfile_builds_the_package_and_provides_mrmap(compose):
    text = DOCKERFILE.read_text()
    assert re.search(r"^FROM python:3\.11", text, re.M)
    assert re.search(r"pip install .*\.", text)
    build = compose["services"]["fleet-router"]["build"]
    assert (COMPOSE.parent / build["context"] / build["dockerfile"]).resolve() == DOCKERFILE
    images = {s.get("image") for s in compose["services"].values()}
    assert images == {"mrmap:latest"}


def test_initial_poses_agree_between_center_roster_agents_and_world(compose):
    import tomllib

    from mrmap.sim2d.world import load_world

    roster = tomllib.loads(compose["configs"]["center_toml"]["content"])["robots"]
    poses = {r["id"]: r["initial_pose"] for r in roster}
    specs = load_world("office_maze").default_robots(3, 0)
    assert poses == {s.robot_id: list(s.start_pose) for s in specs}
    for k, spec in enumerate(specs):
        command = compose["services"][f"robot{k}-agent"]["command"]
        assert command[command.index("--robot") + 1] == spec.robot_id
        given = [float(v) for v in command[command.index("--initial-pose") + 1].split(",")]
        assert given == pytest.approx(list(spec.start_pose))


def test_clients_wait_for_a_healthy_router_and_restart_on_failure(compose):
    services = compose["services"]
    routers = {n for n, s in services.items() if s["command"][1] == "router"}
    for name in routers:
        assert "healthcheck" in services[name], name
    for name, s in services.items():
        if name == "certs":  # the one-shot that writes the fleet's identities
            continue
        if name == "fleet-router":  # starts once the identities exist
            assert s["depends_on"] == {"certs": {"condition": "service_completed_successfully"}}
            continue
        deps = s["depends_on"]
        assert isinstance(deps, dict), f"{name}: depends_on needs conditions"
        for dep, cond in deps.items():
            want = "service_healthy" if dep in routers else "service_started"
            assert cond == {"condition": want}, (name, dep)
        assert s.get("restart") == "on-failure", name


def test_sample_json5_beside_compose_is_a_zenoh_client_config():
    from mrmap.deploy.zenoh_config import config_file_json, config_value

    text = config_file_json(COMPOSE.parent / "zenoh-client.json5")
    assert config_value(text, "mode") == "client"
    assert config_value(text, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert config_value(text, "scouting/multicast/enabled") is False


def test_each_host_mounts_only_its_own_certificates(compose):
    # a robot host gets hosts/rN (its robot's and its router's keys), never the fleet router's
    services = compose["services"]
    for name, s in services.items():
        if name == "certs":
            continue
        mounts = [v for v in s.get("volumes", []) if isinstance(v, dict) and v["source"] == "certs"]
        assert not [v for v in s.get("volumes", []) if isinstance(v, str) and
                    v.startswith("certs:")], name
        assert len(mounts) == 1 and mounts[0]["read_only"] is True, name
        host = "fleet" if name in ("fleet-router", "center") else f"r{name[5]}"
        assert mounts[0]["volume"]["subpath"] == f"hosts/{host}", name
        if name.startswith("robot") and name.endswith("-router"):
            command = s["command"]
            assert command[command.index("--identity") + 1] == f"{host}-router"
