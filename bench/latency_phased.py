"""`python3 -m bench.latency --secure --concurrent --phased [--blocks 8] [--duration 20]
[--modes tcp,tcp_twin,secure] [--phase-offset-ms 3]`: many short blocks, each two fleets at
once (tcp and one other mode, the others in turn), their lidars' phase set by the block.

Per block (bench/block_verdict.py block_plan): tcp's robots' lidars start at one instant T
(robot k k/robots of a scan period later), the other fleet's `--phase-offset-ms` after T
or before it, the sign and which fleet's processes start first going through
PHASE_CYCLE; both fleets stop at T + --duration. A block's figure is the p99 (and p50) of
each fleet's registrations captured in the common steady state (SETTLE_S after the last
first ack of both fleets, to the stop), and its ratio other / tcp; the verdict is over
blocks (bench/block_verdict.py: stratified bootstrap, 90 %), and stands only when the A/A
pair (tcp_twin) of the same design is tight: run `--modes tcp,tcp_twin,secure` (A/A and
A/B blocks alternating in one run) or give the A/A run's JSON beside the other's to

    python3 -m bench.latency_phased RUN.json [RUN.json ...]

which pools the blocks of several phased runs (a mode's blocks slowed alike only: a slowed
run's A/A pair may come from another run) and prints the verdicts again as one JSON line.
`--first-block K` continues the plan at block K (a run split into several commands keeps
every mode's cycle whole). Each block's `ready_lag_max_s` is its latest agent's readiness
after T (> 0: that agent missed its first scans, which it then works off; the phase holds,
the capture instants being T's), and the steady state starts only once every agent keeps
up (steady_from); `steady_s` is its length.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.block_verdict import (
    block_plan,
    block_ratios,
    mode_verdicts,
)
from bench.latency_windows import timelines
from bench.secure_pairs import PLAIN, SECURE, TARGET_COST, measurement_lock
from bench.secure_routers import TCP_TWIN

DEFAULT_PHASE_OFFSET_MS = 3.0  # [ms] about an agent's match: the other fleet just behind
DEFAULT_BLOCKS = 8


def steady_from(outs: dict[str, Path], settle_s: float, period_s: float) -> float | None:
    """The block's steady state's start [s, Unix time]: settle_s after the last agent's first
    ack of a registration it put within period_s of its capture (an agent ready after its
    planned first scan first works off the scans it missed, each put late); None when an
    agent of the block never kept up."""
    firsts = []
    for out in outs.values():
        tl = timelines(out)
        if not tl:
            return None
        for t in tl:
            on_time = [ack for _seq, capture, put, ack in t if put - capture <= period_s]
            if not on_time:
                return None
            firsts.append(on_time[0])
    return max(firsts) + settle_s


def block_samples(outs: dict[str, Path], stop_at: float, settle_s: float,
                  period_s: float) -> dict[str, list[float]]:
    """Per mode, capture -> ack [ms] of its registrations captured in the block's steady
    state (steady_from, to stop_at [s, Unix time])."""
    start = steady_from(outs, settle_s, period_s)
    if start is None:
        return {mode: [] for mode in outs}
    return {mode: [1e3 * (ack - capture) for t in timelines(out)
                   for _seq, capture, _put, ack in t if start <= capture < stop_at]
            for mode, out in outs.items()}


def ready_lag_max(outs: dict[str, Path]) -> float | None:
    """The latest agent's readiness after its first planned scan instant [s] (< 0: all early)."""
    lags = [json.loads(p.read_text()).get("source", {}).get("ready_lag_s")
            for out in outs.values() for p in sorted((out / "agents").glob("agent_*.json"))]
    lags = [v for v in lags if v is not None]
    return max(lags) if lags else None


def verdicts(blocks: list[dict], modes: list[str], target: float = TARGET_COST) -> dict:
    """Per mode beside tcp its blocks' p99 and p50 summaries and its verdict, the A/A pair's
    p99 deciding whether any verdict stands; `within_target` the secure mode's."""
    out = mode_verdicts(blocks, modes, PLAIN, TCP_TWIN, target)
    if SECURE in out["decided"]:
        out["within_target"] = out["decided"][SECURE]["verdict"]
    return out


