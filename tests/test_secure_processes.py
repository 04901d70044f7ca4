"""A secure loopback fleet mapping end to end: `mrmap certs`, then `mrmap router`, `center`,
`agent --source zenoh` and `sim-robot`, every one with `--secure DIR` (TLS only, mutual TLS,
the router's generated access control). Every scan the driver published is handled, every
registration is applied once; meanwhile r1's certificate forging r0's registrations gets
nothing to the center, and a viewer (read only) sees the center's stats."""

import json

import numpy as np
import pytest
import zenoh

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.deploy.cli import main
from mrmap.deploy.distributed import (
    ChildProcesses,
    FleetWatch,
    cli_argv,
    free_port,
    wait_for,
    wait_for_port,
)
from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.endpoints import zenoh_config_json
from mrmap.protocol.messages import Registration, Scan
from mrmap.protocol.tls import secure_config_json
from mrmap.sim2d.world import load_world


def _forged_registration(seq: int) -> Registration:
    scan = Scan(0.0, -1.0, 0.1, 0.1, 30.0, np.full(21, 0.5, dtype=np.float32))
    return Registration("r0", "forged", seq, float(seq), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), scan)


@pytest.mark.slow  # ~50 s here, most of it the agent's start (as the plain router test)
def test_secure_fleet_maps_and_refuses_a_forger(tmp_path):
    certs = tmp_path / "certs"
    assert main(["certs", "--out", str(certs), "--robots", "r0,r1"]) == 0
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    secure = ("--secure", str(certs), "--connect", endpoint)
    spec = load_world("office_maze").default_robots(3, 0)[0]
    cfg = CenterConfig(robots=(RobotEntry("r0", tuple(spec.start_pose), max_rate_hz=40.0),
                               RobotEntry("r1", (0.0, 0.0, 0.0))),
                       out_dir=tmp_path / "center", save_period_s=0.0, stats_period_s=0.1)
    (tmp_path / "center.toml").write_text(cfg.to_toml())
    children = ChildProcesses(tmp_path / "logs")
    try:
        children.start("router", cli_argv("router", "--secure", str(certs), "--listen",
                                          endpoint))
        wait_for_port(port, 60, children)
        children.start("center", cli_argv("center", "--config", str(tmp_path / "center.toml"),
                                          *secure))
        x, y, th = spec.start_pose
        children.start("agent", cli_argv("agent", "--robot", "r0", "--source", "zenoh",
                                         "--initial-pose", f"{x},{y},{th}", "--idle-exit", "3",
                                         "--out", str(tmp_path / "agents"), *secure))
        viewer_conf = secure_config_json(zenoh_config_json("client", connect=[endpoint]),
                                         certs, "viewer")
        forger_conf = secure_config_json(zenoh_config_json("client", connect=[endpoint]),
                                         certs, "r1")
        with zenoh.open(zenoh.Config.from_json5(viewer_conf)) as viewer, \
                zenoh.open(zenoh.Config.from_json5(forger_conf)) as forger:
            watch = FleetWatch(viewer)
            wait_for(lambda: watch.center_alive and "r0" in watch.alive
                     and watch.stats is not None, 240,
                     "the center and the agent via the secure router", children)
            driver = children.start("driver", cli_argv("sim-robot", "--robot", "r0",
                                                       "--duration", "3", *secure))
            forged = forger.declare_publisher(keys.register_key("default", "r0"))
            for seq in range(50):
                forged.put(encode(_forged_registration(seq)))
            assert driver.wait(120) == 0, children.log_tail("driver")
            agent = children.procs["agent"]
            assert agent.wait(120) == 0, children.log_tail("agent")
            summary = json.loads((tmp_path / "agents" / "agent_r0.json").read_text())
            published = int(children.log_tail("driver", 1).split("published ")[1].split()[0])
            assert summary["scans"] == published == 120  # 3 s at 40 Hz, none lost
            assert summary["acked"] == summary["registrations"] > 0
            wait_for(lambda: watch.stats.registered.get("r0") == summary["registrations"], 10,
                     "the center's count")
            assert watch.stats.rejected == {}  # the forgeries never reached the center
    finally:
        children.stop_all()
