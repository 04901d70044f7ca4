"""`python3 -m bench.latency --secure [--pairs 8] [--duration 20] [--modes tcp,secure]`: the
latency demo over plain tcp and over `--secure`, side by side in one run (bench/secure_pairs.py:
same router topology, pairs alternating their order, the median of the per-pair ratios with
its sign-test bound, and the verdict from that bound).

Per mode and pair: capture -> applied -> tiles back at the agent, p50 / p99 [ms] over the
agents' registrations, and the slowest agent's registration -> ack round trip p99
(`ack_rtt_p99_ms`, the part after the agent's own matching). Only the steady state counts:
registrations captured SETTLE_S after the last agent's first ack (the fleet's start-up left
out in every mode; every agent starts at once here, not the demo's lead first, so that
window spans nearly the whole run of each); `p99_first_out_ms` is the
earlier figure, each agent's first WARMUP_REGISTRATIONS left out, and `p99_all_ms` every
registration of the run (nothing left out), both beside it. p99 of one run is the
few slowest of some hundred registrations, i.e. the worst scheduler stalls of a loaded
machine; the pooled p99 (every pair's samples together) is steadier only while the load is,
so the verdict rests on the per-pair ratios.

`--modes tcp,tcp_acl,tls,secure` (bench/secure_routers.py): more router variants in each
block, the order rotating from block to block, each one's ratios against tcp of its own
block: which of TLS and the access control costs. `--lock FILE`: hold an flock on FILE for
each block's runs only (a machine shared by several benchmarks measures one at a time).

`--concurrent`: each block runs its fleets at the same time (each in a process of its
own, on its own port) instead of one after the other, so all see the same load from other
jobs; they then share the cores with each other too, which on a saturated machine dilutes
the difference (on a machine with room for both they do not compete). Every agent of a
block stops at one planned instant (bench/fleet_stop.py), and the verdict comes from the
block's common steady state cut into `--window` seconds, each window a pair
(bench/latency_windows.py: the median of the windows' p99 ratios with its sign-test bound;
the pooled p99 ratio with a paired bootstrap over the windows beside): e.g. `--concurrent
--pairs 2 --duration 240 --no-loop-closure` (~9.5 minutes) gives ~90 windows of 5 s (with
loop closure, a long run's tail is its re-renders, the same work in both modes).

`--concurrent --phased` (bench/latency_phased.py): many short blocks whose fleets' lidar
phase the block sets, the verdict over blocks beside an A/A pair.

`--slow-mode MODE --slow-ms D` (the check that a cost shows): MODE's router sits behind
bench/delay_relay.py, every link into it D ms longer each way (about 4 D per registration).
Each block's host steal (the hypervisor's share of /proc/stat over the block) is beside it.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.latency_windows import (
    DEFAULT_WINDOW_S,
    block_windows,
    joint_verdict,
    per_window_ratios,
    window_median_ratio,
    windowed_ratio,
)
from bench.secure_pairs import (
    PLAIN,
    SECURE,
    TARGET_COST,
    measurement_lock,
    order_split,
    ratio_summary,
    round_order,
)
from bench.secure_routers import VARIANTS, clients_secure, router_argv
from mrmap.sim2d.config import LidarConfig

WARMUP_REGISTRATIONS = 5  # per agent, left out in both modes (the earlier warm-up)
SETTLE_S = 1.0  # [s] after the last agent's first ack: its first tiles and routes are in
# [s] a concurrent block's start-up before the planned stop's duration begins (two fleets
# starting at once from warm caches: 5-12 s on the loaded 2-core machine); a later start
# only shortens the windows
CONCURRENT_START_ALLOWANCE_S = 12.0
SCAN_PERIOD_S = 1.0 / LidarConfig().rate_hz  # [s] the agents' simulated lidar


def host_cpu_jiffies() -> tuple[int, int]:
    """(steal, total) of /proc/stat's cpu line [jiffies]; (0, 0) where there is none."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return 0, 0
    return fields[7], sum(fields)


