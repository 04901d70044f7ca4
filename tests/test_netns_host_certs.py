"""Which certificates each host of the netns deployment is given (no namespaces needed: the
commands only): a robot host holds its robot's and its own router's key, never router.key
(the fleet router's, with every right) or ca.key."""

from mrmap.deploy.certs import create_fleet
from mrmap.deploy.netns.demo import FleetDeployment, MultihostOptions
from mrmap.deploy.netns.topology import Topology


def _flag(argv, name):
    return argv[argv.index(name) + 1]


def test_each_process_runs_with_its_own_hosts_certificates(tmp_path):
    dep = FleetDeployment(Topology(robots=2, log_dir=tmp_path / "logs"),
                          MultihostOptions(robots=2), tmp_path)
    create_fleet(dep.certs_dir, ["r0", "r1"], hosts=[dep.topo.fleet.address])
    for k in range(2):
        router = dep.argv(f"robot{k}-router")
        assert _flag(router, "--identity") == f"r{k}-router"
        for part in ("router", "agent", "driver"):
            secure = dep.argv(f"robot{k}-{part}")
            folder = tmp_path / "certs" / "hosts" / f"r{k}"
            assert _flag(secure, "--secure") == str(folder)
        held = sorted(p.name for p in folder.glob("*.key"))
        assert held == [f"r{k}-router.key", f"r{k}.key"]
    for name in ("fleet-router", "center"):
        assert _flag(dep.argv(name), "--secure") == str(tmp_path / "certs" / "hosts" / "fleet")
        assert "--identity" not in dep.argv(name)


def test_insecure_deployment_takes_no_certificates(tmp_path):
    dep = FleetDeployment(Topology(robots=1, log_dir=tmp_path / "logs"),
                          MultihostOptions(robots=1, secure=False), tmp_path)
    for name in ("fleet-router", "center", "robot0-router", "robot0-agent"):
        assert "--secure" not in dep.argv(name) and "--identity" not in dep.argv(name)
