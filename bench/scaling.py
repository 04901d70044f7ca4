"""The paper's §6.4 table: scans optimized and registered per robot in 100 s, for 1, 2, 3,
6 and 12 robots, three ways, all paced to real time (40 Hz scans) on this machine:

* distributed: `mrmap center` + one `mrmap agent` process per robot (shared map; each agent
  simulates its own body only, as a robot runs only its own sensors);
* serial: one process, one shared map, every robot's scans in turn (mapping.SerialMapper);
* independent: N single-robot mapper processes, each with its own map (as the paper's
  three separate gMapping nodes).

Per robot: captured (scans whose capture instant passed during the run: 4,000 per 100 s),
optimized (matched), registered (acknowledged by the center / in the serial map), dropped
(captured but never optimized: the mapper came for it more than one scan period after its
capture instant, as a driver keeping only the newest scan would have overwritten it; see
robot_agent.sources.SensorTiming, the one definition all three arrangements use), late
(optimized, but handed over more than one period after capture: 0 when dropping at one
period), and the CPU load [% of one core] of each process while it ran at 40 Hz. Every
process of a run senses from one common instant (--start-at), after a start-up margin, so
a dozen processes starting up do not eat into the first ones' real time; robot k's lidar
runs k/N of a scan period after robot 0's (`--phase-locked`: all in phase, every agent woken
at the same instant 40 times a second); numba's caches are compiled once beforehand. Counts
are scaled to 100 s when --duration is shorter.

Measured, 12 robots, 100 s, distributed, on this 2-core machine with nothing else running,
per robot per 100 s (captured 4,000). With every agent subscribed to every tile: 885 dropped
(agents 11.8 % of a core each, center 23.8 %). With agents subscribed to the tiles of their
view only (robot_agent.tile_subscriptions) and coarse tiles at 5 Hz, final version, two runs:
0.0 and 0.9 dropped (3,993 optimized, ~446 registered; agents 7.8 / 8.4 %, center 17.7 /
19.1 %; 0.04 / 0.7 % of the machine's CPU stolen by the hypervisor). A run of an earlier
version with 7.7 % stolen dropped 7.5. Without any tile traffic (an experiment) nothing was
dropped with agents at 5.1 % and the center at 9.9 %.

    python3 -m bench.scaling [--duration 100] [--robots 1,2,3,6,12] [--modes ...]
    python3 -m bench.scaling --robots 12 --modes distributed,distributed_no_loops

Prints a table on stderr and one JSON line last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if not __package__:  # run as `python bench/scaling.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.background_sampler import BackgroundSampler  # noqa: E402
from bench.drop_causes import run_drop_causes  # noqa: E402
from bench.machine_series import MachineSeries, cpu_times  # noqa: E402

SCAN_PERIOD_S = 1.0 / 40.0
MODES = ("distributed", "serial", "independent")
# also accepted by --modes: the distributed run with the center's loop closure off
# (`distributed` has it on, the default), to show its cost side by side
NO_LOOPS = "distributed_no_loops"
COUNTS = ("captured", "optimized", "registered", "dropped", "late")
# every process of a run senses from one instant, this long after the launch: the start-up
# of a dozen processes (imports, numba kernels, the map query) must not eat into the first
# agents' real time. An agent still not ready then has its missed scans dropped (counted).
START_MARGIN_S = 8.0
START_MARGIN_PER_PROCESS_S = 2.5
CPU_SAMPLE_PERIOD_S = 1.0


WARM_UP_CODE = """
from mrmap.robot_agent.agent import warm_up
from mrmap.robot_agent.config import AgentConfig
from mrmap.robot_agent.sources import SimSource
source = SimSource("office_maze", "r0", 1, 0, 1.0, True)
warm_up(AgentConfig(robot_id="r0"), source.peek_scan())
while source.next_frame() is not None:
    pass