def steal_percent(before: tuple[int, int], after: tuple[int, int]) -> float | None:
    """The hypervisor's share [%] of the host's CPU time between two host_cpu_jiffies()."""
    total = after[1] - before[1]
    return round(100.0 * (after[0] - before[0]) / total, 2) if total > 0 else None


def _agent_samples(out: Path) -> list[float]:
    """Capture -> ack latencies [ms] of every agent of a run in steady state: registrations
    captured SETTLE_S after the last agent's first ack. Why: a fleet's start (processes
    loading kernels, sessions opening, the first tiles, the center's loop-closure warm-up)
    is a transient no two runs place alike, and the target is a running fleet's latency."""
    timelines = [json.loads(p.read_text()).get("registration_timeline", [])
                 for p in sorted((out / "agents").glob("agent_*.json"))]
    timelines = [t for t in timelines if t]
    if not timelines:
        return []
    steady_from = max(t[0][3] for t in timelines) + SETTLE_S  # rows: seq, capture, put, ack
    return [(ack - capture) * 1e3 for t in timelines for _, capture, _, ack in t
            if capture >= steady_from]


def _agent_samples_first_out(out: Path, first: int = WARMUP_REGISTRATIONS) -> list[float]:
    """The same latencies with only each agent's first `first` left out (WARMUP_REGISTRATIONS:
    the figure of sessions 8-10, start-up transient included; 0: the whole run)."""
    latency: list[float] = []
    for path in sorted((out / "agents").glob("agent_*.json")):
        summary = json.loads(path.read_text())
        latency += summary.get("latency_samples_ms", [])[first:]
    return latency


def _percentiles(samples: list[float]) -> dict:
    if not samples:
        return {"p50_ms": None, "p99_ms": None, "samples": 0}
    p50, p99 = np.percentile(np.asarray(samples, dtype=np.float64), [50, 99])
    return {"p50_ms": round(float(p50), 3), "p99_ms": round(float(p99), 3),
            "samples": len(samples)}


def delayed_router_argv(mode: str, certs: Path, port: int, work: Path,
                        delay_ms: float) -> list[str]:
    """Mode's router on a port of its own behind bench/delay_relay.py on `port`: every link
    into it delay_ms longer each way (the fleet made slower on purpose)."""
    from mrmap.deploy.distributed import cli_argv, free_port

    inner = free_port()
    argv = router_argv(mode, certs, inner, work)
    if argv is None:  # the two `mrmap router` variants, as deploy/secure_demo.py runs them
        secure = ("--secure", str(certs)) if clients_secure(mode) else ()
        argv = cli_argv("router", *secure, "--listen", f"tcp/127.0.0.1:{inner}")
    relay = Path(__file__).with_name("delay_relay.py")
    return [sys.executable, str(relay), "--listen-port", str(port), "--to-port", str(inner),
            "--delay-ms", str(delay_ms), "--", *argv]


