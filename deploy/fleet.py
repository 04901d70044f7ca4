"""The fleet runner: one center and one agent per robot as OS processes on loopback, the
orchestration shared by `mrmap demo`, `mrmap replay` and the benchmarks.

Order: write nothing itself but the center's TOML (`write_center_toml`); start the center,
wait for its liveliness token (N agents starting at once on a small machine would starve its
start-up), start the agents, poll them (a child that fails ends the run with its log's
tail), stop the center when every agent is done (SIGTERM: it drains its queue and saves the
final map and tile snapshot), then load the snapshot and the agents' summaries. Children run
in their own process groups and are stopped on any exit (`supervised`).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .agent_starts import AgentStarts
from .distributed import (
    CENTER_START_TIMEOUT_S,
    FAST_TILE_RATE_HZ,
    ChildProcesses,
    DemoError,
    FleetWatch,
    center_argv,
    check_children,
    cli_argv,
    free_port,
    member_conf,
    stop_center,
    supervised,
    wait_for,
)

POLL_PERIOD_S = 0.1
# center/stats period of a fleet run's center: the progress lines' registered count (the
# first registration shown) within this of the center's (its own default: 0.5 s)
FLEET_STATS_PERIOD_S = 0.25
# [s] a fleet run's center: its shutdown budget (center/shutdown.py). The run's result is
# the map and trajectories after the end-of-run search, so this is as long as the runner's
# wait for the center's exit allows (CENTER_STOP_TIMEOUT_S, 60 s) less the final save; a
# user's center (no supervisor this patient) keeps the default
FLEET_SHUTDOWN_BUDGET_S = 45.0


def write_center_toml(out: Path, initial_poses: dict, mapping_config, *, fast: bool,
                      save_period_s: float, loop_closure: bool = True) -> Path:
    """<out>/center.toml: the roster with the robots' known initial poses, the map's grid
    and RegisterScan config, and the tile rate limits (the center's own in a paced run; none
    in fast mode: every tile of a registration then precedes its ack, so an agent waiting
    for acks matches against a map as current as the serial one)."""
    from mrmap.center.config import CenterConfig, RobotEntry

    rates = {"tile_max_rate_hz": FAST_TILE_RATE_HZ,
             "coarse_tile_max_rate_hz": FAST_TILE_RATE_HZ} if fast else {}
    config = CenterConfig(
        robots=tuple(RobotEntry(rid, None if pose is None else tuple(float(v) for v in pose))
                     for rid, pose in initial_poses.items()),  # None: an unknown start
        out_dir=out / "center", save_period_s=save_period_s,
        stats_period_s=FLEET_STATS_PERIOD_S, grid=mapping_config.grid,
        register=mapping_config.register,
        loop_closure=loop_closure, shutdown_budget_s=FLEET_SHUTDOWN_BUDGET_S, **rates)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "center.toml"
    path.write_text(config.to_toml())
    return path


@dataclass
class FleetRun:
    """What a finished fleet run left: the center's final map, every agent's summary
    (agent_<id>.json), the last center/stats seen, and wall times [s] (agents_s: from the
    agents' start to the last one's exit; wall_s: the whole run)."""

    store: object  # mapping.grid.TileStore
    summaries: dict[str, dict]
    final_stats: object | None  # protocol.messages.Stats
    agents_s: float
    wall_s: float
    out: Path

    def center_stats_file(self) -> dict:
        from mrmap.center.server import STATS_NAME

        return json.loads((self.out / "center" / STATS_NAME).read_text())


def run_fleet(out: Path, center_toml: Path, agent_argvs: dict[str, Callable[[int], list[str]]],
              budget_s: float, on_poll: Callable[..., None] | None = None,
              count_poses: bool = False, viewer=None, port: int | None = None,
              secure: Path | None = None, router: bool | Sequence[str] = False,
              agents_with_center: bool = False,
              before_agents: Callable[[Callable[[], bool]], None] | None = None,
              lead_agent_first: bool = False) -> FleetRun:
    """Run the center (`center_toml`) and one agent per robot id (`agent_argvs[rid](port)`
    is its command line, connecting to the run's port) until every agent has exited; agents
    still running after budget_s [s] are a DemoError. on_poll(watch, poses, elapsed_s) is
    called every POLL_PERIOD_S (progress lines); poses is a PoseCounter with count_poses,
    else None (a subscriber to every pose costs the runner a share of a core with 12
    robots). viewer: a deploy.viewer.child.ViewRequest (--view / --record), started as one
    more child once the center is up. port: the center's (None: a free one; a benchmark
    passes its own to watch the fleet). secure: a fleet directory (`mrmap certs`): a secure
    router on the port, the center and the agents its TLS clients, the runner's own watch a
    viewer. router: the same router topology over plain tcp (what `--secure` is compared
    with); a command line: that router instead (a benchmark's variant, see
    secure_demo.start_fleet_router). agents_with_center: start the agents right after the
    center, not once its token is seen (each agent waits for it itself; not with a viewer,
    which starts in between).
    before_agents(center_running): run once the center is started, before the agents start
    (the demo compiles the agents' kernels there while the center compiles its own;
    center_running() says whether the center's process is still there).
    lead_agent_first: the first robot's agent starts before the others (deploy.agent_starts).
    Logs: <out>/logs/<name>.log."""
    import zenoh

    from mrmap.protocol.startup_marks import mark

    port = port or free_port()
    children = ChildProcesses(out / "logs")
    wall0 = time.monotonic()
    with supervised(children):
        watch_conf, center_secure, agent_secure = member_conf(port), (), ()
        center_cmd = center_argv(center_toml, port)
        if secure is not None or router:
            from .secure_demo import start_fleet_router

            watch_conf, center_secure, agent_secure = start_fleet_router(
                children, secure, port, None if isinstance(router, bool) else router)
            # the router holds the port: the center, its client, listens on none of it
            center_cmd = cli_argv("center", "--config", str(center_toml),
                                  "--listen", "tcp/127.0.0.1:0")
        # the children first, this process's own session after: opening it takes ~0.5 s
        # while nothing listens on the port yet, and the children need nothing of it
        children.start("center", [*center_cmd, *center_secure])
        mark("center_started")
        if before_agents is not None:
            before_agents(lambda: children.procs["center"].poll() is None)
        agents = AgentStarts(children, agent_argvs, port, agent_secure, lead_agent_first)
        if agents_with_center and viewer is None:  # the agents wait for its token
            agents.start_first()
            mark("agents_started")
        with zenoh.open(zenoh.Config.from_json5(watch_conf)) as session:
            mark("session_open")
            watch = FleetWatch(session)  # history: the center's token even if already up
            poses = PoseCounter(session) if count_poses else None

            def center_up() -> bool:  # progress lines while it starts, too
                agents.poll(watch)
                if on_poll is not None:
                    on_poll(watch, poses, time.monotonic() - wall0)
                return watch.center_alive

            wait_for(center_up, CENTER_START_TIMEOUT_S, "the center", children)
            mark("center_token")
            if viewer is not None:  # --view / --record: one more client of the center
                from .viewer.child import start_viewer

                start_viewer(children, port, viewer)
            if not agents.started:
                agents.start_first()
                mark("agents_started")
            agent_names = agents.names  # grows when the others start
            t_agents = time.monotonic()
            deadline = t_agents + budget_s
            while not agents.all_started or \
                    any(children.procs[n].poll() is None for n in agent_names):
                agents.poll(watch)
                check_children(children, allow_exit=agent_names)
                if time.monotonic() > deadline:
                    raise DemoError(f"agents still running after {budget_s:.0f} s")
                if on_poll is not None:
                    on_poll(watch, poses, time.monotonic() - wall0)
                time.sleep(POLL_PERIOD_S)
            agents_s = time.monotonic() - t_agents
            check_children(children, allow_exit=agent_names)
            final_stats = watch.stats
            if on_poll is not None:
                on_poll(watch, poses, None)  # the last call: elapsed None
            stop_center(children)
    wall_s = time.monotonic() - wall0
    from mrmap.center.mapfiles import SNAPSHOT_NAME, load_snapshot  # numba: after the run

    store = load_snapshot(out / "center" / SNAPSHOT_NAME)
    summaries = load_agent_summaries(out / "agents", list(agent_argvs))
    return FleetRun(store, summaries, final_stats, agents_s, wall_s, out)


def load_agent_summaries(agents_dir: Path, robot_ids) -> dict[str, dict]:
    """agent_<id>.json of every robot; DemoError naming the first one missing."""
    out = {}
    for rid in robot_ids:
        path = agents_dir / f"agent_{rid}.json"
        if not path.exists():
            raise DemoError(f"agent {rid} wrote no summary ({path})")
        out[rid] = json.loads(path.read_text())
    return out


def trajectories_of(summaries: dict[str, dict]) -> tuple[dict, dict]:
    """(trajectories, truths): per robot (stamps [s], poses N x 3 [m, m, rad]); truths only
    for the robots whose summary has ground truth."""
    trajectories, truths = {}, {}
    for rid, s in summaries.items():
        trajectories[rid] = (np.asarray(s["stamps"], dtype=np.float64),
                             np.asarray(s["poses"], dtype=np.float64).reshape(-1, 3))
        if s["truth"]:
            truths[rid] = (np.asarray(s["truth_stamps"], dtype=np.float64),
                           np.asarray(s["truth"], dtype=np.float64).reshape(-1, 3))
    return trajectories, truths


def counters_of(summary: dict) -> dict:
    """A robot's counters for the report: captured, optimized, registered (acknowledged),
    registrations_sent, resent, dropped."""
    return {"captured": summary.get("captured", summary["scans"]),
            "optimized": summary["optimized"], "registered": summary["acked"],
            "registrations_sent": summary["registrations"], "resent": summary["resent"],
            "dropped": summary.get("dropped", 0)}


class PoseCounter:
    """Counts robot/<id>/pose samples (one per tracked scan): a replay's progress."""

    def __init__(self, session, fleet: str = "default"):
        from mrmap.protocol import keys

        self._lock = threading.Lock()
        self.count = 0
        self._sub = session.declare_subscriber(
            keys.robots_wildcard_key(fleet, keys.KeyKind.POSE), self._on_pose)

    def _on_pose(self, _sample) -> None:
        with self._lock:
            self.count += 1
