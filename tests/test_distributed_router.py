"""The multi-host wiring on one host: `mrmap router`, and the center, a `mrmap sim-robot`
driver and an agent with `--source zenoh` all as Zenoh clients of that router. Every scan the
driver published is handled by the agent, and every registration is applied once."""

import json

import pytest
import zenoh

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.deploy.distributed import (
    ChildProcesses,
    FleetWatch,
    cli_argv,
    free_port,
    wait_for,
    wait_for_port,
)
from mrmap.protocol.endpoints import zenoh_config_json
from mrmap.sim2d.world import load_world

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)


@pytest.mark.slow
def test_center_driver_and_agent_through_a_router(tmp_path):
    port = free_port()
    router = f"tcp/127.0.0.1:{port}"
    client = ("--mode", "client", "--connect", router)
    spec = load_world("office_maze").default_robots(3, 0)[0]
    cfg = CenterConfig(robots=(RobotEntry("r0", tuple(spec.start_pose)),),
                       out_dir=tmp_path / "center", save_period_s=0.0, stats_period_s=0.1)
    (tmp_path / "center.toml").write_text(cfg.to_toml())
    children = ChildProcesses(tmp_path / "logs")
    try:
        children.start("router", cli_argv("router", "--listen", router))
        wait_for_port(port, 60, children)  # clients do not wait for a missing router
        children.start("center", cli_argv("center", "--config", str(tmp_path / "center.toml"),
                                          *client))
        x, y, th = spec.start_pose
        children.start("agent", cli_argv("agent", "--robot", "r0", "--source", "zenoh",
                                         "--initial-pose", f"{x},{y},{th}", "--idle-exit", "3",
                                         "--out", str(tmp_path / "agents"), *client))
        conf = zenoh_config_json("client", connect=[router])
        with zenoh.open(zenoh.Config.from_json5(conf)) as session:
            watch = FleetWatch(session)
            wait_for(lambda: watch.center_alive and "r0" in watch.alive
                     and watch.stats is not None, 90,
                     "the center and the agent via the router", children)
            driver = children.start("driver", cli_argv("sim-robot", "--robot", "r0",
                                                       "--duration", "3", *client))
            assert driver.wait(120) == 0, children.log_tail("driver")
            agent = children.procs["agent"]
            assert agent.wait(120) == 0, children.log_tail("agent")
            summary = json.loads((tmp_path / "agents" / "agent_r0.json").read_text())
            published = int(children.log_tail("driver", 1).split("published ")[1].split()[0])
            assert summary["scans"] == published == 120  # 3 s at 40 Hz, none lost
            assert summary["acked"] == summary["registrations"] > 0
            assert len(summary["truth"]) == summary["scans"]  # the driver's truth paired
            wait_for(lambda: watch.stats.registered.get("r0") == summary["registrations"], 10,
                     "the center's count")
    finally:
        children.stop_all()