def run_one(args, mode: str, certs: Path, out: Path, stop_at: float | None = None,
            slow_ms: float = 0.0, start_at: float | None = None) -> dict:
    """One latency demo behind a router of variant `mode` (bench/secure_routers.py: tcp,
    tcp_acl, tls, secure); its report. stop_at [s, Unix time]: every agent's sensor stops
    then (bench/fleet_stop.py; the agents simulate until past it). slow_ms > 0: the router
    behind bench/delay_relay.py. start_at [s, Unix time]: robot 0's first scan instant, the
    others' k/robots of a scan period later (bench/block_verdict.py fleet_starts: a phased
    block sets the fleets' phase); None: each agent's sensor starts when it is ready."""
    from bench.block_verdict import fleet_starts
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import free_port, run_distributed_demo

    port = free_port()
    if slow_ms > 0:
        argv = delayed_router_argv(mode, certs, port, out / "router", slow_ms)
    else:
        argv = router_argv(mode, certs, port, out / "router")
    duration, extra = args.duration, ()
    if stop_at is not None:
        from bench.fleet_stop import STOP_FILE

        out.mkdir(parents=True, exist_ok=True)
        (out / STOP_FILE).write_text(json.dumps({"stop_at": stop_at}))
        duration = max(1.0, stop_at - time.time()) + 5.0  # the sim reaches past the stop
        extra = ("--stop-at", f"{stop_at:.4f}")
    opts = DemoOptions(robots=args.robots, duration=duration, seed=args.seed,
                       fast=args.fast, out=out, progress=False,
                       secure=certs if clients_secure(mode) else None,
                       loop_closure=None if getattr(args, "loop_closure", True) else False)
    # every agent at once (not the demo's lead first): one start-up transient at the run's
    # beginning, so the steady state measured spans nearly the whole run of every agent
    starts = None if start_at is None else fleet_starts(start_at, args.robots, SCAN_PERIOD_S)
    return run_distributed_demo(opts, agent_extra=extra, fleet_bodies=args.fleet_bodies,
                                port=port, router=True if argv is None else argv,
                                lead_agent_first=False, start_at=starts)


def run_both_at_once(args, certs: Path, outs: dict[str, Path], stop_at: float | None = None,
                     start_at: dict[str, float] | None = None) -> dict[str, dict]:
    """Every mode's demo of a block at the same time, each in a child process, started in
    outs' order; reports. start_at: per mode its fleet's lidar start [s, Unix time]."""
    import subprocess

    procs = {}
    for mode, out in outs.items():
        argv = [sys.executable, str(Path(__file__).resolve()), "--one", mode, "--certs",
                str(certs), "--out", str(out), "--duration", str(args.duration),
                "--robots", str(args.robots), "--seed", str(args.seed)]
        argv += ["--fleet-bodies"] if args.fleet_bodies else []
        argv += ["--fast"] if args.fast else []
        argv += ["--stop-at", f"{stop_at:.4f}"] if stop_at is not None else []
        argv += [] if getattr(args, "loop_closure", True) else ["--no-loop-closure"]
        argv += ["--start-at", f"{start_at[mode]:.4f}"] if start_at else []
        if mode == getattr(args, "slow_mode", None):
            argv += ["--slow-ms", str(args.slow_ms)]
        out.mkdir(parents=True, exist_ok=True)
        procs[mode] = subprocess.Popen(argv, stdout=(out / "run.json").open("w"),
                                       stderr=(out / "run.log").open("w"))
    reports = {}
    for mode, proc in procs.items():
        proc.wait(timeout=args.duration * 3 + 600)
        lines = (outs[mode] / "run.json").read_text().strip().splitlines()
        reports[mode] = json.loads(lines[-1]) if lines else {"error": f"exit {proc.returncode}"}
    return reports


def _agent_figures(out: Path) -> dict:
    """The agents' own tails of a run, each the slowest agent's p99 [ms]: registration put ->
    ack (`ack_rtt`: the links, the router and the center), capture -> put (`capture_to_put`:
    the agent behind its sensor) and one scan's work in the agent loop (`work`)."""
    summaries = [json.loads(p.read_text()) for p in sorted((out / "agents").glob("agent_*.json"))]
    figures = {}
    for name, get in (("ack_rtt_p99_ms", lambda s: s.get("ack_rtt_ms", {}).get("p99")),
                      ("capture_to_put_p99_ms",
                       lambda s: s.get("capture_to_put_ms", {}).get("p99")),
                      ("agent_work_p99_ms",
                       lambda s: s.get("source", {}).get("work_ms", {}).get("p99"))):
        values = [v for v in map(get, summaries) if v is not None]
        figures[name] = round(max(values), 3) if values else None
    return figures


