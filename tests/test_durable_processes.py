"""Exactly once across kills (issue 6 §1-3), real processes over loopback (own ports): the
center killed -9 mid-run and restarted rebuilds its map and ledger and every registration the
agents created is applied exactly once; an agent killed -9 and restarted resends its previous
boot's unacknowledged registrations (from its outbox file)."""

import contextlib
import json
import signal
import time
from types import SimpleNamespace

import pytest
import zenoh

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.distributed import ChildProcesses, agent_argv, center_argv, free_port, member_conf
from mrmap.deploy.distributed import wait_for as _wait_for
from mrmap.deploy.netns.ledger import account_run, find_files, read_rows
from mrmap.protocol import keys
from mrmap.protocol.codec import decode
from mrmap.protocol.messages import Stats
from mrmap.protocol.tum import read_tum

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

FLEET = "default"


def wait_for(predicate, timeout_s, what, children=None):
    _wait_for(predicate, timeout_s, what, children)


def _center(tmp_path, robots, save_period_s):
    cfg = CenterConfig(robots=tuple(RobotEntry(r, (0.0, 0.0, 0.0)) for r in robots),
                       out_dir=tmp_path / "center", save_period_s=save_period_s,
                       stats_period_s=0.1, tile_max_rate_hz=0.0,
                       coarse_tile_max_rate_hz=0.0)
    (tmp_path / "center.toml").write_text(cfg.to_toml())
    return tmp_path / "center.toml"


class _Stats:
    def __init__(self, session):
        self.last: Stats | None = None

        def on_stats(sample):
            self.last = decode(sample.payload.to_bytes(), expected_type=Stats)
        self.sub = session.declare_subscriber(keys.center_stats_key(FLEET), on_stats)

    def registered(self, rid) -> int:
        return self.last.registered.get(rid, 0) if self.last else 0


@contextlib.contextmanager
def _center_running(tmp_path, robots, save_period_s):
    """A center on a port of its own, up (its stats seen) on a watching session; yields
    (port, toml, children, session, stats); every child is stopped on leaving."""
    port = free_port()
    toml = _center(tmp_path, robots, save_period_s=save_period_s)
    children = ChildProcesses(tmp_path / "logs")
    try:
        children.start("center", [*center_argv(toml, port), "--ledger"])
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            stats = _Stats(session)
            wait_for(lambda: stats.last is not None, 60, "the center's stats", children)
            yield SimpleNamespace(port=port, toml=toml, children=children, session=session,
                                  stats=stats)
    finally:
        children.signal("center", signal.SIGCONT)  # a frozen center can then be stopped
        children.stop_all()


def _tiles(session) -> int:
    return sum(1 for r in session.get(keys.map_query_key(FLEET), timeout=5)
               if r.ok is not None and "/map/tile/" in str(r.ok.key_expr))


def _applied_lines(center_out) -> int:
    return len((center_out / "registrations_applied.jsonl").read_text().splitlines())


