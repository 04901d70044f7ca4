"""End-to-end latency of the distributed system: a scan captured by an agent -> registered
by the center -> its changed tiles and the ack back at that agent, p50 / p99 [ms].

    python3 -m bench.latency [--duration 30] [--robots 3] [--fast] [--source sim|ros2]
        [--fleets ros2,zenoh]
    python3 -m bench.latency --secure [--pairs 8] [--duration 20] [--modes tcp,secure]
        [--concurrent [--window 10]] [--slow-mode MODE --slow-ms D] [--lock FILE]  # tcp vs --secure
    python3 -m bench.latency --secure --concurrent --phased [--blocks 8] [--duration 20] \
        [--modes tcp,tcp_twin,secure] [--phase-offset-ms 3]  # blocks of set phase, an A/A beside

Runs the real thing (`mrmap center` + N `mrmap agent` processes over Zenoh on loopback,
office_maze, scans at 40 Hz paced to real time, each agent simulating its own body). The
center publishes a registration's tiles before its ack on the same session, so the ack's
arrival at the agent is when the tiles are there too (a tile published < 1/20 s before is
held back by the center's rate limit and arrives later; that extra delay is not in this
figure). Also reports the center-side figure (capture -> applied), per robot the part after
the agent's own matching (`ack_rtt_ms`: registration published -> its ack back), and the
machine's load average (the machine is shared: the tail counts other processes' turns).
`stages_ms`: each registration's capture -> ack split into stages (bench/latency_stages.py:
the agent's matching, the link in, the center's queue, apply, tiles, WAL sync, acks, the link
back), p50 / p99 and their mean over the run's slowest 1 %. Prints one JSON line last.
Measures only; asserts nothing.

Paced runs end together (bench/fleet_stop.py): each agent's sensor starts when the agent is
ready, as in a demo, and every one stops at one instant, START_ALLOWANCE_S + --duration
after the launch (numba's caches are made complete first, so no compile eats into it);
every process stays up a second after the stop, and only registrations captured before it
count: the closing of one agent is not in another's figure (`p50_all_ms` / `p99_all_ms`:
every sample, as before the rule). Per robot `sensed_s` says how long it sensed (at least
--duration when the fleet was up within the allowance).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

# the fleet's start-up before its sensors run, from warm caches: the center, the lead agent,
# then the others once it is up (deploy/agent_starts.py), each with its map query: 3-12 s
# on a loaded 2-core machine; a robot ready later senses less than --duration
START_ALLOWANCE_S = 8.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=30.0, help="simulated (= wall) seconds")
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fast", action="store_true", help="not paced (agents wait for acks)")
    p.add_argument("--fleet-bodies", action="store_true",
                   help="every agent simulates the whole fleet (the demo's default); default: "
                        "its own body only, as a robot runs only its own sensors")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--no-loop-closure", dest="loop_closure", action="store_false",
                   help="sim and --secure: the center without its pose graph (what loop "
                        "closure costs)")
    p.add_argument("--source", choices=("sim", "ros2"), default="sim",
                   help="sim: agents simulating their robots (default); ros2: ROS 2 drivers "
                        "on rmw_zenoh against msgpack drivers, side by side "
                        "(bench/driver_latency.py)")
    p.add_argument("--fleets", default="ros2,zenoh",
                   help="with --source ros2: the driver fleets to run, one after the other "
                        "(ros2, zenoh or both: ros2,zenoh, the default, gives their ratio)")
    p.add_argument("--ros2-bridge", choices=("fleet", "both", "none"), default="fleet",
                   help="with --source ros2: whose center runs --ros2 (the ROS 2 bridge): the "
                        "ROS 2 fleet's (default), both fleets' or none (isolates its cost)")
    p.add_argument("--drop-late", type=float, default=0.025, metavar="S",
                   help="with --source ros2: the agents' --drop-late (default one scan "
                        "period; 0: every scan, however late)")

    p.add_argument("--secure", action="store_true",
                   help="plain tcp against --secure, same router topology, side by side "
                        "(bench/latency_secure.py)")
    p.add_argument("--rounds", type=int, default=4, help="with --secure: pairs of runs")
    p.add_argument("--pairs", type=int, default=None,
                   help="with --secure: pairs (blocks) of runs, alternating (same as --rounds)")
    p.add_argument("--modes", default="tcp,secure",
                   help="with --secure: the router variants of each block, tcp among them "
                        "(tcp, tcp_acl, tls, secure, tcp_twin; bench/secure_routers.py)")
    p.add_argument("--lock", default=None, metavar="FILE",
                   help="with --secure: hold an flock on FILE during each block's runs")
    p.add_argument("--concurrent", action="store_true",
                   help="with --secure: both modes of a round at the same time, one stop; "
                        "the verdict from their common windows (bench/latency_windows.py)")
    p.add_argument("--window", type=float, default=5.0, metavar="S",
                   help="with --secure --concurrent: the windows' length [s] (default 5)")
    p.add_argument("--phased", action="store_true",
                   help="with --secure --concurrent: many short blocks, the fleets' lidar "
                        "phase set apart by the block and swapped with the start order, the "
                        "verdict over blocks beside an A/A pair (bench/latency_phased.py)")
    p.add_argument("--blocks", type=int, default=8, metavar="N",
                   help="with --phased: blocks (each tcp and one other mode, in turn; "
                        "default 8)")
    p.add_argument("--first-block", type=int, default=0, metavar="K",
                   help="with --phased: start the plan at block K (a run continued in a "
                        "further command keeps each mode's phase cycle whole)")
    p.add_argument("--phase-offset-ms", type=float, default=3.0, metavar="MS",
                   help="with --phased: the other fleet's lidars this far after (or, every "
                        "other block of a mode, before) tcp's [ms] (default 3)")
    p.add_argument("--slow-mode", default=None, metavar="MODE",
                   help="with --secure: MODE's router behind a delay relay (the check that "
                        "a cost shows as a miss; bench/delay_relay.py)")
    p.add_argument("--slow-ms", type=float, default=2.0, metavar="D",
                   help="with --slow-mode: the delay per link each way [ms] (default 2)")
    args = p.parse_args(argv)
    if args.secure and args.slow_mode is not None and args.slow_mode not in args.modes.split(","):
        p.exit(2, f"bench.latency: --slow-mode {args.slow_mode!r}: give one of --modes "
                  f"({args.modes})\n")
    if args.secure and args.concurrent and args.window <= 0:
        p.exit(2, "bench.latency: --window must be > 0 seconds\n")
    if args.phased and (not (args.secure and args.concurrent) or args.fast):
        p.exit(2, "bench.latency: --phased needs --secure --concurrent, paced (no --fast)\n")
    if args.phased and (args.blocks < 1 or args.first_block < 0
                        or not 0 <= args.phase_offset_ms < 25.0):
        p.exit(2, "bench.latency: --blocks must be >= 1, --first-block >= 0 and "
                  "--phase-offset-ms within 0-25 (one scan period)\n")
    if args.secure:
        if not __package__:  # run as a file: `bench` lives in the repository root
            sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        if args.phased:
            from bench.latency_phased import run_phased

            return run_phased(args)
        from bench.latency_secure import compare_secure

        return compare_secure(args)
    if args.source == "ros2":
        if not __package__:  # run as a file: `bench` lives in the repository root
            sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from bench.driver_latency import main as driver_main

        return driver_main(args)

    if not __package__:  # run as a file: `bench` lives in the repository root
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import numpy as np

    from bench.fleet_stop import latencies_before, plan_stop, sensing_windows
    from bench.latency_stages import joined_stages, stage_summary
    from mrmap.deploy.demo_config import mapping_config
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import run_distributed_demo
    from mrmap.deploy.kernels import kernels_cached, prepare_kernels

    out = args.out or Path(tempfile.mkdtemp(prefix="mrmap_latency_"))
    # paced: the agents' sim duration reaches past the stop, which ends them
    opts = DemoOptions(robots=args.robots, seed=args.seed, fast=args.fast, out=out,
                       duration=args.duration + (0.0 if args.fast else START_ALLOWANCE_S),
                       progress=False, loop_closure=None if args.loop_closure else False)
    stop_at, extra = None, ()
    if not args.fast:
        if not kernels_cached(opts, mapping_config(opts)):
            prepare_kernels(opts, mapping_config(opts), lambda line: print(line, file=sys.stderr),
                            args.fleet_bodies)
        stop_at = plan_stop(out, START_ALLOWANCE_S, args.duration)
        extra = ("--stop-at", f"{stop_at:.4f}")
    report = run_distributed_demo(opts, fleet_bodies=args.fleet_bodies, agent_extra=extra)
    summaries = [json.loads(p.read_text()) for p in sorted((out / "agents").glob("agent_*.json"))]
    lat = np.asarray(latencies_before(summaries, stop_at))
    lat = {"p50": float(np.percentile(lat, 50)) if lat.size else None,
           "p99": float(np.percentile(lat, 99)) if lat.size else None, "samples": int(lat.size)}
    center = report.get("center", {})
    ack_rtt = {}
    for summary in summaries:
        rtt = summary.get("ack_rtt_ms", {})
        ack_rtt[summary["robot_id"]] = {k: round(rtt[k], 2) for k in ("p50", "p99") if k in rtt}
    whole = report["latency_ms"]  # every sample, the closing included (the old figure)
    print(json.dumps({"p50_ms": lat["p50"], "p99_ms": lat["p99"], "samples": lat["samples"],
                      "p50_all_ms": whole["p50"], "p99_all_ms": whole["p99"],
                      "samples_all": whole["samples"],
                      "sensed_s": sensing_windows(summaries, stop_at),
                      "target_p99_ms": 25.0, "robots": args.robots, "rate_hz": 40,
                      "loop_closure": args.loop_closure,
                      "center_p50_ms": center.get("latency_p50_ms"),
                      "center_p99_ms": center.get("latency_p99_ms"),
                      "ack_rtt_ms": ack_rtt, "load_avg_1min": os.getloadavg()[0],
                      "registered_total": report.get("registered_total"),
                      "avg_grid_distance_m": report.get("avg_grid_distance_m"),
                      "stages_ms": stage_summary(joined_stages(out)),
                      "out": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
