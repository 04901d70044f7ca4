"""`python3 -m bench.latency --secure [--rounds 4] [--duration 20]`: the latency demo over plain
tcp and over `--secure`, side by side in one run (bench/secure_pairs.py: same router
topology, alternating order, per-round ratios and the verdict from their spread).

Per mode and round: capture -> applied -> tiles back at the agent, p50 / p99 [ms] over the
agents' registrations, and the registration -> ack round trip (`ack_rtt_ms`, the part
after the agent's own matching). The first WARMUP_REGISTRATIONS of each agent are left out
in both modes: they wait for the first tile subscriptions and routes, once per process.
p99 of one round is the few slowest of some hundred registrations, i.e. the worst
scheduler stalls of a loaded machine; the pooled p99 (every round's samples together) is
the steadier figure, the per-round ratios show how far one round can be trusted.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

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


def compare_secure(args) -> int:
    from mrmap.deploy.certs import create_fleet
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import run_distributed_demo

    root = args.out or Path(tempfile.mkdtemp(prefix="mrmap_latency_secure_"))
    certs = root / "certs"
    create_fleet(certs, [f"r{k}" for k in range(args.robots)])
    base = DemoOptions(robots=args.robots, duration=args.duration, seed=args.seed,
                       fast=args.fast, out=root, progress=False)
    runs: list[dict] = []
    samples: dict[str, list[float]] = {PLAIN: [], SECURE: []}
    for k in range(args.rounds):
        for mode in round_order(k):
            out = root / f"round{k}_{mode}"
            opts = replace(base, out=out, secure=certs if mode == SECURE else None)
            report = run_distributed_demo(opts, fleet_bodies=args.fleet_bodies, router=True)
            latency = _agent_samples(out)
            samples[mode] += latency
            run = {"round": k, "mode": mode, **_percentiles(latency),
                   "registered_total": report.get("registered_total"),
                   "load_avg_1min": round(os.getloadavg()[0], 2)}
            print(json.dumps(run), file=sys.stderr, flush=True)
            runs.append(run)

    def per_round(mode: str, key: str) -> list[float | None]:
        return [next(r[key] for r in runs if r["round"] == k and r["mode"] == mode)
                for k in range(args.rounds)]

    pooled = {mode: _percentiles(samples[mode]) for mode in (PLAIN, SECURE)}
    result = {"bench": "latency", "compare": "secure", "robots": args.robots,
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
