"""`mrmap demo` (distributed): the center and one agent per robot as separate OS processes.

The demo writes the center's TOML (roster with the known initial poses) into the output
folder, starts `mrmap center`, waits for its liveliness token, starts N `mrmap agent`s (each
its own sim2d simulation, by default of the whole fleet so that its scans are exactly the
serial pipeline's, other robots' bodies included; each also waits for the center before its
map query), shows progress (robots alive, scans registered, queue depth from center/stats)
on stderr, and when every agent is done stops the center (SIGTERM: it drains its queue and
saves the final map and tile snapshot). Then it writes the serial demo's files
(map.pgm/yaml/png, robot_<id>.tum/.truth.tum, report.json) plus `latency_ms` p50/p99:
capture of a scan -> registered by the center -> its tiles and ack back at the agent.

Children run in their own process groups with a parent-death signal; they are stopped (by
pid, TERM then KILL) on exit, on an error in any of them, and on Ctrl-C / SIGTERM.
Logs of every child: <out>/logs/<name>.log.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mrmap.protocol.errors import MrmapError
from mrmap.protocol.parent_death import die_with_parent

from .demo_options import DemoOptions

PROGRESS_PERIOD_S = 1.0
CENTER_START_TIMEOUT_S = 180.0
CENTER_STOP_TIMEOUT_S = 60.0
# fast mode: no tile rate limit, so every tile of a registration precedes its ack and the
# agent (which then waits for each ack) matches against a map as current as the serial one
FAST_TILE_RATE_HZ = 0.0


class DemoError(MrmapError):
    """A child process failed or did not come up in time; the text names it and its log."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout_s: float, children: ChildProcesses | None = None) -> None:
    """Until something accepts TCP connections on 127.0.0.1:port (e.g. a router is up:
    Zenoh clients give up at once when their router is not there yet)."""
    def accepting() -> bool:
        with socket.socket() as s:
            s.settimeout(0.5)
            return s.connect_ex(("127.0.0.1", port)) == 0
    wait_for(accepting, timeout_s, f"a listener on port {port}", children, period_s=0.1)


class ChildProcesses:
    """The processes this run started: each in its own process group, its output to a log.
    Only these pids are ever signalled, and only while unreaped."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str], env: dict | None = None) -> subprocess.Popen:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the proc
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=die_with_parent, env={**os.environ, **(env or {})},
                                cwd=str(Path(__file__).resolve().parents[1]))
        log.close()
        self.procs[name] = proc
        return proc

    def log_tail(self, name: str, lines: int = 15) -> str:
        try:
            text = (self.log_dir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def signal(self, name: str, signum: int) -> None:
        proc = self.procs[name]
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signum)
            except ProcessLookupError:
                pass

    def stop(self, name: str, timeout_s: float) -> int | None:
        """TERM, wait up to timeout_s, then KILL; returns the exit code."""
        proc = self.procs[name]
        self.signal(name, signal.SIGTERM)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.signal(name, signal.SIGKILL)
            return proc.wait(10)

    def stop_all(self, timeout_s: float = 10.0) -> None:
        for name in list(self.procs):
            self.signal(name, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for name, proc in self.procs.items():
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.signal(name, signal.SIGKILL)
                proc.wait(10)


# how often a loopback member retries its connect to the center while the center starts
# (Zenoh's endpoint #config): its default backoff, 1 s doubling to 4 s, saw the center up
# to 4 s late; a refused loopback connect costs microseconds
LOOPBACK_CONNECT_RETRY = ("#retry_period_init_ms=50;retry_period_max_ms=200;"
                          "retry_period_increase_factor=1.5")


def center_endpoint(port: int) -> str:
    """The endpoint a loopback member connects to the center's port through."""
    return f"tcp/127.0.0.1:{port}{LOOPBACK_CONNECT_RETRY}"


def cli_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "mrmap.deploy.cli", *args]


def center_argv(config_path: Path, port: int) -> list[str]:
    return cli_argv("center", "--config", str(config_path), "--listen",
                    f"tcp/127.0.0.1:{port}")


