"""Robots with an unknown start against the same run with known starts, side by side.

    python3 -m bench.unknown_start [--log intel.recon.clf.gz --relations intel.relations]
                                   [--split 3] [--max-scans N] [--no-demo]
                                   [--duration 120] [--out out/bench_unknown]
                                   [--distributed] [--no-replay]

1. The serial replay of the log cut into --split robots, once with every start known (from
   the single-robot run, as `--split` does) and once with `--unknown-start` (r0 known, the
   others placed by the global search): the Kümmerle translational mean overall, within a
   robot and across robots (and across / within), every robot joined or not, after how many
   seconds of its stream, the global search's wall time.
2. `mrmap demo --serial --fast` on office_maze, 3 robots, --duration s, with and without
   `--unknown-start r1,r2`: avg grid distance, ATE, joined.
--distributed: both as processes (the center places the robots, center/joining.py) instead
of serially, the demo paced to real time; --no-replay: the demo only. Every unknown-start
robot's placement error against the truth (distributed demo) is in
`demo_unknown.placement_error_m`.
The last line is one JSON object; `meets` says which of issue 12's targets each reaches.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
TARGETS = {"split_trans_mean_m": 0.060, "split_across_vs_within": 1.3,
           "unknown_trans_mean_m": 0.080, "demo_unknown_avg_grid_distance_m": 0.03}


def _replay(log: Path, relations: Path, split: int, max_scans, out: Path, unknown: bool,
            serial: bool = True):
    from mrmap.deploy.replay import ReplayOptions, run_replay

    opts = ReplayOptions(log=log, relations=relations, split=split, serial=serial,
                         max_scans=max_scans, out=out, progress=False, unknown_start=unknown)
    t0 = time.perf_counter()
    report = run_replay(opts)
    wall = time.perf_counter() - t0
    overall, intra, inter = (report.get(k) or {} for k in
                             ("kummerle", "kummerle_intra", "kummerle_inter"))
    within, across = intra.get("trans_mean_m"), inter.get("trans_mean_m")
    joining = report.get("joining") or {}
    return {"trans_mean_m": overall.get("trans_mean_m"), "within_m": within,
            "across_m": across,
            "across_vs_within": across / within if within and across is not None else None,
            "joined": {rid: j["joined"] for rid, j in joining.items()},
            "joined_after_s": {rid: j["joined_after_s"] for rid, j in joining.items()},
            "placement_s": (report.get("loop_closure") or {}).get("placement_s"),
            "wall_s": wall}


def _demo(duration: float, out: Path, unknown: tuple, distributed: bool = False):
    from mrmap.deploy.demo_options import DemoOptions

    # distributed: paced, as the default demo (in --fast the searches fall behind the
    # stream on a loaded machine: docs/results.md)
    opts = DemoOptions(duration=duration, fast=not distributed, out=out,
                       serial=not distributed,
                       odometry_baseline=False, progress=False, unknown_start=unknown)
    if distributed:
        from mrmap.deploy.distributed import run_distributed_demo

        report = run_distributed_demo(opts)
    else:
        from mrmap.deploy.serial import run_serial

        report = run_serial(opts)
    joining = report.get("joining") or {}
    return {"avg_grid_distance_m": report.get("avg_grid_distance_m"),
            "ate_rmse_m": report.get("ate_rmse_m"),
            "joined": {rid: j["joined"] for rid, j in joining.items()},
            "joined_after_s": {rid: j["joined_after_s"] for rid, j in joining.items()},
            "placement_error_m": {rid: j.get("placement_error_m")
                                  for rid, j in joining.items() if j["start"] == "unknown"}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--log", type=Path, default=DATASETS / "intel" / "intel.recon.clf.gz")
    p.add_argument("--relations", type=Path, default=DATASETS / "intel" / "intel.relations")
    p.add_argument("--split", type=int, default=3)
    p.add_argument("--max-scans", type=int, default=None)
    p.add_argument("--no-demo", dest="demo", action="store_false")
    p.add_argument("--duration", type=float, default=120.0)
    p.add_argument("--out", type=Path, default=Path("out/bench_unknown"))
    p.add_argument("--distributed", action="store_true")
    p.add_argument("--no-replay", dest="replay", action="store_false")
    args = p.parse_args(argv)
    if not args.log.is_file():
        print(f"bench.unknown_start: no log {args.log}", file=sys.stderr)
        return 2
    figures = {"load_before": os.getloadavg()[0], "distributed": args.distributed}
    meets = {}
    if args.replay:
        serial = not args.distributed
        known = _replay(args.log, args.relations, args.split, args.max_scans,
                        args.out / "known", False, serial)
        unknown = _replay(args.log, args.relations, args.split, args.max_scans,
                          args.out / "unknown", True, serial)
        figures["split_known"] = known
        figures["split_unknown"] = unknown
        if known["trans_mean_m"] and unknown["trans_mean_m"]:
            figures["unknown_vs_known_trans"] = unknown["trans_mean_m"] / known["trans_mean_m"]
        meets.update({
            "split_trans_mean_m": _le(known["trans_mean_m"], TARGETS["split_trans_mean_m"]),
            "split_across_vs_within": _le(known["across_vs_within"],
                                          TARGETS["split_across_vs_within"]),
            "unknown_all_joined": bool(unknown["joined"]) and all(unknown["joined"].values()),
            "unknown_trans_mean_m": _le(unknown["trans_mean_m"],
                                        TARGETS["unknown_trans_mean_m"]),
        })
    if args.demo:
        figures["demo_known"] = _demo(args.duration, args.out / "demo_known", (),
                                      args.distributed)
        figures["demo_unknown"] = _demo(args.duration, args.out / "demo_unknown",
                                        ("r1", "r2"), args.distributed)
        d = figures["demo_unknown"]
        meets["demo_unknown_all_joined"] = bool(d["joined"]) and all(d["joined"].values())
        meets["demo_unknown_avg_grid_distance_m"] = _le(
            d["avg_grid_distance_m"], TARGETS["demo_unknown_avg_grid_distance_m"])
    figures["load_after"] = os.getloadavg()[0]
    figures["targets"] = TARGETS
    figures["meets"] = meets
    print(json.dumps(figures))
    return 0


def _le(value, target) -> bool:
    return value is not None and value <= target


if __name__ == "__main__":
    sys.exit(main())
