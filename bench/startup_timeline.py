"""Where a warm `mrmap demo`'s start-up goes: every process's start-up marks on one clock.

    python3 -m bench.startup_timeline [--robots 3] [--runs 1] [--timeout 120] [--baseline DIR]
                                      [--cold]

Each run launches the paced demo (what a user types, `--log-level info` so the demo's own
marks reach its stderr) with numba's cache and the route memo in their default places (warm:
run a demo once before; --cold: new empty folders for each run, a fresh clone's first
run), waits until an agent's first registration is acknowledged, stops
the demo with SIGINT and reads the marks (protocol.startup_marks) of the demo's process
(stderr) and of each child (<out>/logs/<name>.log). Every mark is given in seconds after the
launch. Stages: demo exec, imports, session_open, center_started, agents_started,
center_token; center exec, imports, kernels_loaded, session_open, center_token; agent exec,
imports, source_ready, kernels_loaded, session_open, center_token (seen), map_query
(answered), first_scan, first_ack; a cold demo's also matcher_kernels, helper_done,
kernels_ready; in parentheses (and `cpu_s`) the process's CPU seconds at each mark;
`idle_cores_per_s`: the machine's idle cores second by second. `first_registration_s` is
the earliest agent's first_ack (target: WARM_TARGET_S); `first_progress_registration_s` the
first progress line showing one (lines come once a second, what bench.startup times).

--baseline DIR: another checkout (e.g. `git archive REV | tar -x -C DIR`), run alternately
with this one; its marks may be missing (older code has none) but its progress-line time is
there, and `warm_over_baseline` is the ratio of the medians of that figure. Last line: one
JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.checkouts import code_variants

ROOT = Path(__file__).resolve().parents[1]
WARM_TARGET_S = 5.0
# the same pattern as mrmap.protocol.startup_marks.MARK_PATTERN (a baseline may lack it)
_MARK = re.compile(r"startup (?P<stage>[a-z_]+) t=(?P<t>\d+\.\d+)"
                   r"(?: exec\+\S+ s cpu=(?P<cpu>\d+\.\d+))?")
_REGISTERED = re.compile(r"registered (\d+)")


def _marks(lines, t0: float) -> tuple[dict[str, float], dict[str, float]]:
    """(stage -> seconds after the launch, stage -> the process's CPU seconds by then)."""
    at, cpu = {}, {}
    for line in lines:
        m = _MARK.search(line)
        if m and m.group("stage") not in at:
            at[m.group("stage")] = round(float(m.group("t")) - t0, 3)
            if m.group("cpu") is not None:
                cpu[m.group("stage")] = float(m.group("cpu"))
    return at, cpu


def one_run(out: Path, robots: int, timeout_s: float, code: Path = ROOT,
            import_dir: Path | None = None, cache: Path | None = None) -> dict:
    """One paced demo of checkout `code` (import_dir: a folder whose `mrmap` is it; None:
    this one) until an agent's first ack (or timeout_s [s]); its timeline. cache: numba's
    cache and the route memo in this (empty: a cold start) folder; None: default places."""
    env = {**os.environ, "PYTHONPATH": str(import_dir if import_dir is not None else code)}
    if cache is not None:
        env.update(NUMBA_CACHE_DIR=str(cache / "numba"), MRMAP_CACHE_DIR=str(cache / "routes"))
    idle = IdleSampler()
    argv = [sys.executable, "-m", "mrmap.deploy.cli", "demo", "--log-level", "info",
            "--robots", str(robots), "--duration", "60", "--out", str(out)]
    t0 = time.time()
    proc = subprocess.Popen(argv, cwd=code, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    demo_lines, progress_s, tail = [], None, []
    try:
        while time.time() - t0 < timeout_s:
            line = proc.stderr.readline()
            if not line:
                break
            demo_lines.append(line)
            tail = (tail + [line.rstrip()[:200]])[-5:]
            m = _REGISTERED.search(line)
            if m and int(m.group(1)) > 0 and progress_s is None:
                progress_s = round(time.time() - t0, 3)
            acked = [p for p in (out / "logs").glob("agent_*.log")
                     if "startup first_ack" in p.read_text(errors="replace")]
            if acked and progress_s is not None:
                break
    finally:
        idle_per_s = idle.stop()
        proc.send_signal(signal.SIGINT)
        try:
            rest = proc.communicate(timeout=60)[1] or ""
        except subprocess.TimeoutExpired:
            proc.kill()
            rest = proc.communicate()[1] or ""
    demo_lines += rest.splitlines()
    timeline, cpu = {}, {}
    timeline["demo"], cpu["demo"] = _marks(demo_lines, t0)
    for log in sorted((out / "logs").glob("*.log")):
        timeline[log.stem], cpu[log.stem] = _marks(
            log.read_text(errors="replace").splitlines(), t0)
    acks = [m["first_ack"] for name, m in timeline.items()
            if name.startswith("agent_") and "first_ack" in m]
    result = {"first_registration_s": min(acks) if acks else None,
              "first_progress_registration_s": progress_s, "timeline": timeline,
              "cpu": cpu, "idle_cores_per_s": idle_per_s}
    if progress_s is None:
        result["stderr_tail"] = tail
    return result


class IdleSampler:
    """The machine's idle cores, second by second (/proc/stat's idle + iowait ticks; every
    process's, the others' too), from a thread of its own until stop()."""

    PERIOD_S = 1.0

    def __init__(self):
        import threading

        self._stop = threading.Event()
        self._idle: list[float] = []
        self._thread = threading.Thread(target=self._run, name="idle-sampler", daemon=True)
        self._thread.start()

    @staticmethod
    def _ticks() -> tuple[float, float] | None:
        try:
            with open("/proc/stat") as f:
                fields = [float(v) for v in f.readline().split()[1:]]
        except (OSError, ValueError):
            return None
        return fields[3] + fields[4], time.monotonic()

    def _run(self) -> None:
        tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
        last = self._ticks()
        while last is not None and not self._stop.wait(self.PERIOD_S):
            now = self._ticks()
            if now is None:
                return
            self._idle.append(round((now[0] - last[0]) * tick_s / (now[1] - last[1]), 2))
            last = now

    def stop(self) -> list[float]:
        """Idle cores [cores] per PERIOD_S since the start."""
        self._stop.set()
        self._thread.join(5.0)
        return list(self._idle)


def _print_timeline(name: str, run: dict) -> None:
    print(f"{name}: first ack {run['first_registration_s']} s, progress line "
          f"{run['first_progress_registration_s']} s", file=sys.stderr)
    for proc, marks in run["timeline"].items():
        cpu = run["cpu"].get(proc, {})
        stages = "  ".join(f"{k} {v:.2f}" + (f" ({cpu[k]:.2f})" if k in cpu else "")
                           for k, v in sorted(marks.items(), key=lambda kv: kv[1]))
        print(f"  {proc:10s} {stages}", file=sys.stderr)
    print(f"  idle cores per second: {run.get('idle_cores_per_s')}", file=sys.stderr)


def _median(values):
    values = [v for v in values if v is not None]
    return round(statistics.median(values), 3) if values else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=120.0, metavar="S")
    ap.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                    help="another checkout of mrmap, run alternately with this one")
    ap.add_argument("--cold", action="store_true",
                    help="each run with numba's cache and the route memo in new empty folders")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mrmap-timeline-") as tmp:
        work = Path(tmp)
        variants = code_variants(work, args.baseline)
        runs: dict[str, list] = {name: [] for name in variants}
        loads: dict[str, list] = {name: [] for name in variants}
        for k in range(max(1, args.runs)):
            order = list(variants) if k % 2 == 0 else list(variants)[::-1]
            for name in order:
                code, import_dir = variants[name]
                loads[name].append(round(os.getloadavg()[0], 1))
                run = one_run(work / f"{name}-{k}", args.robots, args.timeout, code,
                              import_dir, work / f"cache-{name}-{k}" if args.cold else None)
                _print_timeline(f"{name} run {k} (load {loads[name][-1]})", run)
                runs[name].append(run)
    cur = runs["current"]
    first = _median(r["first_registration_s"] for r in cur)
    summary = {"bench": "startup_timeline", "robots": args.robots, "runs": len(cur),
               "cold": args.cold,
               "first_registration_s": first,
               "first_registration_runs_s": [r["first_registration_s"] for r in cur],
               "first_progress_registration_s": _median(
                   r["first_progress_registration_s"] for r in cur),
               "load": loads["current"], "warm_target_s": WARM_TARGET_S,
               "warm_target_met": first is not None and first <= WARM_TARGET_S,
               "timelines": [r["timeline"] for r in cur],
               "cpu_s": [r["cpu"] for r in cur]}
    if "baseline" in runs:
        base = _median(r["first_progress_registration_s"] for r in runs["baseline"])
        mine = summary["first_progress_registration_s"]
        summary.update({"baseline": str(args.baseline), "baseline_load": loads["baseline"],
                        "baseline_first_progress_registration_s": base,
                        "baseline_first_registration_s": _median(
                            r["first_registration_s"] for r in runs["baseline"]),
                        "baseline_timelines": [r["timeline"] for r in runs["baseline"]],
                        "warm_over_baseline": round(mine / base, 3) if mine and base else None})
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
