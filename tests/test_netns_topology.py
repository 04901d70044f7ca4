"""Namespaces come up, hosts reach each other, and teardown leaves nothing behind."""

import os
import subprocess
import sys

import pytest

from mrmap.deploy.netns import NetnsError, Topology, cleanup_stale, missing_tools
from mrmap.deploy.netns.probe import run_probe, start_probe, wait_for_json
from mrmap.deploy.netns.topology import list_namespaces

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(bool(missing_tools()), reason=f"netns needs {missing_tools()}"),
]

PORT = 7600


def _root_links_and_addrs() -> str:
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    addrs = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
    # drop counters/state that change by themselves; keep names and addresses
    return "\n".join(sorted(ln.split()[1] for ln in links.splitlines())) + addrs


def test_hosts_reach_each_other_and_root_namespace_is_untouched(tmp_path):
    before = _root_links_and_addrs()
    with Topology(robots=2, log_dir=tmp_path) as topo:
        assert _root_links_and_addrs() == before  # bridge + veths live only in namespaces
        assert [h.name for h in topo.robots] == ["robot0", "robot1"]
        assert len({h.address for h in topo.hosts.values()}) == 3
        start_probe(topo.fleet, "tcp-echo-server", "--port", PORT, "--seconds", 20, name="echo")
        for robot in topo.robots:
            assert run_probe(robot, "tcp-echo", topo.fleet.address, "--port", PORT)["ok"]
        # robot to robot over the bridge too, with UDP
        sink = start_probe(topo.robots[1], "udp-count", "--port", PORT, "--idle", 0.3, name="u")
        run_probe(topo.robots[0], "udp-send", topo.robots[1].address, "--port", PORT,
                  "--count", 50)
        assert wait_for_json(sink, "received", timeout=10)["received"] == 50
        # loopback is up in each host and separate from the root namespace's
        assert "127.0.0.1" in topo.fleet.run(["ip", "-o", "addr", "show", "lo"]).stdout


def test_unreachable_address_is_refused_not_routed(tmp_path):
    with Topology(robots=1, log_dir=tmp_path) as topo:
        # nothing outside the /24 is routable from a host: the probe fails at once
        assert not run_probe(topo.robots[0], "tcp-echo", "10.78.0.1", "--port", PORT)["ok"]


def test_teardown_removes_namespaces_links_and_processes(tmp_path):
    before = _root_links_and_addrs()
    with Topology(robots=2, log_dir=tmp_path) as topo:
        names = topo.namespaces
        procs = [h.spawn([sys.executable, "-c", "import time; time.sleep(60)"], name="sleeper")
                 for h in topo.hosts.values()]
        assert all(p.alive for p in procs)
    assert not set(names) & set(list_namespaces())
    assert not any(p.alive for p in procs)
    assert _root_links_and_addrs() == before


def test_teardown_after_an_error_inside_the_block(tmp_path):
    with pytest.raises(RuntimeError, match="boom"), Topology(robots=1, log_dir=tmp_path) as topo:
        names = topo.namespaces
        proc = topo.robots[0].spawn([sys.executable, "-c", "import time; time.sleep(60)"])
        raise RuntimeError("boom")
    assert not set(names) & set(list_namespaces())
    assert not proc.alive


def test_cleanup_stale_removes_namespaces_of_dead_runs_only():
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = f"mrm{dead.pid}-beef-fleet"
    mine = f"mrm{os.getpid()}-beef-fleet"
    subprocess.run(["ip", "netns", "add", stale], check=True)
    subprocess.run(["ip", "netns", "add", mine], check=True)
    try:
        removed = cleanup_stale()
        assert stale in removed
        assert mine not in removed and mine in list_namespaces()
    finally:
        for ns in (stale, mine):
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


def test_bad_names_and_public_subnets_are_refused():
    with pytest.raises(NetnsError, match="unique"):
        Topology(robots=["fleet"])
    with pytest.raises(NetnsError, match="private"):
        Topology(robots=1, subnet="8.8.8.0/24")
