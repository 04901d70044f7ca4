"""`python3 -m bench.capacity --secure [--pairs 8] [--trial 4] [--max-robots 60]`: the capacity
bench over plain tcp and over `--secure`, side by side in one run (bench/secure_pairs.py: same
router topology, pairs alternating their order, the median of the per-pair ratios with its
sign-test bound, and the verdict from that bound).

Per mode and pair: the flood's applied rate [registrations/s], the center's and the
router's CPU per registration [us] during the flood (these hold however busy the machine
is: where TLS and the rules cost), and, unless `--max-robots 0` (the flood alone: short
pairs, many of them), the most robots sustained at 40 Hz. The generator opens one client
session per robot in both modes (with robot k's certificate under `--secure`, so the router
checks each robot's own rules). `--lock FILE`: hold an flock on FILE for each pair's runs.
`--modes tcp,tcp_acl,tls,secure`: more router variants per block (bench/secure_routers.py),
each against tcp of its own block.

The flood is FLOOD_COUNT_SECURE registrations (`--flood-count N`; 0: `--trial` seconds, the
earlier flood): the same registrations in both modes of a pair, so both centers do the same
RegisterScan and loop-closure work. A flood of fixed seconds publishes as many as the links
take meanwhile (16,630-30,180 in 2 s, results.md 2026-12-21 03:23), and with loop closure a
center's CPU per registration grows with the graph it closes loops in, so the two modes'
centers did different work.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from bench.latency_secure import parse_modes
from bench.secure_pairs import (
    PLAIN,
    SECURE,
    TARGET_COST,
    measurement_lock,
    order_split,
    ratio_summary,
    round_order,
)
from bench.secure_routers import TCP_ACL, TLS_ONLY, clients_secure

# (figure, higher is worse)
FIGURES = (("registrations_per_s", False), ("center_cpu_us_per_registration", True),
           ("router_cpu_us_per_registration", True), ("generator_cpu_us_per_registration", True),
           ("max_robots_40hz", False))
DEFAULT_MAX_ROBOTS = 60  # a session and a certificate per robot: the ladder stops here
FLOOD_COUNT_SECURE = 10_000  # registrations per flood, 1,000 per robot (a few s to apply)


def compare_secure(args) -> int:
    from bench.capacity import FLOOD_ROBOTS, measure
    from mrmap.deploy.certs import create_fleet

    max_robots = min(args.max_robots, DEFAULT_MAX_ROBOTS) if args.max_robots == 200 \
        else args.max_robots
    pairs = args.pairs if getattr(args, "pairs", None) else args.rounds
    figures = [(f, worse_up) for f, worse_up in FIGURES
               if max_robots > 0 or f != "max_robots_40hz"]
    root = Path(tempfile.mkdtemp(prefix="mrmap_capacity_secure_"))
    certs = root / "certs"
    fleet_size = max(max_robots, FLOOD_ROBOTS)
    create_fleet(certs, [f"r{k}" for k in range(fleet_size)])
    modes = parse_modes(getattr(args, "modes", f"{PLAIN},{SECURE}"), "bench.capacity")
    flood_count = getattr(args, "flood_count", None)
    flood_count = FLOOD_COUNT_SECURE if flood_count is None else (flood_count or None)
    runs: list[dict] = []
    for k in range(pairs):
        with measurement_lock(getattr(args, "lock", None)) as load_before:
            results = [(mode, measure(args.trial, max_robots, not args.same_start, "router",
                                      certs if clients_secure(mode) else None,
                                      mode if mode in (TLS_ONLY, TCP_ACL) else None, certs,
                                      getattr(args, "loop_closure", True), flood_count))
                       for mode in round_order(k, modes)]
            load_after = round(os.getloadavg()[0], 2)
        for place, (mode, r) in enumerate(results):
            run = {"pair": k, "mode": mode, "place": place,
                   **{f: r.get(f) for f, _ in figures},
                   "center_threads_us_per_registration":
                       r.get("center_threads_us_per_registration"),
                   "flood_published": r.get("flood", {}).get("published"),
                   "load_avg_1min": [load_before, load_after]}
            print(json.dumps(run), file=sys.stderr, flush=True)
            runs.append(run)

    def per_pair(mode: str, key: str) -> list:
        return [next(r[key] for r in runs if r["pair"] == k and r["mode"] == mode)
                for k in range(pairs)]

    result = {"bench": "capacity", "compare": "secure", "modes": list(modes), "pairs": pairs,
              "trial_s": args.trial, "max_robots": max_robots, "target_cost": TARGET_COST,
              "loop_closure": getattr(args, "loop_closure", True), "flood_count": flood_count}
    for mode in modes[1:]:
        summaries = {figure: ratio_summary(per_pair(PLAIN, figure), per_pair(mode, figure),
                                           worse_up)
                     for figure, worse_up in figures}
        if mode == SECURE:
            result.update(summaries)
        else:
            result[mode] = summaries
    if SECURE in modes:
        result["within_target"] = result["registrations_per_s"]["verdict"]
        if len(modes) == 2:  # which mode ran first: pairs alternate
            result["registrations_per_s"]["by_first"] = order_split(
                per_pair(PLAIN, "registrations_per_s"), per_pair(SECURE, "registrations_per_s"),
                [place == 0 for place in per_pair(SECURE, "place")])
    result["runs"] = runs
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))
    return 0