def agent_argv(opts: DemoOptions, robot_id: str, port: int, out_dir: Path,
               duration: float | None = None, extra: tuple[str, ...] = ()) -> list[str]:
    argv = cli_argv("agent", "--robot", robot_id, "--world", opts.world,
                    "--fleet-size", str(opts.robots), "--seed", str(opts.seed),
                    "--duration", str(opts.duration if duration is None else duration),
                    "--matcher", opts.matcher.value, "--out", str(out_dir),
                    "--connect", center_endpoint(port), "--listen", "tcp/127.0.0.1:0", *extra)
    if not opts.use_odometry:
        argv.append("--no-odom")
    if opts.fast:
        argv.append("--fast")
    return argv


def member_conf(port: int) -> str:
    from mrmap.protocol.endpoints import zenoh_config_json

    return zenoh_config_json("peer", connect=[center_endpoint(port)],
                             listen=["tcp/127.0.0.1:0"])


class FleetWatch:
    """The demo's own view over Zenoh: robots alive (liveliness) and the latest center/stats.
    Callbacks only decode and store."""

    def __init__(self, session, fleet: str = "default"):
        import zenoh

        from mrmap.protocol import keys
        from mrmap.protocol.codec import decode
        from mrmap.protocol.errors import DecodeError
        from mrmap.protocol.messages import Stats

        self._lock = threading.Lock()
        self.alive: set[str] = set()
        self.center_alive = False
        self.stats: Stats | None = None

        def on_token(sample):
            try:
                parsed = keys.parse_key(str(sample.key_expr))
            except Exception:  # noqa: BLE001 - foreign keys are ignored
                return
            up = sample.kind == zenoh.SampleKind.PUT
            with self._lock:
                if parsed.kind is keys.KeyKind.ALIVE_CENTER:
                    self.center_alive = up
                elif "robot_id" in parsed.fields:
                    (self.alive.add if up else self.alive.discard)(parsed.fields["robot_id"])

        def on_stats(sample):
            try:
                stats = decode(sample.payload.to_bytes(), expected_type=Stats)
            except DecodeError:
                return
            with self._lock:
                self.stats = stats

        self._subs = [
            session.liveliness().declare_subscriber(keys.alive_wildcard_key(fleet), on_token,
                                                    history=True),
            session.declare_subscriber(keys.center_stats_key(fleet), on_stats)]

    def registered(self) -> int:
        """Registrations the center has applied, by its latest stats (0 before any)."""
        with self._lock:
            return sum(self.stats.registered.values()) if self.stats is not None else 0

    def line(self, n_robots: int, elapsed: float) -> str:
        with self._lock:
            s = self.stats
            alive = len(self.alive)
        if s is None:
            return f"[demo] {elapsed:5.0f} s  robots alive {alive}/{n_robots}  (no stats yet)"
        regs = " ".join(f"{r}:{n}" for r, n in sorted(s.registered.items()))
        rej = sum(s.rejected.values())
        return (f"[demo] {elapsed:5.0f} s  robots alive {alive}/{n_robots}  registered "
                f"{sum(s.registered.values())} ({regs})  queue {s.queue_depth}  "
                f"rejected {rej}  center latency p99 {s.latency_p99_ms:.1f} ms")