"""


def warm_kernel_caches() -> None:
    """Compile numba's on-disk caches once, in one child process, before a run: after a
    change to a kernel's module, a dozen processes would otherwise all compile it at once
    at start-up (measured: agents ready a minute late)."""
    subprocess.run([sys.executable, "-c", WARM_UP_CODE], check=True, timeout=900,
                   cwd=str(Path(__file__).resolve().parents[1]))


def start_at_for(processes: int) -> float:
    """The common start instant [s, Unix time] of a run of this many processes."""
    return time.time() + START_MARGIN_S + START_MARGIN_PER_PROCESS_S * processes


def paced_mapping(world_name: str, fleet_size: int, robot_ids: list[str], seed: int,
                  duration_s: float, drop_late_s: float = SCAN_PERIOD_S,
                  start_at: float | None = None) -> dict:
    """One process: a Simulation of `robot_ids` (specs of the world's fleet of fleet_size)
    mapped on one map by a SerialMapper, paced to real time from start_at (Unix time; None:
    now), scans later than drop_late_s dropped (robot_agent.sources.SensorTiming, the agents'
    own definition). Returns {robot_id: {captured, optimized, registered, dropped, late,
    cpu_percent}}."""
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.serial import mapping_config, store_for
    from mrmap.mapping.matching import MatcherKind
    from mrmap.mapping.pipeline import SerialMapper
    from mrmap.robot_agent.sources import SensorTiming
    from mrmap.sim2d.simulation import Simulation
    from mrmap.sim2d.world import load_world

    config = mapping_config(DemoOptions())
    world = load_world(world_name)
    specs = [s for s in world.default_robots(fleet_size, seed) if s.robot_id in robot_ids]
    sim = Simulation(world, specs, seed=seed)
    mapper = SerialMapper(store_for(config.grid), {s.robot_id: tuple(s.start_pose)
                                                   for s in specs},
                          MatcherKind.HECTOR, True, config)
    timing = {s.robot_id: SensorTiming(SCAN_PERIOD_S, drop_late_s) for s in specs}
    if start_at is not None and start_at > time.time():
        time.sleep(start_at - time.time())
    wall0 = time.monotonic()
    for t in timing.values():
        t.start()
    while sim.time < duration_s:
        frames = sim.step()
        ahead = sim.time - (time.monotonic() - wall0)
        if ahead > 0:
            time.sleep(ahead)
        for f in frames:
            if timing[f.robot_id].take((time.monotonic() - wall0) - f.stamp):
                mapper.process(f.robot_id, f.scan, f.odom_pose)
    out = {}
    for rid, c in mapper.counters.items():
        t = timing[rid].summary()
        out[rid] = {**c.as_dict(), "captured": t["captured"], "dropped": t["dropped"],
                    "late": t["late"], "cpu_percent": t["cpu_percent"]}
    return out


def _per_robot(counters: dict, duration_s: float) -> dict:
    scale = 100.0 / duration_s
    n = max(1, len(counters))
    row = {k: round(sum(c.get(k, 0) for c in counters.values()) * scale / n, 1)
           for k in COUNTS}
    row["dropped_max_robot"] = round(max((c.get("dropped", 0) for c in counters.values()),
                                         default=0) * scale, 1)
    return row


class ChildCpu(BackgroundSampler):
    """CPU time of this process's children, sampled from /proc/<pid>/stat (Linux): per
    child, the CPU it used over the sampled part of its life, keyed by a name taken from
    its command line (the robot id, "center", or "mapper_<id>")."""

    def __init__(self, period_s: float = CPU_SAMPLE_PERIOD_S):
        self._first: dict[int, tuple[str, float, float]] = {}
        self._last: dict[int, tuple[float, float]] = {}
        self._names: dict[int, str] = {}  # pid -> its name at its last sample
        super().__init__(period_s)

    def _run(self, period_s: float) -> None:
        me = os.getpid()
        while not self._stop.is_set():
            now = time.monotonic()
            for entry in os.scandir("/proc"):
                if not entry.name.isdigit():
                    continue
                pid = int(entry.name)
                try:
                    stat = Path(f"/proc/{pid}/stat").read_text()
                    fields = stat[stat.rindex(")") + 2:].split()
                    if int(fields[1]) != me:
                        continue
                    cpu = (int(fields[11]) + int(fields[12])) / self._hz
                    # named at every sample: a child seen between its fork and its exec
                    # still shows this process's command line (the viewer went unnamed)
                    argv = Path(f"/proc/{pid}/cmdline").read_text().split("\0")
                    if pid not in self._first:
                        self._first[pid] = (_child_name(argv), now, cpu)
                    if argv[0]:  # a zombie's command line is empty: keep its name
                        self._names[pid] = _child_name(argv)
                except (OSError, ValueError, IndexError):
                    continue
                self._last[pid] = (now, cpu)
            self._stop.wait(period_s)

    def percent(self) -> dict[str, float]:
        """Name -> mean CPU [% of one core] over the child's sampled life."""
        out = {}
        for pid, (_first_name, t0, c0) in self._first.items():
            name = self._names.get(pid, _first_name)
            t1, c1 = self._last[pid]
            if t1 > t0:
                out[name] = round(100.0 * (c1 - c0) / (t1 - t0), 2)
        return out


class MachineTime:
    """The whole machine's CPU time over a block, from /proc/stat (Linux): the share stolen
    by the hypervisor for other guests and the share left idle [% of all CPUs]. Measured
    here: a run with 0.1 % stolen dropped 0.9 scans per robot, one with 7.7 % stolen 7.5."""

    def __enter__(self) -> MachineTime:
        self._t0 = cpu_times()
        self.steal_percent = self.idle_percent = None
        return self

    def __exit__(self, *exc) -> None:
        t0, t1 = self._t0, cpu_times()
        if t0 is None or t1 is None:
            return
        d = [b - a for a, b in zip(t0, t1, strict=True)]
        total = sum(d) or 1
        self.idle_percent = round(100.0 * (d[3] + d[4]) / total, 2)  # idle + iowait
        if len(d) > 7:
            self.steal_percent = round(100.0 * d[7] / total, 2)

    def figures(self) -> dict:
        return {"machine_steal_percent": self.steal_percent,
                "machine_idle_percent": self.idle_percent}


def _child_name(argv: list[str]) -> str:
    for flag in ("--robot", "--single"):
        if flag in argv:
            return argv[argv.index(flag) + 1]
    return "center" if "center" in argv else " ".join(argv[:4])


def lidar_starts(start: float, n: int, phase_locked: bool) -> list[float]:
    """Each of n robots' first scan instant [s, Unix time]: robot k's lidar k/n of a scan
    period after robot 0's (independent robots' lidars are not in phase; a demo's agents,
    each starting when ready, are not either), or all at `start` (phase_locked: every agent
    wakes at the same instant, 40 times a second: the worst case for a shared machine)."""
    return [start + (0.0 if phase_locked else SCAN_PERIOD_S * k / n) for k in range(n)]


def run_distributed(n: int, duration_s: float, seed: int,
                    phase_locked: bool = False, loop_closure: bool = True) -> tuple[dict, dict]:
    """`mrmap center` + n agents (own bodies) from one start instant (see lidar_starts); late
    scans dropped. Returns ({robot_id: counts}, {"center_cpu_percent",
    "agent_cpu_percent"})."""
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import run_distributed_demo

    out = Path(tempfile.mkdtemp(prefix=f"mrmap_scaling_{n}_"))
    opts = DemoOptions(robots=n, duration=duration_s, seed=seed, out=out, progress=False,
                       loop_closure=loop_closure)
    extra = ("--drop-late", str(SCAN_PERIOD_S))
    starts = lidar_starts(start_at_for(n + 1), n, phase_locked)
    with ChildCpu() as cpu, MachineTime() as machine, MachineSeries() as series:
        run_distributed_demo(opts, agent_extra=extra, fleet_bodies=False, start_at=starts)
    series.write(out / "machine_series.json")  # the host per 0.25 s, for bench.drop_joins
    counts = {}
    for path in sorted((out / "agents").glob("agent_*.json")):
        s = json.loads(path.read_text())
        src = s.get("source", {})
        counts[s["robot_id"]] = {
            "captured": s.get("captured", s["scans"]), "optimized": s["optimized"],
            "registered": s["acked"], "dropped": s["dropped"], "late": src.get("late", 0),
            "cpu_percent": src.get("cpu_percent", 0.0),
            "ready_lag_s": src.get("ready_lag_s", 0.0)}
    lifetime = cpu.percent()
    return counts, {"center_cpu_percent": lifetime.get("center"),
                    "agent_cpu_percent": _mean(c["cpu_percent"] for c in counts.values()),
                    **machine.figures(), **_map_figures(out),
                    "drop_causes": run_drop_causes(out), "out_dir": str(out)}


def _map_figures(out: Path) -> dict:
    """The run's map and trajectories against the truth (its report.json), to tell a
    cheaper run from a worse one."""
    try:
        report = json.loads((out / "report.json").read_text())
    except (OSError, ValueError):
        return {}
    return {k: round(report[k], 4) for k in ("avg_grid_distance_m", "ate_rmse_m")
            if isinstance(report.get(k), (int, float))}


def run_independent(n: int, duration_s: float, seed: int,
                    phase_locked: bool = False) -> tuple[dict, dict]:
    from mrmap.deploy.distributed import ChildProcesses

    logs = Path(tempfile.mkdtemp(prefix=f"mrmap_independent_{n}_"))
    children = ChildProcesses(logs)
    starts = lidar_starts(start_at_for(n), n, phase_locked)
    try:
        for k in range(n):
            children.start(f"mapper_r{k}", [sys.executable, "-m", "bench.scaling", "--single",
                                            f"r{k}", "--fleet-size", str(n), "--duration",
                                            str(duration_s), "--seed", str(seed),
                                            "--start-at", f"{starts[k]:.4f}"])
        counters = {}
        for k in range(n):
            proc = children.procs[f"mapper_r{k}"]
            proc.wait(duration_s * 3 + 300)
            counters.update(json.loads(children.log_tail(f"mapper_r{k}", 1)))
        return counters, {"mapper_cpu_percent":
                          _mean(c["cpu_percent"] for c in counters.values())}
    finally:
        children.stop_all()


def _mean(values) -> float:
    v = list(values)
    return round(sum(v) / len(v), 2) if v else 0.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=100.0, help="seconds per run")
    p.add_argument("--robots", default="1,2,3,6,12")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--phase-locked", action="store_true",
                   help="distributed: every robot's lidar in phase (see lidar_starts)")
    p.add_argument("--single", default=None, help=argparse.SUPPRESS)
    p.add_argument("--fleet-size", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--start-at", type=float, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.single:
        print(json.dumps(paced_mapping("office_maze", args.fleet_size, [args.single],
                                       args.seed, args.duration, start_at=args.start_at)))
        return 0
    counts = [int(v) for v in args.robots.split(",")]
    modes = [m for m in args.modes.split(",") if m]
    warm_kernel_caches()
    rows = []
    for n in counts:
        row = {"robots": n}
        for mode in modes:
            if mode in ("distributed", NO_LOOPS):
                c, cpu = run_distributed(n, args.duration, args.seed, args.phase_locked,
                                         loop_closure=mode == "distributed")
            elif mode == "serial":
                c = paced_mapping("office_maze", n, [f"r{k}" for k in range(n)], args.seed,
                                  args.duration)
                cpu = {"process_cpu_percent": _mean(v["cpu_percent"] for v in c.values())}
            else:
                c, cpu = run_independent(n, args.duration, args.seed, args.phase_locked)
            row[mode] = {**_per_robot(c, args.duration), **cpu}
            r = row[mode]
            print(f"{n:3d} robots  {mode:12s} per robot per 100 s: captured "
                  f"{r['captured']:7.1f}  optimized {r['optimized']:7.1f}  registered "
                  f"{r['registered']:6.1f}  dropped {r['dropped']:6.1f} (worst robot "
                  f"{r['dropped_max_robot']:.0f})  late {r['late']:6.1f}  cpu {cpu}",
                  file=sys.stderr, flush=True)
        if "distributed" in row and NO_LOOPS in row:  # side by side: what loop closure costs
            row["dropped_loops_minus_no_loops"] = round(
                row["distributed"]["dropped"] - row[NO_LOOPS]["dropped"], 2)
        rows.append(row)
    print(json.dumps({"duration_s": args.duration, "scans_available_per_robot_per_100s": 4000,
                      "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
