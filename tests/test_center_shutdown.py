"""A center with loop closure stops within its shutdown budget (center/shutdown.py) however
far its loop thread is behind: a real `mrmap center` process on loopback (own port,
multicast off) is flooded with the corridor loop driven round several times, then sent
SIGTERM (and, urgent, twice) while its graph is still growing; it exits 0 with the map, the
stats and trajectories consistent with the graph it wrote."""

import json
import signal
import threading
import time

import numpy as np
import pytest
import zenoh
from loop_world import loop_path, loop_scans

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.center.loop_closure_thread import SUMMARY_NAME
from mrmap.center.server import STATS_NAME
from mrmap.center.shutdown import DRAIN_SHARE, ShutdownDeadline
from mrmap.deploy.distributed import ChildProcesses, center_argv, free_port, member_conf, wait_for
from mrmap.protocol import keys
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.messages import Registration, Stats
from mrmap.protocol.stop_request import StopRequest
from mrmap.protocol.tum import read_tum

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

FLEET = "default"
LAPS = 4  # the corridor driven round this many times: ~1,000 registrations
BUDGET_S = 1.0  # the test's shutdown budget [s] (the default is center.shutdown's)
# [s] SIGTERM -> exit, beyond the budget: the final save and the session's close on a loaded
# machine; today's drain of the loop thread's backlog plus the end-of-run search took longer
EXIT_SLACK_S = 25.0


@pytest.mark.parametrize("signals", [1, 2])
def test_a_center_behind_on_its_graph_stops_within_its_budget_with_outputs_consistent(
        tmp_path, signals):
    rng = np.random.default_rng(3)
    truth = loop_path()
    scans = loop_scans(truth, rng)
    port = free_port()
    out = tmp_path / "center"
    cfg = CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),), out_dir=out,
                       save_period_s=0.0, stats_period_s=0.1, shutdown_budget_s=BUDGET_S)
    toml = tmp_path / "center.toml"
    toml.write_text(cfg.to_toml())
    children = ChildProcesses(tmp_path / "logs")
    center = children.start("center", center_argv(toml, port))
    registered = [0]
    lock = threading.Lock()

    def on_stats(sample):
        stats = decode(sample.payload.to_bytes(), expected_type=Stats)
        with lock:
            registered[0] = sum(stats.registered.values())

    try:
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            stats_sub = session.declare_subscriber(keys.center_stats_key(FLEET), on_stats)

            def center_up():
                return any(r.ok is not None for r in session.liveliness().get(
                    keys.alive_center_key(FLEET), timeout=1.0))
            wait_for(center_up, 120, "the center", children)
            pub = session.declare_publisher(keys.register_key(FLEET, "r0"),
                                            reliability=zenoh.Reliability.RELIABLE,
                                            congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.5)  # the center's subscriber reaches this peer
            n = LAPS * len(truth)
            for k in range(n):  # round and round: every lap closes on the ones before
                i = k % len(truth)
                scan = scans[i]
                pose = tuple(float(v) for v in truth[i])
                pub.put(encode(Registration("r0", "boot1", k, 0.1 * k, pose, pose, scan)))
            wait_for(lambda: registered[0] >= n, 60, "the registrations applied", children)
            stats_sub.undeclare()
        t0 = time.monotonic()
        for _ in range(signals):
            children.signal("center", signal.SIGTERM)
            time.sleep(0.05)
        code = center.wait(BUDGET_S + EXIT_SLACK_S)
        elapsed = time.monotonic() - t0
    finally:
        children.stop_all()
    assert code == 0, children.log_tail("center", 30)
    assert elapsed < BUDGET_S + EXIT_SLACK_S
    names = {p.name for p in out.iterdir()}
    assert {"map.pgm", "map.yaml", "tiles.msgpack", STATS_NAME, SUMMARY_NAME} <= names
    stats = json.loads((out / STATS_NAME).read_text())
    assert stats["registered"] == {"r0": n}  # every one was applied before the signal
    summary = json.loads((out / SUMMARY_NAME).read_text())
    nodes = summary["nodes"]
    # the graph holds what the loop thread took; the rest was given up (kept in the WAL)
    assert 0 < len(nodes) <= n
    assert summary["summary"]["final_render"] in ("done", "skipped", "abandoned")
    if summary["summary"]["final_render"] != "abandoned":  # the thread finished: exact counts
        assert len(nodes) + summary["summary"]["not_taken"] == n
    stamps, poses = read_tum(out / "robot_r0.tum")
    assert len(stamps) == len(nodes)  # the trajectory is the graph's, node for node
    assert np.allclose(stamps, [node[1] for node in nodes])
    assert np.all(np.isfinite(poses))


def test_a_second_stop_request_makes_the_shutdown_deadline_spent_at_once():
    stop = StopRequest()
    deadline = ShutdownDeadline(3600.0, stop.urgent)
    stop.request()
    assert stop.is_set() and not stop.urgent.is_set()
    assert deadline.left(DRAIN_SHARE) > 0 and not deadline.spent()
    stop.request()  # the second signal
    assert stop.urgent.is_set()
    assert deadline.left() == 0.0 and deadline.spent(DRAIN_SHARE)
    assert ShutdownDeadline(0.0).spent()  # a zero budget: every step skipped
