"""`python3 -m bench.capacity --secure [--rounds 3] [--max-robots 60]`: the capacity bench over
plain tcp and over `--secure`, side by side in one run (bench/secure_pairs.py: same router
topology, alternating order, per-round ratios and the verdict from their spread).

Per mode and round: the flood's applied rate [registrations/s], the center's and the
router's CPU per registration [us] during the flood (these hold however busy the machine
is: where TLS and the rules cost), and the most robots sustained at 40 Hz. The generator
opens one client session per robot in both modes (with robot k's certificate under
`--secure`, so the router checks each robot's own rules).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from bench.secure_pairs import PLAIN, SECURE, TARGET_COST, ratio_summary, round_order

# (figure, higher is worse)
FIGURES = (("registrations_per_s", False), ("center_cpu_us_per_registration", True),
           ("router_cpu_us_per_registration", True), ("max_robots_40hz", False))
DEFAULT_MAX_ROBOTS = 60  # a session and a certificate per robot: the ladder stops here


def compare_secure(args) -> int:
    from bench.capacity import measure
    from mrmap.deploy.certs import create_fleet

    max_robots = min(args.max_robots, DEFAULT_MAX_ROBOTS) if args.max_robots == 200 \
        else args.max_robots
    root = Path(tempfile.mkdtemp(prefix="mrmap_capacity_secure_"))
    certs = root / "certs"
    create_fleet(certs, [f"r{k}" for k in range(max_robots)])
    runs: list[dict] = []
    for k in range(args.rounds):
        for mode in round_order(k):
            r = measure(args.trial, max_robots, not args.same_start, "router",
                        certs if mode == SECURE else None)
            run = {"round": k, "mode": mode, **{f: r.get(f) for f, _ in FIGURES},
                   "load_avg_1min": round(os.getloadavg()[0], 2)}
            print(json.dumps(run), file=sys.stderr, flush=True)
            runs.append(run)

    def per_round(mode: str, key: str) -> list:
        return [next(r[key] for r in runs if r["round"] == k and r["mode"] == mode)
                for k in range(args.rounds)]

    result = {"bench": "capacity", "compare": "secure", "rounds": args.rounds,
              "trial_s": args.trial, "max_robots": max_robots, "target_cost": TARGET_COST}
    for figure, worse_up in FIGURES:
        result[figure] = ratio_summary(per_round(PLAIN, figure), per_round(SECURE, figure),
                                       worse_up)
    result["within_target"] = result["registrations_per_s"]["verdict"]
    result["runs"] = runs
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))
    return 0
