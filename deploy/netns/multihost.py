"""`sudo mrmap demo --multihost`: the deployment of deploy/docker-compose.yml in network
namespaces (deploy.netns.demo, the fault harness's fault-free baseline), as a demo.

A fleet host (fleet router + center) and one host per robot (its router, its driver `mrmap
sim-robot`, its agent `--source zenoh`), joined by a bridge; secure by default (certificates
made for the run, TLS, the routers' access control; `--insecure`: plain tcp). It prints the
demo's progress lines and writes what `mrmap demo` writes (map.pgm/yaml/png, robot_<id>.tum
and .truth.tum, report.json) plus the run's exactly-once accounting; each process's log is
logs/<host>-<process>.log (the fleet host's: fleet-router.log, center.log).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.user_errors import UsageError

PROGRESS_PERIOD_S = 1.0
# DemoOptions fields the multi-host run does not take: (field, its flag, why or what instead)
_NOT_TAKEN = (
    ("serial", "--serial", "the serial baseline runs in one process"),
    ("fast", "--fast", "the drivers drive in real time"),
    ("viewer", "--view/--record", "the root namespace has no link to the hosts"),
    ("secure", "--secure DIR", "certificates are made for the run (--insecure: plain tcp)"),
    ("use_odometry", "--no-odom", "the agents run with odometry"),
    ("odom_alphas", "--odom-noise", "the drivers use the paper's noise"),
    ("loop_closure", "--loop-closure", "loop closure is serial only"),
)


def refuse_options(opts: DemoOptions) -> None:
    """UsageError naming the first option the multi-host demo does not take."""
    defaults = DemoOptions()
    for name, flag, why in _NOT_TAKEN:
        if getattr(opts, name) != getattr(defaults, name):
            raise UsageError(f"--multihost does not take {flag} ({why}); drop it")


def missing_for_multihost(euid: int | None = None,
                          which: Callable[[str], str | None] = shutil.which) -> list[str]:
    """What this machine lacks for the multi-host demo (empty: it can run): root, and an `ip`
    with network namespaces (iproute2). No faults are injected, so tc and nft are not needed."""
    import os

    missing = []
    if (os.geteuid() if euid is None else euid) != 0:
        missing.append("root (network namespaces need CAP_SYS_ADMIN)")
    ip = which("ip")
    if ip is None:
        missing.append("`ip` on PATH (iproute2)")
    elif not missing:
        try:
            done = subprocess.run([ip, "netns", "list"], capture_output=True, timeout=10)
            if done.returncode != 0:
                missing.append("`ip netns` (iproute2 with network namespaces)")
        except (OSError, subprocess.TimeoutExpired):
            missing.append("`ip netns` (iproute2 with network namespaces)")
    return missing


def check_can_run(opts: DemoOptions) -> None:
    """UsageError (one line: what is wrong, what to do) unless the multi-host demo can run."""
    refuse_options(opts)
    missing = missing_for_multihost()
    if missing:
        script = Path(sys.executable).parent / "mrmap"  # sudo's PATH lacks the venv
        mrmap = str(script) if script.exists() else f"{sys.executable} -m mrmap.deploy.cli"
        raise UsageError(f"--multihost needs {', '.join(missing)}; run it as root on a machine "
                         f"with iproute2: sudo {mrmap} demo --multihost ...")


class LedgerProgress:
    """The demo's progress line from the run's ledger files: robots alive (agent processes
    running), registrations applied by the center per robot, and those created but not yet
    applied (in flight: queued, on the wire or waiting for a link). Reads only what the files
    gained since the last line."""

    def __init__(self, out: Path, n_robots: int, say: Callable[[str], None]):
        self.out, self.n_robots, self.say = Path(out), n_robots, say
        self._offsets: dict[Path, int] = {}
        self._applied: dict[str, int] = {}
        self._created = 0
        self._t0 = time.monotonic()
        self._next = 0.0

    def __call__(self, deployment, _drive_s: float) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + PROGRESS_PERIOD_S
        alive = sum(p.alive for n, p in deployment.processes.items() if n.endswith("-agent"))
        self.say(self.line(alive, now - self._t0))

    def line(self, alive: int, elapsed_s: float) -> str:
        from mrmap.deploy.netns.ledger import APPLIED_GLOB, CREATED_GLOB

        for path in sorted(self.out.rglob(APPLIED_GLOB)):
            for robot in self._new_robots(path):
                self._applied[robot] = self._applied.get(robot, 0) + 1
        for path in sorted(self.out.rglob(CREATED_GLOB)):
            self._created += len(self._new_robots(path))
        applied = sum(self._applied.values())
        regs = " ".join(f"{r}:{n}" for r, n in sorted(self._applied.items()))
        return (f"[demo] {elapsed_s:5.0f} s  robots alive {alive}/{self.n_robots}  registered "
                f"{applied} ({regs})  in flight {max(0, self._created - applied)}")

    def _new_robots(self, path: Path) -> list[str]:
        """The robot of every complete line added to `path` since the last read."""
        start = self._offsets.get(path, 0)
        try:
            with open(path, "rb") as f:
                f.seek(start)
                data = f.read()
        except OSError:
            return []
        end = data.rfind(b"\n") + 1  # a torn last line waits for its newline
        self._offsets[path] = start + end
        robots = []
        for raw in data[:end].splitlines():
            try:
                record = json.loads(raw)
            except ValueError:
                continue
            if isinstance(record, dict) and not record.get("replay") and "robot" in record:
                robots.append(str(record["robot"]))
        return robots


def run_multihost(opts: DemoOptions, *, secure: bool = True,
                  say: Callable[[str], None] = lambda _text: None) -> dict:
    """Run the multi-host demo into opts.out; return its report (as written to report.json).
    secure: every process with --secure (certificates made for the run)."""
    from mrmap.deploy.kernels import kernels_cached, mark_cached, prepare_kernels
    from mrmap.deploy.netns.demo import MultihostOptions, run_multihost_demo
    from mrmap.deploy.netns.faults import NoFaults
    from mrmap.deploy.serial import mapping_config

    check_can_run(opts)
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    config = mapping_config(opts)
    # compiled once here; the hosts' processes load them from numba's cache
    if not kernels_cached(opts, config):
        prepare_kernels(opts, config, say, fleet_bodies=False)
    mopts = MultihostOptions(robots=opts.robots, world=opts.world, seed=opts.seed,
                             duration_s=opts.duration, matcher=opts.matcher, secure=secure)
    t0 = time.monotonic()
    result = run_multihost_demo(mopts, out, faults=NoFaults(),
                                progress=lambda text: say(f"[demo] {text}"),
                                on_poll=LedgerProgress(out, opts.robots, say))
    report = write_outputs(out, opts, config, result)
    report["wall_time_s"] = time.monotonic() - t0
    from mrmap.deploy import outputs

    outputs.write_report(out, report)
    mark_cached(opts, config)  # the evaluation's kernels are in the cache now too
    return report


def write_outputs(out: Path, opts: DemoOptions, config, result) -> dict:
    """map.pgm/yaml/png and the TUM files of a finished run (deploy.netns.demo.DemoResult);
    the report (not yet written)."""
    from mrmap.center.mapfiles import SNAPSHOT_NAME, load_snapshot
    from mrmap.deploy import outputs
    from mrmap.deploy.distributed import DemoError
    from mrmap.deploy.fleet import counters_of, trajectories_of
    from mrmap.deploy.serial import truth_on_lattice
    from mrmap.sim2d.world import load_world

    snapshot = out / "center" / SNAPSHOT_NAME
    if not snapshot.exists():
        raise DemoError(f"the center saved no map ({snapshot}); see {out / 'logs'}/center.log")
    missing = [k for k in range(opts.robots) if f"r{k}" not in result.agents]
    if missing:
        codes = {f"r{k}": result.exits.get(f"robot{k}-agent") for k in missing}
        last = _last_log_line(out / "logs" / f"robot{missing[0]}-agent.log")
        raise DemoError(f"agents {sorted(codes)} wrote no summary (exit codes {codes}; "
                        f"last log line: {last!r}); see {out / 'logs'}/robot*-agent.log")
    store = load_snapshot(snapshot)
    trajectories, truths = trajectories_of(result.agents)
    outputs.write_map(out, store, trajectories, truths)
    for rid, (stamps, poses) in trajectories.items():
        ts, tp = truths.get(rid, (None, None))
        outputs.write_trajectories(out, rid, stamps, poses, tp, ts)
    world = load_world(opts.world)
    truth_grid, truth_origin = truth_on_lattice(world, store.geometry.resolution)
    counters = {rid: counters_of(s) for rid, s in result.agents.items()}
    report = outputs.evaluate_run(store, truth_grid, truth_origin, trajectories, truths,
                                  counters, config)
    lat = np.asarray([v for s in result.agents.values() for v in s["latency_samples_ms"]],
                     dtype=np.float64)
    report.update({
        "mode": "multihost",
        "options": opts.as_dict(),
        "latency_ms": {"p50": float(np.percentile(lat, 50)) if lat.size else None,
                       "p99": float(np.percentile(lat, 99)) if lat.size else None,
                       "samples": int(lat.size),
                       "what": "scan captured -> registered by the center -> tiles and ack "
                               "back at its agent, across the hosts' routers"},
        "exactly_once": result.accounting.as_dict() if result.accounting else result.missing,
        "exits": result.exits,
        "logs": sorted(str(p.relative_to(out)) for p in (out / "logs").glob("*.log")),
    })
    return report


def _last_log_line(path: Path) -> str:
    """The last non-empty line of a process log, at most 200 characters ('' if none)."""
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][-200:] if lines else ""
