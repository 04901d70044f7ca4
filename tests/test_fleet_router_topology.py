"""The plain-tcp router topology `bench.latency --secure` compares `--secure` with: a router
on the run's port, the center and the agent its clients, and the fleet maps through it with
every registration applied once (real processes and Zenoh sessions on loopback)."""

import pytest

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.distributed import run_distributed_demo

pytestmark = pytest.mark.integration


def test_a_plain_router_between_center_and_agents(tmp_path):
    opts = DemoOptions(robots=1, duration=4.0, seed=0, fast=True, progress=False,
                       out=tmp_path)
    report = run_distributed_demo(opts, router=True)
    # the router holds the port (a center listening there too would have failed to start)
    assert " up" in (tmp_path / "logs" / "router.log").read_text()
    r = report["robots"]["r0"]
    assert r["registered"] == r["registrations_sent"] > 0
    assert report["center"]["registered"]["r0"] == r["registered"]