def _stages(out: Path) -> dict:
    """Per stage of capture -> ack (bench/latency_stages.py) its p50, p99 and mean over the
    run's slowest 1 % [ms]: where a mode's tail differs."""
    from bench.latency_stages import STAGES, joined_stages, stage_summary

    summary = stage_summary(joined_stages(out))
    return {s: [summary[s]["p50"], summary[s]["p99"], summary[s]["tail_mean"]]
            for s in STAGES if s in summary}


def parse_modes(text: str, bench: str = "bench.latency") -> tuple[str, ...]:
    """`--modes tcp,secure` -> the modes, the plain one first (every ratio is against it)."""
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in modes if m not in VARIANTS]
    if unknown or PLAIN not in modes or len(set(modes)) != len(modes) or len(modes) < 2:
        raise SystemExit(f"{bench}: --modes {text!r}: give {PLAIN} and at least one of "
                         f"{', '.join(v for v in VARIANTS if v != PLAIN)}, each once")
    return (PLAIN, *(m for m in modes if m != PLAIN))


def compare_secure(args) -> int:
    from mrmap.deploy.certs import create_fleet

    modes = parse_modes(getattr(args, "modes", f"{PLAIN},{SECURE}"))
    pairs = args.pairs if getattr(args, "pairs", None) else args.rounds
    root = args.out or Path(tempfile.mkdtemp(prefix="mrmap_latency_secure_"))
    certs = root / "certs"
    create_fleet(certs, [f"r{k}" for k in range(args.robots)])
    if args.concurrent and not args.fast:
        cache_kernels(args, root)  # no child compiles while the others run
    slow_mode = getattr(args, "slow_mode", None)
    slow_ms = float(getattr(args, "slow_ms", 0.0) or 0.0)
    window_s = float(getattr(args, "window", None) or DEFAULT_WINDOW_S)
    runs: list[dict] = []
    samples: dict[str, list[float]] = {mode: [] for mode in modes}
    windows: list[dict[str, list[float]]] = []
    for k in range(pairs):
        order = round_order(k, modes)
        outs = {mode: root / f"pair{k}_{mode}" for mode in order}
        with measurement_lock(getattr(args, "lock", None)) as load_before:
            jiffies_before = host_cpu_jiffies()
            if args.concurrent:
                stop_at = None if args.fast else \
                    time.time() + CONCURRENT_START_ALLOWANCE_S + args.duration
                reports = run_both_at_once(args, certs, outs, stop_at)
            else:
                reports = {mode: run_one(args, mode, certs, out,
                                         slow_ms=slow_ms if mode == slow_mode else 0.0)
                           for mode, out in outs.items()}
            load_after = round(os.getloadavg()[0], 2)
            steal = steal_percent(jiffies_before, host_cpu_jiffies())
        if args.concurrent and stop_at is not None:
            block = block_windows(outs, stop_at, window_s, SETTLE_S)
            windows += block
            print(json.dumps({"pair": k, "windows": len(block), "steal_percent": steal,
                              "p99_window_ratios": {
                                  m: per_window_ratios(block, PLAIN, m) for m in modes[1:]}}),
                  file=sys.stderr, flush=True)
        for place, (mode, out) in enumerate(outs.items()):
            latency = _agent_samples(out)
            samples[mode] += latency
            first_out = _percentiles(_agent_samples_first_out(out))
            whole = _percentiles(_agent_samples_first_out(out, 0))
            run = {"pair": k, "mode": mode, "place": place, **_percentiles(latency),
                   "p99_first_out_ms": first_out["p99_ms"],
                   "samples_first_out": first_out["samples"],
                   "p99_all_ms": whole["p99_ms"], "samples_all": whole["samples"],
                   **_agent_figures(out),
                   "registered_total": reports[mode].get("registered_total"),
                   "load_avg_1min": [load_before, load_after], "steal_percent": steal,
                   "slowed_ms": slow_ms if mode == slow_mode else 0.0,
                   "stages_ms": _stages(out)}
            print(json.dumps(run), file=sys.stderr, flush=True)
            runs.append(run)

    def per_pair(mode: str, key: str) -> list[float | None]:
        return [next(r[key] for r in runs if r["pair"] == k and r["mode"] == mode)
                for k in range(pairs)]

    pooled = {mode: _percentiles(samples[mode]) for mode in modes}
    result = {"bench": "latency", "compare": "secure", "modes": list(modes),
              "robots": args.robots, "concurrent": bool(args.concurrent),
              "loop_closure": getattr(args, "loop_closure", True),
              "duration_s": args.duration, "pairs": pairs, "target_cost": TARGET_COST,
              "steady_after_last_first_ack_s": SETTLE_S,
              "warmup_registrations_left_out_first_out": WARMUP_REGISTRATIONS,
              "pooled": pooled, "runs": runs}
    for mode in modes[1:]:
        figures = {}
        for key in ("p50_ms", "p99_ms", "p99_first_out_ms", "p99_all_ms", "ack_rtt_p99_ms",
                    "capture_to_put_p99_ms", "agent_work_p99_ms"):
            pooled_key = pooled if key in ("p50_ms", "p99_ms") else None
            figures[key] = ratio_summary(
                per_pair(PLAIN, key), per_pair(mode, key), True,
                pooled_key[PLAIN][key] if pooled_key else None,
                pooled_key[mode][key] if pooled_key else None)
        if mode == SECURE:
            result.update(figures)
        else:
            result[mode] = figures
    if windows:  # concurrent blocks: the windows' median and their pooled p99 decide
        result["window_s"] = window_s
        result["windowed"] = {mode: {f"p{q}": {
            "median_of_windows": window_median_ratio(windows, PLAIN, mode, q),
            "pooled": windowed_ratio(windows, PLAIN, mode, q)} for q in (50, 99)}
            for mode in modes[1:]}
    if slow_mode:
        result["slowed"] = {"mode": slow_mode, "delay_ms_each_way": slow_ms}
    if SECURE in modes:
        result["within_target"] = \
            joint_verdict(*(f["verdict"] for f in result["windowed"][SECURE]["p99"].values())) \
            if windows else result["p99_ms"]["verdict"]
        if len(modes) == 2:  # which mode ran first: pairs alternate
            result["p99_ms"]["by_first"] = order_split(
                per_pair(PLAIN, "p99_ms"), per_pair(SECURE, "p99_ms"),
                [place == 0 for place in per_pair(SECURE, "place")])
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)
    result["out"] = str(root)
    print(json.dumps(result))
    return 0


