"""The real-log accuracy and speed benchmark: intel, aces and mit-csail replayed serially.

    python3 -m bench.logs [--matcher hector|gmapping] [--no-odom] [--no-odom-prior]
                          [--logs intel,aces] [--out out/bench_logs] [--split K]

Each log runs through `mrmap replay --serial` (deploy.replay) with its relations file; the
table gives the Kümmerle et al. 2009 translational / rotational error (mean ± std of the
absolute errors, and the maximum) beside the log's odometry alone and the published
scan-matching result, and the serial throughput (scans optimized per second of pipeline
time, log reading and the kernels' warm-up excluded; also per CPU second, the steadier figure
on a shared machine). The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATASETS = Path(os.environ.get("MRMAP_DATASETS", ROOT.parent / "shared" / "datasets"))

# name -> (log, relations, published scan-matching trans error mean, std [m]) from the
# datasets README (Kümmerle et al. 2009's table, secondary copy)
LOGS = {
    "intel": ("intel/intel.recon.clf.gz", "intel/intel.relations", (0.220, 0.296)),
    "aces": ("aces/aces.recon.clf.gz", "aces/aces.relations", (0.173, 0.614)),
    "mit-csail": ("mit-csail/mit-csail.clf.gz", "mit-csail/mit-csail.relations",
                  (0.106, 0.325)),
}
TARGET_SCANS_PER_S = 10_900  # the C++ hector library on intel (issue 5)


def _f(value, digits=3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}"


def run_log(name: str, args) -> dict:
    from mrmap.deploy.replay import ReplayOptions, run_replay

    log, rel, published = LOGS[name]
    opts = ReplayOptions(log=DATASETS / log, relations=DATASETS / rel, matcher=args.matcher,
                         use_odometry=args.use_odometry, serial=True, split=args.split,
                         out=Path(args.out) / name, usable_range=args.usable_range,
                         progress=args.progress, odometry_prior=args.odometry_prior)
    report = run_replay(opts)
    k, o = report["kummerle"], report["kummerle_odometry"]
    row = {"log": name, "scans": report["scans_replayed"],
           "scans_per_s": report["scans_per_s"],
           "scans_per_cpu_s": report.get("scans_per_cpu_s"),
           "registered": report["registered_total"],
           "trans_mean_m": k["trans_mean_m"], "trans_std_m": k["trans_std_m"],
           "trans_max_m": k["trans_max_m"], "rot_mean_deg": k["rot_mean_deg"],
           "rot_std_deg": k["rot_std_deg"], "rot_max_deg": k["rot_max_deg"],
           "relations": k["n"],
           "odometry_trans_mean_m": o["trans_mean_m"], "odometry_rot_mean_deg": o["rot_mean_deg"],
           "published_scan_matching_trans_m": published[0],
           "published_scan_matching_trans_std_m": published[1]}
    for key in ("kummerle_intra", "kummerle_inter"):
        if key in report:
            row[f"{key}_trans_mean_m"] = report[key]["trans_mean_m"]
            row[f"{key}_rot_mean_deg"] = report[key]["rot_mean_deg"]
            row[f"{key}_n"] = report[key]["n"]
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--matcher", choices=("hector", "gmapping"), default="hector")
    parser.add_argument("--no-odom", dest="use_odometry", action="store_false")
    parser.add_argument("--no-odom-prior", dest="odometry_prior", action="store_false",
                        help="hector without the odometry prior (deploy.replay)")
    parser.add_argument("--logs", default=",".join(LOGS),
                        help="comma-separated subset of " + ", ".join(LOGS))
    parser.add_argument("--split", type=int, default=1, help="robots per log (serial)")
    parser.add_argument("--usable-range", type=float, default=30.0)
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench_logs")
    parser.add_argument("--progress", action="store_true", help="progress bars on stderr")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.logs.split(",") if n.strip()]
    unknown = [n for n in names if n not in LOGS]
    if unknown:
        parser.error(f"unknown logs {unknown}; known: {list(LOGS)}")
    missing = [n for n in names if not (DATASETS / LOGS[n][0]).exists()]
    if missing:
        print(f"bench.logs: datasets missing under {DATASETS}: {missing}", file=sys.stderr)
        names = [n for n in names if n not in missing]
    rows = [run_log(n, args) for n in names]
    print(f"{'log':10s} {'scans':>6s} {'scans/s':>8s} {'/cpu-s':>7s}  "
          f"{'trans mean ± std (max) m':>26s}  "
          f"{'rot mean ± std (max) deg':>25s}  {'odometry m / deg':>17s}  {'published SM':>12s}")
    for r in rows:
        print(f"{r['log']:10s} {r['scans']:6d} {_f(r['scans_per_s'], 0):>8s} "
              f"{_f(r['scans_per_cpu_s'], 0):>7s}  "
              f"{_f(r['trans_mean_m']):>7s} ± {_f(r['trans_std_m']):6s} ({_f(r['trans_max_m'], 2)})"
              f"{'':3s}{_f(r['rot_mean_deg'], 2):>6s} ± {_f(r['rot_std_deg'], 2):5s} "
              f"({_f(r['rot_max_deg'], 1)})   {_f(r['odometry_trans_mean_m'])} / "
              f"{_f(r['odometry_rot_mean_deg'], 2):6s}  {r['published_scan_matching_trans_m']:.3f}")
    figures = {"bench": "logs", "matcher": args.matcher, "use_odometry": args.use_odometry,
               "odometry_prior": args.odometry_prior,
               "split": args.split, "usable_range_m": args.usable_range,
               "target_scans_per_s": TARGET_SCANS_PER_S,
               "logs": {r["log"]: {k: v for k, v in r.items() if k != "log"} for r in rows}}
    print(json.dumps(figures, allow_nan=False, default=lambda v: None)
          .replace("NaN", "null"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