def run_phased(args) -> int:
    """The phased blocks of `bench.latency --secure --concurrent --phased`; one JSON line."""
    from bench.latency_secure import (
        CONCURRENT_START_ALLOWANCE_S,
        SCAN_PERIOD_S,
        SETTLE_S,
        cache_kernels,
        host_cpu_jiffies,
        parse_modes,
        run_both_at_once,
        steal_percent,
    )
    from mrmap.deploy.certs import create_fleet

    modes = parse_modes(args.modes)
    root = args.out or Path(tempfile.mkdtemp(prefix="mrmap_latency_phased_"))
    certs = root / "certs"
    create_fleet(certs, [f"r{k}" for k in range(args.robots)])
    cache_kernels(args, root)  # no child compiles while the others run
    offset_s = args.phase_offset_ms / 1e3
    slow_mode = getattr(args, "slow_mode", None)
    whole_before = host_cpu_jiffies()
    blocks: list[dict] = []
    for k in range(args.first_block, args.first_block + args.blocks):
        plan = block_plan(k, modes[1:])
        mode = plan["mode"]
        order = (mode, PLAIN) if plan["other_first"] else (PLAIN, mode)
        outs = {m: root / f"block{k}_{m}" for m in order}
        with measurement_lock(getattr(args, "lock", None)) as load_before:
            jiffies_before = host_cpu_jiffies()
            start = time.time() + CONCURRENT_START_ALLOWANCE_S
            start_at = {PLAIN: start, mode: start + plan["offset_sign"] * offset_s}
            stop_at = start + args.duration
            reports = run_both_at_once(args, certs, outs, stop_at, start_at)
            steal = steal_percent(jiffies_before, host_cpu_jiffies())
            load_after = round(os.getloadavg()[0], 2)
        samples = block_samples(outs, stop_at, SETTLE_S, SCAN_PERIOD_S)
        start_steady = steady_from(outs, SETTLE_S, SCAN_PERIOD_S)
        block = {"block": k, **plan, "first": order[0],
                 "steady_s": None if start_steady is None else round(stop_at - start_steady, 2),
                 "offset_ms": round(plan["offset_sign"] * args.phase_offset_ms, 3),
                 "slowed_ms": args.slow_ms if mode == slow_mode else 0.0,
                 **block_ratios(samples[PLAIN], samples[mode]),
                 "samples": {m: len(s) for m, s in samples.items()},
                 "registered_total": {m: r.get("registered_total") for m, r in reports.items()},
                 "ready_lag_max_s": ready_lag_max(outs),
                 "steal_percent": steal, "load_avg_1min": [load_before, load_after]}
        print(json.dumps(block), file=sys.stderr, flush=True)
        blocks.append(block)
    result = {"bench": "latency", "compare": "secure", "design": "phased",
              "modes": list(modes), "robots": args.robots, "duration_s": args.duration,
              "blocks_planned": args.blocks, "first_block": args.first_block,
              "phase_offset_ms": args.phase_offset_ms,
              "loop_closure": getattr(args, "loop_closure", True), "target_cost": TARGET_COST,
              "steady_after_last_first_ack_s": SETTLE_S, "blocks": blocks,
              **verdicts(blocks, list(modes)),
              "steal_percent": steal_percent(whole_before, host_cpu_jiffies()),
              "load_avg_1min": round(os.getloadavg()[0], 2), "out": str(root)}
    if slow_mode:
        result["slowed"] = {"mode": slow_mode, "delay_ms_each_way": args.slow_ms}
    print(json.dumps(result))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="the verdicts over several phased runs' blocks")
    p.add_argument("runs", nargs="+", type=Path, help="files holding a phased run's JSON line")
    args = p.parse_args(argv)
    from bench.secure_merge import last_json

    try:
        results = [last_json(path) for path in args.runs]
        if any(r.get("design") != "phased" for r in results):
            raise ValueError("runs of bench.latency --secure --concurrent --phased only")
        blocks = [b for r in results for b in r["blocks"]]
        for mode in {b["mode"] for b in blocks}:
            if len({b.get("slowed_ms", 0.0) for b in blocks if b["mode"] == mode}) > 1:
                raise ValueError(f"{mode}'s blocks slowed differently (--slow-ms): "
                                 "no common verdict")
        modes = sorted({m for r in results for m in r["modes"]}, key=lambda m: m != PLAIN)
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"bench.latency_phased: {e}") from None
    print(json.dumps({"runs": len(results), "blocks": len(blocks),
                      "steal_percent": [r.get("steal_percent") for r in results],
                      **verdicts(blocks, modes)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
