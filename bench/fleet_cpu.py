"""Where the CPU of a paced distributed fleet goes: `bench.scaling`'s distributed run (center
+ N agents, each simulating its own body, scans later than one period dropped) with every
thread of every process of the run sampled from /proc: CPU [% of one core] and the time it
waited runnable for a core (schedstat run delay [% of wall]), per process kind (agents,
center, this benchmark's own process) and per thread kind (the Python main thread, other
Python threads, Zenoh's runtime threads by name), over the sensing window only (from the
last lidar's start to the end of the run's sim time).

With --stages every agent runs through bench.agent_stages: its matching thread's CPU per
frame by stage (the sim body, tile installs, tracking, the view, publishing, ...).

Also per agent: dropped scans, when they fell (seconds into the run, the first 100), the
agent's work per scan (p50 / p99 ms), its hand-over lag and its full garbage collections;
and the tile traffic: the center's tile puts on the agents' keys per second of sim time
(finest, coarse) and the tiles an agent installed per second (what it took from its
channels and queries: every other sample it was sent went unread).

    python3 -m bench.fleet_cpu [--robots 12] [--duration 30] [--no-loop-closure]
                               [--agent-args '--usable-range 20'] [--stages]
                               [--center-save-period S] [--tile-rates FINEST,COARSE]

Prints a table on stderr and one JSON line last (`meets_target`: no scan dropped, the 12-robot
target of issues 12, 14 and 19). Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

if not __package__:  # run as `python bench/fleet_cpu.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import agent_stages  # noqa: E402
from bench.background_sampler import BackgroundSampler  # noqa: E402
from bench.scaling import (  # noqa: E402
    SCAN_PERIOD_S,
    MachineTime,
    _child_name,
    lidar_starts,
    start_at_for,
    warm_kernel_caches,
)

SAMPLE_PERIOD_S = 0.5
# a drop within this long [s] of an agent's first capture instant counts as the run's start
# (the first registrations, the first views' subscriptions and tiles, the first matches)
START_S = 3.0


@dataclass
class ThreadSample:
    """One thread's cumulative counters at one instant."""
    process: str  # the process's name (robot id, "center", "bench")
    kind: str  # the thread's kind (see thread_kind)
    cpu_s: float  # user + system CPU [s]
    wait_s: float  # time runnable but waiting for a core [s] (schedstat)
    runs: int  # times it was put on a core (schedstat)


@dataclass
class Snapshot:
    at: float  # Unix time [s]
    threads: dict[int, ThreadSample] = field(default_factory=dict)


def thread_kind(comm: str, is_main: bool) -> str:
    """A thread's kind from its name: 'main' (the Python main thread), 'python' (another
    thread Python started: they keep the process's name), else the name with its digits cut
    (Zenoh's runtime threads are named e.g. rx-0, tx-2, net-1, acc-0, app-0)."""
    if is_main:
        return "main"
    base = re.sub(r"[-_]?\d+$", "", comm)
    return "python" if base in ("python", "python3", "mrmap") else base


def _read_threads(pid: int, process: str, hz: int) -> dict[int, ThreadSample]:
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for name in tids:
        tid = int(name)
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            comm = stat[stat.index("(") + 1:stat.rindex(")")]
            fields = stat[stat.rindex(")") + 2:].split()
            cpu = (int(fields[11]) + int(fields[12])) / hz
            sched = Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()
            wait, runs = int(sched[1]) / 1e9, int(sched[2])
        except (OSError, ValueError, IndexError):
            continue
        out[tid] = ThreadSample(process, thread_kind(comm, tid == pid), cpu, wait, runs)
    return out