def cache_kernels(args, root: Path) -> None:
    """Make numba's cache complete for the fleets' kernels before any block starts."""
    from mrmap.deploy.demo_config import mapping_config
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.kernels import kernels_cached, prepare_kernels

    opts = DemoOptions(robots=args.robots, seed=args.seed, out=root / "kernels",
                       progress=False)
    if not kernels_cached(opts, mapping_config(opts)):
        prepare_kernels(opts, mapping_config(opts), lambda line: print(line, file=sys.stderr),
                        args.fleet_bodies)


def main(argv=None) -> int:
    """The --concurrent child: one mode's demo, its report as one JSON line."""
    import argparse

    p = argparse.ArgumentParser(description="one mode of bench.latency --secure")
    p.add_argument("--one", choices=VARIANTS, required=True)
    p.add_argument("--certs", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fleet-bodies", action="store_true")
    p.add_argument("--fast", action="store_true")
    p.add_argument("--stop-at", type=float, default=None)
    p.add_argument("--no-loop-closure", dest="loop_closure", action="store_false")
    p.add_argument("--slow-ms", type=float, default=0.0)
    p.add_argument("--start-at", type=float, default=None)
    args = p.parse_args(argv)
    report = run_one(args, args.one, args.certs, args.out, args.stop_at, args.slow_ms,
                     args.start_at)
    print(json.dumps({"registered_total": report.get("registered_total")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
