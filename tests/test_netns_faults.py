"""Faults on a host's link: partition + heal, random loss, tbf rate cap, clear."""

import time

import pytest

from mrmap.deploy.netns import NetnsError, PartitionMode, Topology, missing_tools
from mrmap.deploy.netns.faults import LinkState, nft_script
from mrmap.deploy.netns.probe import run_probe, start_probe, wait_for_json

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(bool(missing_tools()), reason=f"netns needs {missing_tools()}"),
]

ECHO_PORT = 7700
UDP_PORT = 7701
SINK_PORT = 7702


@pytest.fixture(scope="module")
def topo(tmp_path_factory):
    with Topology(robots=1, log_dir=tmp_path_factory.mktemp("netns")) as t:
        start_probe(t.fleet, "tcp-echo-server", "--port", ECHO_PORT, "--seconds", 120,
                    name="echo")
        yield t


@pytest.fixture()
def robot(topo):
    robot = topo.robots[0]
    yield robot
    topo.clear_faults(robot)


def _reaches(topo, robot, timeout=0.5):
    return run_probe(robot, "tcp-echo", topo.fleet.address, "--port", ECHO_PORT,
                     "--timeout", timeout)["ok"]


def _until(predicate, timeout):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.parametrize("mode", list(PartitionMode))
def test_partition_blocks_and_heal_restores(topo, robot, mode):
    assert _reaches(topo, robot)
    topo.partition(robot, mode=mode)
    assert topo.link_state(robot).partition is mode
    assert not _reaches(topo, robot)
    # loopback inside the partitioned host still works (its own sensors/agent keep talking)
    start_probe(robot, "tcp-echo-server", "--port", ECHO_PORT, "--seconds", 5, name="local")
    assert run_probe(robot, "tcp-echo", "127.0.0.1", "--port", ECHO_PORT)["ok"]
    topo.heal(robot)
    assert _until(lambda: _reaches(topo, robot, timeout=1.0), timeout=10)


def test_timed_partition_heals_by_itself(topo, robot):
    topo.partition(robot, seconds=1.0)
    assert not _reaches(topo, robot)
    assert _until(lambda: _reaches(topo, robot, timeout=1.0), timeout=10)
    assert topo.link_state(robot).partition is None


def _udp_received(topo, robot, count):
    sink = start_probe(topo.fleet, "udp-count", "--port", UDP_PORT, "--idle", 0.5, name="udp")
    run_probe(robot, "udp-send", topo.fleet.address, "--port", UDP_PORT, "--count", count)
    return wait_for_json(sink, "received", timeout=15)["received"]


def test_random_loss_drops_about_that_share(topo, robot):
    assert _udp_received(topo, robot, 500) == 500  # the measurement itself loses nothing
    topo.loss(robot, 30)
    received = _udp_received(topo, robot, 500)
    # binomial(500, 0.7): mean 350, sd ~10; the tolerance is wide on purpose
    assert 280 <= received <= 420, received


def test_loss_and_partition_compose_and_heal_keeps_the_loss(topo, robot):
    topo.loss(robot, 100)
    topo.partition(robot)
    topo.heal(robot)
    assert topo.link_state(robot) == LinkState(loss_percent=100.0)
    assert not _reaches(topo, robot)
    topo.clear_faults(robot)
    assert _until(lambda: _reaches(topo, robot, timeout=1.0), timeout=10)


def _tcp_rate(sender, receiver, seconds):
    sink = start_probe(receiver, "tcp-sink", "--port", SINK_PORT, "--seconds", 15, name="sink")
    run_probe(sender, "tcp-blast", receiver.address, "--port", SINK_PORT, "--seconds", seconds,
              timeout=20)
    return wait_for_json(sink, "bytes_per_s", timeout=15)["bytes_per_s"]


def test_rate_cap_limits_tcp_both_directions(topo, robot):
    cap_kbit = 2000
    cap_bytes_per_s = cap_kbit * 1000 / 8
    uncapped = _tcp_rate(robot, topo.fleet, 0.3)
    topo.rate_cap(robot, cap_kbit)
    up = _tcp_rate(robot, topo.fleet, 1.0)
    down = _tcp_rate(topo.fleet, robot, 1.0)
    assert up < 2 * cap_bytes_per_s, up
    assert down < 2 * cap_bytes_per_s, down
    assert uncapped > 10 * cap_bytes_per_s, uncapped
    assert up > 0.25 * cap_bytes_per_s  # capped, not cut off


def test_bad_fault_arguments_are_refused(topo, robot):
    with pytest.raises(NetnsError, match="percent"):
        topo.loss(robot, 130)
    with pytest.raises(NetnsError, match="kbit"):
        topo.rate_cap(robot, 0)
    with pytest.raises(NetnsError, match="no host"):
        topo.partition("nowhere")


def test_nft_script_renders_state():
    assert "chain" not in nft_script("eth0", LinkState())
    script = nft_script("eth0", LinkState(partition=PartitionMode.DROP, loss_percent=12.5))
    assert 'iifname "eth0" drop' in script and 'oifname "eth0" drop' in script
    assert script.count("numgen random mod 10000 < 1250 drop") == 2