def _children_of(root: int) -> dict[int, list[str]]:
    """Every descendant of `root`: pid -> its command line."""
    parents: dict[int, int] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry.name}/stat").read_text()
            parents[int(entry.name)] = int(stat[stat.rindex(")") + 2:].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    out = {}
    for pid in parents:
        p, hops = parents.get(pid), 0
        while p is not None and p != root and hops < 8:
            p, hops = parents.get(p), hops + 1
        if p == root:
            try:
                out[pid] = Path(f"/proc/{pid}/cmdline").read_text().split("\0")
            except OSError:
                continue
    return out


class FleetThreads(BackgroundSampler):
    """Samples every thread of this process and its descendants every period_s [s] on a
    thread of its own, until `__exit__`."""

    def __init__(self, period_s: float = SAMPLE_PERIOD_S):
        self.snapshots: list[Snapshot] = []
        super().__init__(period_s)

    def _run(self, period_s: float) -> None:
        me = os.getpid()
        own_argv = Path(f"/proc/{me}/cmdline").read_text().split("\0")
        while not self._stop.is_set():
            snap = Snapshot(0.0, _read_threads(me, "bench", self._hz))
            for pid, argv in _children_of(me).items():
                # a child forked but not yet exec'd still has this process's command line
                name = "forking" if argv == own_argv else _child_name(argv)
                snap.threads.update(_read_threads(pid, name, self._hz))
            snap.at = time.time()  # read by now (a busy machine takes a while over /proc)
            self.snapshots.append(snap)
            self._stop.wait(period_s)

    def window(self, t0: float, t1: float) -> dict:
        """CPU and run-queue wait [% of one core / of the window's wall] of every thread seen
        in a snapshot inside [t0, t1] (Unix time), from the first one to the last one it is
        in, summed by (process, kind), and the mean wait per time on a core [ms] (how long a
        wake-up waited for a core). Why each thread's last snapshot, not the window's: an
        agent ends at the end of its sim time, and one whose threads were gone by the last
        snapshot (or whose /proc files could not be read in it) was left out of the agents'
        mean."""
        inside = [s for s in self.snapshots if t0 <= s.at <= t1]
        if len(inside) < 2:
            return {"wall_s": 0.0, "threads": {}}
        a, b = inside[0], inside[-1]
        wall = b.at - a.at
        last: dict[int, ThreadSample] = {}
        for snap in inside[1:]:
            last.update(snap.threads)
        rows: dict[tuple[str, str], list[float]] = {}
        for tid, end in last.items():
            # a thread started inside the window counts from zero (it ran only in it); one
            # named "forking" at the start is the same thread
            start = a.threads.get(tid, ThreadSample(end.process, end.kind, 0.0, 0.0, 0))
            row = rows.setdefault((end.process, end.kind), [0.0, 0.0, 0, 0])
            row[0] += end.cpu_s - start.cpu_s
            row[1] += end.wait_s - start.wait_s
            row[2] += 1
            row[3] += end.runs - start.runs
        return {"wall_s": round(wall, 2),
                "threads": {f"{p}/{k}": {"cpu_percent": round(100 * c / wall, 2),
                                         "wait_percent": round(100 * w / wall, 2),
                                         "count": n, "runs": r,
                                         "wait_ms_per_run": round(1e3 * w / r, 3) if r else 0.0}
                            for (p, k), (c, w, n, r) in sorted(rows.items())}}


def by_role(threads: dict) -> dict:
    """Sums of window()'s rows by role: agents (mean per agent and total), center, bench;
    and per thread kind within each role."""
    roles: dict[str, dict] = {}
    agents = {name.split("/")[0] for name in threads if re.fullmatch(r"r\d+", name.split("/")[0])}
    for name, row in threads.items():
        process, kind = name.split("/", 1)
        role = "agents" if process in agents else process
        r = roles.setdefault(role, {"cpu_percent": 0.0, "wait_percent": 0.0, "kinds": {}})
        r["cpu_percent"] += row["cpu_percent"]
        r["wait_percent"] += row["wait_percent"]
        k = r["kinds"].setdefault(kind, {"cpu_percent": 0.0, "wait_percent": 0.0,
                                         "wait_ms": 0.0, "runs": 0})
        k["cpu_percent"] += row["cpu_percent"]
        k["wait_percent"] += row["wait_percent"]
        k["wait_ms"] += row["wait_ms_per_run"] * row["runs"]
        k["runs"] += row["runs"]
    n = max(1, len(agents))
    for role, r in roles.items():
        div = n if role == "agents" else 1
        r["cpu_percent_each"] = round(r["cpu_percent"] / div, 2)
        r["wait_percent_each"] = round(r["wait_percent"] / div, 2)
        r["cpu_percent"] = round(r["cpu_percent"], 2)
        r["wait_percent"] = round(r["wait_percent"], 2)
        r["kinds"] = {k: {"cpu_percent_each": round(v["cpu_percent"] / div, 2),
                          "wait_percent_each": round(v["wait_percent"] / div, 2),
                          "wait_ms_per_run": round(v["wait_ms"] / v["runs"], 3)
                          if v["runs"] else 0.0}
                      for k, v in sorted(r["kinds"].items())}
    return roles


def agent_figures(agents_dir: Path, duration_s: float) -> dict:
    """Per agent, from its summary: dropped (scaled to 100 s), when the drops fell, work and
    lag per scan, full collections, tiles installed per second."""
    scale = 100.0 / duration_s
    out = {}
    for path in sorted(agents_dir.glob("agent_*.json")):
        s = json.loads(path.read_text())
        src = s.get("source", {})
        coll = s.get("collector", {})
        out[s["robot_id"]] = {
            "dropped_per_100s": round(s["dropped"] * scale, 1),
            "dropped_at_s": src.get("dropped_at_s", [])[:30],
            # of the first 100 drops (SensorTiming keeps their instants), those of the start
            "dropped_at_start": sum(t < START_S for t in src.get("dropped_at_s", [])),
            "first_work_cpu_ms": src.get("first_work_cpu_ms", [])[:10],
            "work_ms": src.get("work_ms"), "lag_ms": src.get("lag_ms"),
            "ready_lag_s": src.get("ready_lag_s"), "cpu_percent": src.get("cpu_percent"),
            "tiles_installed_per_s": round(s.get("replica", {}).get("received", 0)
                                           / duration_s, 1),
            "collector": {k: coll.get(k) for k in ("collections", "total_ms", "max_ms")
                          if k in coll}}
    return out


@contextlib.contextmanager
def agents_by_stage(out: Path):
    """While open, the fleet runner starts every agent through bench.agent_stages (its
    matching thread's CPU by stage, into `out`)."""
    from mrmap.deploy import distributed

    plain = distributed.cli_argv

    def staged(*args: str) -> list[str]:
        argv = plain(*args)
        return [argv[0], "-m", "bench.agent_stages", *args] if args[:1] == ("agent",) \
            else argv

    os.environ[agent_stages.OUT_ENV] = str(out)
    distributed.cli_argv = staged
    try:
        yield
    finally:
        distributed.cli_argv = plain
        os.environ.pop(agent_stages.OUT_ENV, None)


@contextlib.contextmanager
def center_overrides(**fields):
    """While open, the fleet runner's center TOML has these CenterConfig fields (e.g.
    save_period_s, tile_max_rate_hz; a field given as None keeps the runner's own value)."""
    from mrmap.deploy import fleet

    given = {k: v for k, v in fields.items() if v is not None}
    plain = fleet.write_center_toml
    if not given:
        yield
        return

    def overridden(*args, **kwargs):
        path = plain(*args, **kwargs)
        from mrmap.center.config import load_center_config

        path.write_text(replace(load_center_config(path), **given).to_toml())
        return path

    fleet.write_center_toml = overridden
    try:
        yield
    finally:
        fleet.write_center_toml = plain


def tile_traffic(out: Path, duration_s: float, agents: dict) -> dict:
    """The center's tile puts on the agents' keys per second of sim time (finest, coarse;
    its whole life, start-up and shutdown included) and the mean agent's installs a second."""
    try:
        stats = json.loads((out / "center" / "center_stats.json").read_text())
    except (OSError, ValueError):
        stats = {}
    finest, coarse = stats.get("tiles_published", (None, None))
    installed = [a["tiles_installed_per_s"] for a in agents.values()]
    return {"center_finest_puts_per_s": None if finest is None else round(finest / duration_s, 1),
            "center_coarse_puts_per_s": None if coarse is None else round(coarse / duration_s, 1),
            "agent_tiles_installed_per_s": round(sum(installed) / max(1, len(installed)), 1)}


def run(robots: int, duration_s: float, seed: int, loop_closure: bool,
        agent_args: tuple[str, ...] = (), stages: bool = False,
        save_period_s: float | None = None,
        tile_rates: tuple[float, float] | None = None) -> dict:
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import run_distributed_demo

    out = Path(tempfile.mkdtemp(prefix=f"mrmap_fleet_cpu_{robots}_"))
    staging = agents_by_stage(out) if stages else contextlib.nullcontext()
    opts = DemoOptions(robots=robots, duration=duration_s, seed=seed, out=out,
                       progress=False, loop_closure=loop_closure)
    starts = lidar_starts(start_at_for(robots + 1), robots, phase_locked=False)
    finest, coarse = (None, None) if tile_rates is None else map(float, tile_rates)
    overrides = center_overrides(
        save_period_s=None if save_period_s is None else float(save_period_s),
        tile_max_rate_hz=finest, coarse_tile_max_rate_hz=coarse)
    with staging, overrides, FleetThreads() as threads, MachineTime() as machine:
        run_distributed_demo(opts, agent_extra=("--drop-late", str(SCAN_PERIOD_S),
                                                *agent_args),
                             fleet_bodies=False, start_at=starts)
    # the sensing window: every lidar running, up to the end of the sim time (+ a margin
    # of one sample for the last scans' work)
    window = threads.window(max(starts) + 1.0, min(starts) + duration_s + SAMPLE_PERIOD_S)
    agents = agent_figures(out / "agents", duration_s)
    dropped = [a["dropped_per_100s"] for a in agents.values()]
    mean_dropped = round(sum(dropped) / max(1, len(dropped)), 1)
    at_start = sum(a["dropped_at_start"] for a in agents.values())
    return {"robots": robots, "duration_s": duration_s, "loop_closure": loop_closure,
            "meets_target": mean_dropped == 0.0,  # the fleet's target: no scan dropped
            "agent_args": list(agent_args), "center_save_period_s": save_period_s,
            "tile_rates_hz": None if tile_rates is None else list(tile_rates),
            **tile_traffic(out, duration_s, agents),
            "dropped_per_robot_per_100s": mean_dropped,
            "dropped_max_robot_per_100s": max(dropped, default=0.0),
            "dropped_at_start_per_robot": round(at_start / max(1, len(agents)), 1),
            "window_s": window["wall_s"], "roles": by_role(window["threads"]),
            "threads": window["threads"], "agents": agents, **machine.figures(),
            "agent_stages": agent_stages.per_frame(sorted(out.glob("stages_*.json"))),
            "out": str(out)}


def _print_table(result: dict) -> None:
    for label, row in result["agent_stages"].items():
        print(f"  stage {label:22s} {row['calls_per_frame']:6.3f} calls "
              f"{row['cpu_us_per_frame']:8.1f} us CPU {row['wall_us_per_frame']:8.1f} us wall "
              f"per frame, longest {row['max_ms']:7.2f} ms, {row['slow_calls']} slow",
              file=sys.stderr)
    print(f"{result['robots']} robots, {result['duration_s']:.0f} s, loop closure "
          f"{result['loop_closure']}, agents {' '.join(result['agent_args']) or 'as default'}"
          f", center save period {result['center_save_period_s']}"
          f", tile rates {result['tile_rates_hz'] or 'as default'}"
          f": dropped per robot per 100 s "
          f"{result['dropped_per_robot_per_100s']} (worst {result['dropped_max_robot_per_100s']})"
          f", of them in the first {START_S:.0f} s {result['dropped_at_start_per_robot']} a robot"
          f"; steal {result['machine_steal_percent']} %, idle {result['machine_idle_percent']} %"
          f"; target (none dropped) {'met' if result['meets_target'] else 'missed'}",
          file=sys.stderr)
    print(f"  tiles: the center's puts {result['center_finest_puts_per_s']} finest, "
          f"{result['center_coarse_puts_per_s']} coarse a second; an agent installed "
          f"{result['agent_tiles_installed_per_s']} a second", file=sys.stderr)
    for role, r in result["roles"].items():
        print(f"  {role:8s} cpu {r['cpu_percent_each']:6.2f} % each ({r['cpu_percent']:6.2f} "
              f"total), waiting for a core {r['wait_percent_each']:6.2f} % each", file=sys.stderr)
        for kind, k in r["kinds"].items():
            print(f"      {kind:10s} cpu {k['cpu_percent_each']:6.2f} %  wait "
                  f"{k['wait_percent_each']:6.2f} %  ({k['wait_ms_per_run']:.3f} ms a run)",
                  file=sys.stderr)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, default=12)
    p.add_argument("--duration", type=float, default=30.0, help="seconds of sim time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-loop-closure", action="store_true")
    p.add_argument("--no-warm", action="store_true", help="skip compiling the caches first")
    p.add_argument("--center-save-period", type=float, default=None, metavar="S",
                   help="the center saves its map every S s (0: only at the end; default: "
                        "the fleet runner's 10 s)")
    p.add_argument("--tile-rates", default=None, metavar="FINEST,COARSE",
                   help="the center's tile publication limits [Hz] (0: none; default: the "
                        "fleet runner's)")
    p.add_argument("--stages", action="store_true",
                   help="agents' matching thread CPU by stage (bench.agent_stages)")
    p.add_argument("--agent-args", default="",
                   help="more `mrmap agent` arguments, e.g. '--usable-range 20'")
    args = p.parse_args(argv)
    if args.robots < 1 or args.duration <= 0:
        print("bench.fleet_cpu: --robots and --duration must be positive", file=sys.stderr)
        return 2
    tile_rates = None
    if args.tile_rates is not None:
        try:
            tile_rates = tuple(float(v) for v in args.tile_rates.split(","))
        except ValueError:
            tile_rates = ()
        if len(tile_rates) != 2 or min(tile_rates) < 0:
            print("bench.fleet_cpu: --tile-rates takes FINEST,COARSE (Hz, >= 0)",
                  file=sys.stderr)
            return 2
    if not args.no_warm:
        warm_kernel_caches()
    result = run(args.robots, args.duration, args.seed, not args.no_loop_closure,
                 tuple(args.agent_args.split()), args.stages, args.center_save_period,
                 tile_rates)
    _print_table(result)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
