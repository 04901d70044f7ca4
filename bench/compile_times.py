"""What numba spends compiling each kernel on a cold start (an empty kernel cache, as on a
fresh clone), per kernel, side by side with another checkout of the code.

    python3 -m bench.compile_times [--targets register,caster,replica,tracker,center,demo,helper]
                                   [--baseline DIR] [--rounds 1]

Each target runs in a fresh process with NUMBA_CACHE_DIR and MRMAP_CACHE_DIR pointed at new
empty folders and counts numba's `numba:compile` events (one per cache miss, i.e. per kernel
signature compiled; they nest: a kernel compiles the kernels it calls first):
- `register`: RegisterScan, one scan and a batch, both forms of a scan's ranges (decoded,
  i.e. read-only, and writable), as mapping.warm_up.warm_kernels does for the demo;
- `caster`: sim2d's lidar ray caster (bucketing, static and moving segments);
- `replica`, `tracker`: an agent's map replica paths / Hector's PositionUpdate + Optimization
  (they include RegisterScan's single-scan form);
- `center`: the center's warm-up (RegisterScan's batch form, the loop-closure search);
- `demo`: everything a cold `mrmap demo` compiles in its own process (deploy.kernels'
  prepare_kernels, the center's part included);
- `helper`: what a cold demo's helper process compiles (deploy.kernel_helper: the caster,
  the follower's reaction, the replica's view).
Per kernel: inclusive seconds (wall and this thread's CPU, the nested compiles included),
exclusive CPU seconds (nested ones taken out) and the signatures compiled. --baseline DIR
(e.g. `git archive <rev> | tar -x -C DIR`) runs the same targets against that checkout,
interleaved round by round; the ratios current / baseline are of the per-target CPU totals
(the machine is shared: CPU time of the compiling thread swings less than wall time).
Last line: one JSON object.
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

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.checkouts import code_variants

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ("register", "caster", "replica", "tracker", "center", "demo", "helper")


def _run_target(target: str) -> None:
    """In this process: compile `target`'s kernels, counting numba's compile events."""
    import numpy as np

    if target == "register":
        from mrmap.mapping.config import MappingConfig
        from mrmap.mapping.warm_up import stand_in_scan, warm_kernels

        warm_kernels(MappingConfig(), stand_in_scan())
    elif target == "caster":
        from mrmap.sim2d.raycast import SegmentGrid, cast_rays

        grid = SegmentGrid.build(np.array([[0.0, 0.0, 5.0, 0.0], [5.0, 0.0, 5.0, 5.0]]))
        cast_rays(grid, (1.0, 1.0), np.linspace(-2.0, 2.0, 181), 30.0,
                  np.array([[2.0, 2.0, 2.5, 2.0], [2.5, 2.0, 2.5, 2.5]]),
                  np.array([1, 1]), 0)
    elif target in ("replica", "tracker", "demo"):
        from mrmap.deploy.demo_options import DemoOptions
        from mrmap.deploy.serial import mapping_config

        opts = DemoOptions(robots=3, duration=5.0)
        if target == "demo":
            from mrmap.deploy.kernels import prepare_kernels

            prepare_kernels(opts, mapping_config(opts), lambda _line: None)
            return
        from mrmap.mapping.matching import MatcherKind
        from mrmap.mapping.warm_up import stand_in_scan
        from mrmap.robot_agent.config import AgentConfig

        agent = AgentConfig(robot_id="r0", world=opts.world, fleet_size=opts.robots,
                            matcher=MatcherKind.HECTOR, mapping=mapping_config(opts))
        if target == "replica":
            from mrmap.robot_agent.agent import _warm_replica

            _warm_replica(agent, stand_in_scan())
        else:
            from mrmap.mapping.warm_up import warm_kernels

            warm_kernels(agent.mapping, stand_in_scan(), agent.matcher, True, batch=False)
    elif target == "helper":
        from mrmap.deploy.demo_options import DemoOptions
        from mrmap.deploy.kernel_helper import warm_sim_kernels

        warm_sim_kernels(DemoOptions(robots=3, duration=5.0), True, whole_replica=False)
    elif target == "center":
        from mrmap.center.config import CenterConfig
        from mrmap.center.server import warm_up

        warm_up(CenterConfig())
    else:
        raise SystemExit(f"bench.compile_times: unknown target {target!r}, one of {TARGETS}")


def child(target: str) -> dict:
    """Run one target here, under a numba:compile listener; its events and totals."""
    from numba.core import event

    events, stack = [], []

    class Listener(event.Listener):
        def on_start(self, ev) -> None:
            d = ev.data["dispatcher"]
            name = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
            stack.append({"kernel": name, "sig": str(tuple(ev.data["args"]))[:300],
                          "wall0": time.perf_counter(), "cpu0": time.thread_time(),
                          "children_cpu": 0.0, "depth": len(stack)})

        def on_end(self, ev) -> None:
            e = stack.pop()
            e["wall_s"] = round(time.perf_counter() - e.pop("wall0"), 3)
            e["cpu_s"] = round(time.thread_time() - e.pop("cpu0"), 3)
            e["self_cpu_s"] = round(e["cpu_s"] - e.pop("children_cpu"), 3)
            cres = ev.data["dispatcher"].overloads.get(tuple(ev.data["args"]))
            timers = getattr(cres, "metadata", None) or {}
            e["llvm_s"] = round(float(timers.get("timers", {}).get("llvm_lock", 0.0)), 3)
            if stack:
                stack[-1]["children_cpu"] += e["cpu_s"]
            events.append(e)

    t0, c0 = time.perf_counter(), time.thread_time()
    with event.install_listener("numba:compile", Listener()):
        _run_target(target)
    return {"target": target, "wall_s": round(time.perf_counter() - t0, 3),
            "cpu_s": round(time.thread_time() - c0, 3), "compiled": len(events),
            "compile_cpu_s": round(sum(e["cpu_s"] for e in events if e["depth"] == 0), 3),
            "events": events}


def _measure(target: str, code: Path, import_dir: Path | None, work: Path,
             timeout_s: float) -> dict:
    cache = Path(tempfile.mkdtemp(prefix=f"cache-{target}-", dir=work))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(import_dir or code), str(ROOT)]),
           "NUMBA_CACHE_DIR": str(cache / "numba"), "MRMAP_CACHE_DIR": str(cache / "routes")}
    load = round(os.getloadavg()[0], 1)
    proc = subprocess.run([sys.executable, "-m", "bench.compile_times", "--child", target],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise SystemExit(f"bench.compile_times: {target} failed in {code}: "
                         f"{proc.stderr.strip().splitlines()[-1:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["load"] = load
    return out


def per_kernel(result: dict) -> dict:
    """kernel -> {signatures, inclusive cpu/wall [s], exclusive cpu [s], inclusive time in
    LLVM (numba's llvm_lock timer, wall) [s]} of one target run."""
    table: dict[str, dict] = {}
    for e in result["events"]:
        row = table.setdefault(e["kernel"], {"signatures": 0, "cpu_s": 0.0, "wall_s": 0.0,
                                             "self_cpu_s": 0.0, "llvm_s": 0.0})
        row["signatures"] += 1
        for k in ("cpu_s", "wall_s", "self_cpu_s", "llvm_s"):
            row[k] = round(row[k] + e[k], 3)
    return dict(sorted(table.items(), key=lambda kv: -kv[1]["cpu_s"]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", default="register",
                        help=f"comma-separated, of {','.join(TARGETS)} (default %(default)s)")
    parser.add_argument("--baseline", type=Path, default=None, metavar="DIR")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=900.0, metavar="S")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child)))
        return 0
    targets = [t for t in args.targets.split(",") if t]
    bad = [t for t in targets if t not in TARGETS]
    if bad:
        print(f"bench.compile_times: unknown target(s) {bad}, use {','.join(TARGETS)}",
              file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="mrmap-compile-") as tmp:
        work = Path(tmp)
        variants = code_variants(work, args.baseline)
        runs: dict = {name: {t: [] for t in targets} for name in variants}
        for r in range(args.rounds):
            order = list(variants) if r % 2 == 0 else list(variants)[::-1]
            for t in targets:
                for name in order:
                    code, imp = variants[name]
                    res = _measure(t, code, imp, work, args.timeout)
                    print(f"{name} {t} round {r} (load {res['load']}): {res['compiled']} "
                          f"compiled, {res['compile_cpu_s']} s CPU, {res['wall_s']} s wall",
                          file=sys.stderr)
                    for k, row in list(per_kernel(res).items())[:12]:
                        print(f"    {k}: {row}", file=sys.stderr)
                    runs[name][t].append(res)
    summary = {"bench": "compile_times", "targets": targets, "rounds": args.rounds}
    for name, by_target in runs.items():
        summary[name] = {t: {"compile_cpu_s": [r["compile_cpu_s"] for r in rs],
                             "wall_s": [r["wall_s"] for r in rs],
                             "compiled": [r["compiled"] for r in rs],
                             "load": [r["load"] for r in rs],
                             "kernels": per_kernel(rs[-1])}
                         for t, rs in by_target.items()}
    if "baseline" in runs:
        summary["cpu_over_baseline"] = {
            t: round(sum(summary["current"][t]["compile_cpu_s"])
                     / max(sum(summary["baseline"][t]["compile_cpu_s"]), 1e-9), 3)
            for t in targets}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