def test_center_killed_and_restarted_applies_everything_exactly_once(tmp_path):
    robots = ("r0", "r1")
    opts = DemoOptions(robots=3)
    out = tmp_path / "agents"
    with _center_running(tmp_path, robots, 1.0) as run:
        port, toml, children, session, stats = (run.port, run.toml, run.children,
                                                run.session, run.stats)
        for rid in robots:  # paced: they keep creating registrations while it is down
            children.start(f"agent_{rid}", agent_argv(opts, rid, port, out, duration=14.0,
                                                      extra=("--ledger",)))
        wait_for(lambda: all(stats.registered(r) >= 8 for r in robots), 90,
                 "both robots registering", children)
        # a periodic checkpoint after these registrations: recovery = snapshot + tail
        checkpoint = tmp_path / "center" / "wal" / "CHECKPOINT"
        registered_at = time.time()
        wait_for(lambda: checkpoint.exists() and checkpoint.stat().st_mtime > registered_at,
                 20, "a checkpoint after the first registrations")
        tiles_before = _tiles(session)
        children.signal("center", signal.SIGKILL)
        assert children.procs["center"].wait(10) == -signal.SIGKILL
        applied_at_kill = _applied_lines(tmp_path / "center")
        created = [out / f"registrations_created_{rid}.jsonl" for rid in robots]
        created_at_kill = len(read_rows(created))
        wait_for(lambda: len(read_rows(created)) >= created_at_kill + 4, 30,
                 "registrations created while the center is down")
        stats.last = None
        children.start("center", [*center_argv(toml, port), "--ledger"])
        wait_for(lambda: stats.last is not None, 60, "the restarted center", children)
        # the map is back before anything new is registered into it
        assert _tiles(session) >= tiles_before > 0
        for rid in robots:
            assert children.procs[f"agent_{rid}"].wait(120) == 0, \
                children.log_tail(f"agent_{rid}")
        children.stop("center", 30)
        log = (tmp_path / "logs" / "center.log").read_text()
        assert "write-ahead log: checkpoint" in log  # the second run recovered
        assert "seq_gap" not in log  # it knew where every stream was
        acc = account_run(tmp_path)
        assert acc.created > 16
        assert (acc.lost, acc.duplicated, acc.unknown) == (0, 0, 0), acc
        assert acc.applied == acc.created
        assert _applied_lines(tmp_path / "center") > applied_at_kill  # it carried on
        held = 0
        for rid in robots:
            s = json.loads((out / f"agent_{rid}.json").read_text())
            assert s["acked"] == s["registrations"] > 0
            held += s["held_for_center"]
        assert held > 0  # created while it was down: held, then resent in order


def test_agent_killed_and_restarted_resends_its_previous_boots_pending(tmp_path):
    opts = DemoOptions(robots=3)
    out = tmp_path / "agent"
    with _center_running(tmp_path, ("r0",), 0.0) as run:
        port, children, stats = run.port, run.children, run.stats
        children.start("agent_r0", agent_argv(opts, "r0", port, out, duration=30.0,
                                                  extra=("--ledger",)))
        wait_for(lambda: stats.registered("r0") >= 3, 90, "r0 registering", children)
        # freeze the center: no more acks, so the agent's outbox fills; then kill the agent
        children.signal("center", signal.SIGSTOP)
        created = out / "registrations_created_r0.jsonl"
        n0 = len(read_rows([created]))
        wait_for(lambda: len(read_rows([created])) >= n0 + 4, 30, "unacked registrations")
        children.signal("agent_r0", signal.SIGKILL)
        assert children.procs["agent_r0"].wait(10) == -signal.SIGKILL
        killed_stamps, _ = read_tum(out / "robot_r0.tum")  # written as it went
        assert killed_stamps.size >= 20 and (killed_stamps[1:] > killed_stamps[:-1]).all()
        children.signal("center", signal.SIGCONT)
        first_boot = {r.key[1] for r in read_rows([created])}
        assert len(first_boot) == 1
        children.start("agent_r0", agent_argv(opts, "r0", port, out, duration=3.0,
                                                  extra=("--ledger",)))
        assert children.procs["agent_r0"].wait(120) == 0, children.log_tail("agent_r0")
        children.stop("center", 30)
        s = json.loads((out / "agent_r0.json").read_text())
        assert s["outbox"]["reloaded"] >= 1  # the first boot's pending, resent
        assert s["outbox"]["pending"] == 0 and s["outbox"]["dropped"] == 0
        assert s["resumed_from"] is not None  # the center answered robot/r0/last
        boots = {r.key[1] for r in read_rows([created])}
        assert len(boots) == 2 and first_boot < boots
        acc = account_run(tmp_path)
        assert (acc.lost, acc.duplicated, acc.unknown) == (0, 0, 0), acc
        assert find_files(tmp_path)[1]
