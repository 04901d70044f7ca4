"""`python3 -m bench.latency --secure [--rounds 4] [--duration 20]`: the latency demo over plain
tcp and over `--secure`, side by side in one run (bench/secure_pairs.py: same router
topology, alternating order, per-round ratios and the verdict from their spread).

Per mode and round: capture -> applied -> tiles back at the agent, p50 / p99 [ms] over the
agents' registrations, and the registration -> ack round trip (`ack_rtt_ms`, the part
after the agent's own matching). The first WARMUP_REGISTRATIONS of each agent are left out
in both modes: they wait for the first tile subscriptions and routes, once per process.
p99 of one round is the few slowest of some hundred registrations, i.e. the worst
scheduler stalls of a loaded machine. The pooled p99 (every round's samples together) is
steadier only while the load is: one saturated round sets it for its mode alone, so the
verdict rests on the per-round ratios (adjacent runs) and their spread.

`--concurrent`: each round runs both fleets at the same time (each in a process of its
own, on its own port) instead of one after the other, so both see the same load from other
jobs; they then share the cores with each other too, which on a saturated machine dilutes
the difference (on a machine with room for both they do not compete).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.secure_pairs import PLAIN, SECURE, TARGET_COST, ratio_summary, round_order

WARMUP_REGISTRATIONS = 5  # per agent, left out in both modes


def _agent_samples(out: Path) -> list[float]:
    """Capture -> ack latencies [ms] of every agent of a run, each one's warm-up left out."""
    latency: list[float] = []
    for path in sorted((out / "agents").glob("agent_*.json")):
        summary = json.loads(path.read_text())
        latency += summary.get("latency_samples_ms", [])[WARMUP_REGISTRATIONS:]
    return latency


def _percentiles(samples: list[float]) -> dict:
    if not samples:
        return {"p50_ms": None, "p99_ms": None, "samples": 0}
    p50, p99 = np.percentile(np.asarray(samples, dtype=np.float64), [50, 99])
    return {"p50_ms": round(float(p50), 3), "p99_ms": round(float(p99), 3),
            "samples": len(samples)}


def run_one(args, mode: str, certs: Path, out: Path) -> dict:
    """One latency demo behind a router, plain tcp or `--secure certs`; its report."""
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import run_distributed_demo

    opts = DemoOptions(robots=args.robots, duration=args.duration, seed=args.seed,
                       fast=args.fast, out=out, progress=False,
                       secure=certs if mode == SECURE else None)
    return run_distributed_demo(opts, fleet_bodies=args.fleet_bodies, router=True)


def _run_both_at_once(args, certs: Path, outs: dict[str, Path]) -> dict[str, dict]:
    """Both modes' demos at the same time, each in a child process; their reports."""
    import subprocess

    procs = {}
    for mode, out in outs.items():
        argv = [sys.executable, "-m", "bench.latency_secure", "--one", mode, "--certs",
                str(certs), "--out", str(out), "--duration", str(args.duration),
                "--robots", str(args.robots), "--seed", str(args.seed)]
        argv += ["--fleet-bodies"] if args.fleet_bodies else []
        argv += ["--fast"] if args.fast else []
        out.mkdir(parents=True, exist_ok=True)
        procs[mode] = subprocess.Popen(argv, stdout=(out / "run.json").open("w"),
                                       stderr=(out / "run.log").open("w"))
    reports = {}
    for mode, proc in procs.items():
        proc.wait(timeout=args.duration * 3 + 600)
        lines = (outs[mode] / "run.json").read_text().strip().splitlines()
        reports[mode] = json.loads(lines[-1]) if lines else {"error": f"exit {proc.returncode}"}
    return reports


def compare_secure(args) -> int:
    from mrmap.deploy.certs import create_fleet

    root = args.out or Path(tempfile.mkdtemp(prefix="mrmap_latency_secure_"))
    certs = root / "certs"
    create_fleet(certs, [f"r{k}" for k in range(args.robots)])
    runs: list[dict] = []
    samples: dict[str, list[float]] = {PLAIN: [], SECURE: []}
    for k in range(args.rounds):
        outs = {mode: root / f"round{k}_{mode}" for mode in round_order(k)}
        if args.concurrent:
            reports = _run_both_at_once(args, certs, outs)
        else:
            reports = {mode: run_one(args, mode, certs, out) for mode, out in outs.items()}
        for mode, out in outs.items():
            latency = _agent_samples(out)
            samples[mode] += latency
            run = {"round": k, "mode": mode, **_percentiles(latency),
                   "registered_total": reports[mode].get("registered_total"),
                   "load_avg_1min": round(os.getloadavg()[0], 2)}
            print(json.dumps(run), file=sys.stderr, flush=True)
            runs.append(run)

    def per_round(mode: str, key: str) -> list[float | None]:
        return [next(r[key] for r in runs if r["round"] == k and r["mode"] == mode)
                for k in range(args.rounds)]

    pooled = {mode: _percentiles(samples[mode]) for mode in (PLAIN, SECURE)}
    result = {"bench": "latency", "compare": "secure", "robots": args.robots,
              "concurrent": bool(args.concurrent),
              "duration_s": args.duration, "rounds": args.rounds, "target_cost": TARGET_COST,
              "warmup_registrations_left_out": WARMUP_REGISTRATIONS,
              "pooled": pooled, "runs": runs}
    for key in ("p50_ms", "p99_ms"):
        result[key] = ratio_summary(per_round(PLAIN, key), per_round(SECURE, key), True,
                                    pooled[PLAIN][key], pooled[SECURE][key])
    result["within_target"] = result["p99_ms"]["verdict"]
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)
    result["out"] = str(root)
    print(json.dumps(result))
    return 0


def main(argv=None) -> int:
    """The --concurrent child: one mode's demo, its report as one JSON line."""
    import argparse

    p = argparse.ArgumentParser(description="one mode of bench.latency --secure")
    p.add_argument("--one", choices=(PLAIN, SECURE), required=True)
    p.add_argument("--certs", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fleet-bodies", action="store_true")
    p.add_argument("--fast", action="store_true")
    args = p.parse_args(argv)
    report = run_one(args, args.one, args.certs, args.out)
    print(json.dumps({"registered_total": report.get("registered_total")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
