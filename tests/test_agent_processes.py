"""Agents as real processes against a real center (Zenoh on loopback, multicast off, own
ports): a late joiner has the whole current map before its first match; killing an agent
disturbs neither the other agents nor the center."""

import json
import signal
import threading

import pytest
import zenoh

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.distributed import (
    ChildProcesses,
    agent_argv,
    center_argv,
    free_port,
    member_conf,
    wait_for,
)
from mrmap.protocol import keys
from mrmap.protocol.codec import decode
from mrmap.protocol.messages import Stats, Tile

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

FLEET = "default"


FLEET_SIZE = 3  # the world's default fleet (its routes are precomputed: fast to start)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("fleet")
    port = free_port()
    cfg = CenterConfig(robots=tuple(RobotEntry(f"r{k}", (0.0, 0.0, 0.0))
                                    for k in range(FLEET_SIZE)),
                       out_dir=tmp_path / "center", save_period_s=0.0, stats_period_s=0.1,
                       tile_max_rate_hz=0.0,
                       coarse_tile_max_rate_hz=0.0)
    (tmp_path / "center.toml").write_text(cfg.to_toml())
    children = ChildProcesses(tmp_path / "logs")
    children.start("center", center_argv(tmp_path / "center.toml", port))
    try:
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            stats: list[Stats] = []
            lock = threading.Lock()

            def on_stats(sample):
                with lock:
                    stats.append(decode(sample.payload.to_bytes(), expected_type=Stats))
            sub = session.declare_subscriber(keys.center_stats_key(FLEET), on_stats)
            # from a cold numba cache the center compiles its kernels before it publishes
            wait_for(lambda: bool(stats), 300, "the center's stats", children)

            def latest() -> Stats:
                with lock:
                    return stats[-1]
            yield port, session, children, latest, tmp_path
            sub.undeclare()
    finally:
        children.stop_all()


def _map_summary(session) -> dict:
    tiles, versions = 0, 0
    for reply in session.get(keys.map_query_key(FLEET), timeout=5):
        if reply.ok is not None and "/map/tile/" in str(reply.ok.key_expr):
            t = decode(reply.ok.payload.to_bytes(), expected_type=Tile)
            tiles += 1
            versions += t.version
    return {"tiles": tiles, "version_sum": versions}


def _summary(out, rid) -> dict:
    return json.loads((out / f"agent_{rid}.json").read_text())


def test_late_joiner_has_the_whole_map_before_its_first_match(fleet):
    port, session, children, latest, tmp_path = fleet
    opts = DemoOptions(robots=FLEET_SIZE, fast=True)
    out = tmp_path / "agents"
    first = children.start("agent_r0", agent_argv(opts, "r0", port, out, duration=4.0))
    assert first.wait(120) == 0
    before = _map_summary(session)
    assert before["tiles"] > 10
    late = children.start("agent_r1", agent_argv(opts, "r1", port, out, duration=1.0))
    assert late.wait(120) == 0
    s = _summary(out, "r1")
    assert s["replica_at_first_match"] == before
    assert s["center_tiles_at_start"] == before["tiles"]
    assert s["acked"] == s["registrations"] > 0


def test_killing_an_agent_disturbs_neither_the_others_nor_the_center(fleet):
    port, session, children, latest, tmp_path = fleet
    opts = DemoOptions(robots=FLEET_SIZE, fast=True)
    out = tmp_path / "agents"
    before = latest()  # one center serves both tests: compare its counts with these
    for rid in ("r0", "r1", "r2"):
        children.start(f"agent_{rid}", agent_argv(opts, rid, port, out, duration=8.0))
    wait_for(lambda: latest().registered.get("r1", 0) >= before.registered.get("r1", 0) + 5,
             120, "r1 registering", children)
    children.signal("agent_r1", signal.SIGKILL)
    assert children.procs["agent_r1"].wait(10) == -signal.SIGKILL
    for rid in ("r0", "r2"):
        assert children.procs[f"agent_{rid}"].wait(180) == 0, children.log_tail(f"agent_{rid}")
    assert children.procs["center"].poll() is None
    for rid in ("r0", "r2"):
        s = _summary(out, rid)
        assert s["acked"] == s["registrations"] > 0
        n = before.registered.get(rid, 0) + s["registrations"]
        wait_for(lambda rid=rid, n=n: latest().registered.get(rid) == n, 10,
                 f"the center's count for {rid}")
    assert set(latest().rejected) <= {"duplicate"}  # at most deduplicated resends
    assert _map_summary(session)["tiles"] > 0  # still answering queries