def wait_for(predicate, timeout_s: float, what: str, children: ChildProcesses | None = None,
             period_s: float = 0.05) -> None:
    """Poll predicate until true; DemoError after timeout_s, when a child failed, or when
    the center exited."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if children is not None:
            check_children(children, allow_exit=set(children.procs) - {"center"})
        if time.monotonic() > deadline:
            raise DemoError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(period_s)


def check_children(children: ChildProcesses, allow_exit) -> None:
    """DemoError if a child exited with an error, or exited at all unless in allow_exit."""
    for name, proc in children.procs.items():
        code = proc.poll()
        if code is None or (code == 0 and name in allow_exit):
            continue
        raise DemoError(f"{name} exited with code {code}; its log "
                        f"({children.log_dir / (name + '.log')}) ends:\n"
                        f"{children.log_tail(name)}")


FLEET_BODIES_MAX_ROBOTS = 3  # beyond, each agent simulating every body costs > 2 cores in all
# up to this many agents start beside the center (each waits for its token itself): the
# center's start-up is then not in series with theirs; more would starve the center's start
AGENTS_WITH_CENTER_MAX_ROBOTS = 3


def run_distributed_demo(opts: DemoOptions, agent_extra: tuple[str, ...] = (),
                         fleet_bodies: bool | None = None,
                         start_at: Sequence[float] | None = None,
                         port: int | None = None,
                         router: bool | Sequence[str] = False,
                         lead_agent_first: bool | None = None) -> dict:
    """Run the center and opts.robots agents as processes; write the demo's files into
    opts.out; return the report (as written to report.json). agent_extra: more `mrmap agent`
    arguments (benchmarks: e.g. --drop-late). fleet_bodies: every agent simulates the whole
    fleet and keeps its own robot's frames, so the scans (other robots' bodies included) are
    exactly the serial pipeline's; False: each agent simulates its own body only; None: the
    former up to FLEET_BODIES_MAX_ROBOTS robots (18 % of a core per agent at 12 robots), else
    the latter. start_at: per robot, the wall-clock instant [s, Unix time] its sensor starts
    (`mrmap agent --start-at`); None: each when it is ready. port: the center's loopback
    port (None: a free one; a benchmark passes its own to watch the fleet). router: a plain
    tcp router between them as `--secure` has (bench.latency --secure compares the two), or
    a router's command line (a benchmark's router variant, deploy/fleet.py run_fleet).
    lead_agent_first: the first robot's agent before the others (deploy/agent_starts.py);
    None: up to AGENTS_WITH_CENTER_MAX_ROBOTS robots, as the demo starts."""
    # numba-free up to the children's start (they import it themselves meanwhile)
    from mrmap.sim2d.world import load_world

    from .demo_config import mapping_config
    from .fleet import counters_of, run_fleet, trajectories_of, write_center_toml
    from .kernels import kernels_cached, mark_cached, prepare_kernels

    if fleet_bodies is None:
        fleet_bodies = opts.robots <= FLEET_BODIES_MAX_ROBOTS
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    config = mapping_config(opts)
    world = load_world(opts.world)
    robots = world.default_robots(opts.robots, seed=opts.seed)
    from .unknown_start import agent_flags, center_roster

    center_toml = write_center_toml(out, center_roster({r.robot_id: r.start_pose for r in robots},
                                                       opts.unknown_start), config,
                                    fast=opts.fast, save_period_s=10.0,
                                    loop_closure=opts.loop_closure is not False)
    agents_dir = out / "agents"

    def argv_of(k: int, rid: str):
        extra = (*agent_extra, "--fleet-bodies") if fleet_bodies else agent_extra
        extra = (*extra, *agent_flags(rid, opts.unknown_start))
        if start_at is not None:
            extra = (*extra, "--start-at", f"{start_at[k]:.4f}")
        return lambda port: agent_argv(opts, rid, port, agents_dir, extra=extra)

    next_line = [0.0]
    shown_registered = [False]

    def progress(watch, _poses, elapsed) -> None:
        if not opts.progress or elapsed is None:
            return
        # the first registration is shown when its stats come, not at the next period
        first = not shown_registered[0] and watch.registered() > 0
        if first or time.monotonic() >= next_line[0]:
            shown_registered[0] = shown_registered[0] or first
            print(watch.line(len(robots), elapsed), file=sys.stderr, flush=True)
            next_line[0] = time.monotonic() + PROGRESS_PERIOD_S

    # each kernel compiled once: the center's by the center (started first), the agents' here
    # meanwhile, then loaded from numba's cache by every agent; when the cache is known
    # complete the agents start beside the center at once
    cached = kernels_cached(opts, config)

    def compile_agent_kernels(center_running) -> None:
        prepare_kernels(opts, config, (lambda line: print(line, file=sys.stderr, flush=True))
                        if opts.progress else (lambda _line: None), fleet_bodies, center=False,
                        sim_helper=True, center_running=center_running)
    budget = (opts.duration * (1.0 if not opts.fast else 3.0)) + 300.0
    run = run_fleet(out, center_toml,
                    {r.robot_id: argv_of(k, r.robot_id) for k, r in enumerate(robots)},
                    budget, on_poll=progress, viewer=opts.viewer, port=port,
                    secure=opts.secure, router=router,
                    agents_with_center=opts.robots <= AGENTS_WITH_CENTER_MAX_ROBOTS,
                    before_agents=None if cached else compile_agent_kernels,
                    lead_agent_first=opts.robots <= AGENTS_WITH_CENTER_MAX_ROBOTS
                    if lead_agent_first is None else lead_agent_first)
    from . import outputs
    from .serial import truth_on_lattice

    store = run.store
    trajectories, truths = trajectories_of(run.summaries)
    from .loop_outputs import loop_closure_outputs

    loops = loop_closure_outputs(out, trajectories, truths, run.summaries, "mrmap demo")
    if loops is not None:
        trajectories = loops.pop("trajectories")
    joining = None
    if opts.unknown_start:
        from .unknown_start import distributed_joining, placed_trajectories

        joining = distributed_joining(out / "center", run.summaries, truths)
        if loops is None:
            trajectories = placed_trajectories(trajectories, run.summaries, joining)
    counters = {rid: counters_of(s) for rid, s in run.summaries.items()}
    latencies = [v for s in run.summaries.values() for v in s["latency_samples_ms"]]
    outputs.write_map(out, store, trajectories, truths)
    for rid, (stamps, poses) in trajectories.items():
        ts, tp = truths.get(rid, (None, None))
        outputs.write_trajectories(out, rid, stamps, poses, tp, ts)
    truth_grid, truth_origin = truth_on_lattice(world, store.geometry.resolution)
    report = outputs.evaluate_run(store, truth_grid, truth_origin, trajectories, truths,
                                  counters, config)
    lat = np.asarray(latencies, dtype=np.float64)
    report.update({
        "mode": "distributed",
        "options": opts.as_dict(),
        "sim_time_s": max((float(t[0][-1]) for t in trajectories.values() if len(t[0])),
                          default=0.0),
        "wall_time_s": run.wall_s,
        "latency_ms": {"p50": float(np.percentile(lat, 50)) if lat.size else None,
                       "p99": float(np.percentile(lat, 99)) if lat.size else None,
                       "samples": int(lat.size),
                       "what": "scan captured -> registered by the center -> tiles and ack "
                               "back at its agent"},
        "center": run.center_stats_file(),
        "loop_closure": loops if loops is not None else {"enabled": False},
    })
    if joining is not None:
        report["joining"] = joining
    outputs.write_report(out, report)
    mark_cached(opts, config)  # every process of the run, this one too, saved what it compiled
    return report


def _raise_interrupt(signum, _frame):
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def supervised(children: ChildProcesses):
    """While inside: SIGTERM interrupts like Ctrl-C (main thread only); on leaving, however
    that happens, every child is stopped and the previous SIGTERM handler restored."""
    in_main = threading.current_thread() is threading.main_thread()
    previous_term = signal.getsignal(signal.SIGTERM)
    if in_main:
        signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield children
    finally:
        children.stop_all()
        if in_main:
            signal.signal(signal.SIGTERM, previous_term)


def stop_center(children: ChildProcesses) -> None:
    """Stop the center (it saves the final map on SIGTERM); DemoError if it did not exit 0."""
    code = children.stop("center", CENTER_STOP_TIMEOUT_S)
    if code != 0:
        raise DemoError(f"center exited with code {code}:\n{children.log_tail('center')}")

