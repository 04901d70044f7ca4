"""The paper's experiments (Uslu et al., §6) reproduced on office_maze with 3 robots and the
paper's noise, into a markdown report with its figures.

    python3 -m bench.paper [--duration 120] [--throughput-duration 100] [--no-throughput]
                           [--serial-only] [--seed 0] [--out bench/paper]

Runs (all `--fast`, the same seed, so every run sees the same robots and noise):

* Figure 1  the map from noisy odometry alone (the serial run's odometry-only map);
* Figure 2  multi-robot Hector without odometry (x̂ = x_{t-1}, the original Hector);
* Figure 6  single-robot gMapping (a) and Hector (b) (robot r0 alone, serial);
* Figure 7  multi-robot gMapping (a) and Hector (b), with odometry;
* the accuracy table: the paper's average grid distance (ground-truth occupied cells to the
  nearest occupied cell of the map) in metres and cells beside the paper's 0.0319 (gMapping)
  and 0.0258 (Hector), coverage, and ATE RMSE against the simulator's truth;
* the §6.4 throughput table (bench.scaling, paced to real time, 3 robots): scans optimized
  and registered per robot in 100 s by independent single-robot mappers, the serial
  baseline and mrmap.

Multi-robot runs use deploy.distributed (center + agents as processes) unless --serial-only
(deploy.serial, one process). Writes <out>/README.md, the PNGs and every run's folder; the
folder is git-ignored. The last stdout line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
PAPER_AVG_GRID_DISTANCE = {"gmapping": 0.0319, "hector": 0.0258}
# the paper's §6.4 counts (scans per robot in 100 s, mean over its 3 robots)
PAPER_THROUGHPUT = {
    "gmapping": {"independent": 772 / 3, "mrmap": 2858 / 3},
    "hector": {"independent": 8563 / 3, "serial": 7221 / 3},
}

# name -> (figure, caption, matcher, robots, use_odometry, multi-robot)
RUNS = {
    "fig6a_single_gmapping": ("6a", "single-robot gMapping", "gmapping", 1, True, False),
    "fig6b_single_hector": ("6b", "single-robot Hector", "hector", 1, True, False),
    "fig7a_multi_gmapping": ("7a", "multi-robot gMapping (3 robots)", "gmapping", 3, True, True),
    "fig7b_multi_hector": ("7b", "multi-robot Hector (3 robots)", "hector", 3, True, True),
    "fig2_multi_hector_no_odom": ("2", "multi-robot Hector without odometry (x̂ = x_{t-1})",
                                  "hector", 3, False, True),
}
BASELINE_RUN = "fig1_serial_hector"  # serial 3-robot Hector: its odometry-only map is Fig. 1


def _f(value, digits=4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}"


def run_mapping(name: str, matcher: str, robots: int, use_odometry: bool, distributed: bool,
                args) -> dict:
    from mrmap.deploy.demo_options import DemoOptions

    out = Path(args.out) / name
    if out.exists():
        shutil.rmtree(out)
    opts = DemoOptions(world="office_maze", robots=robots, duration=args.duration,
                       seed=args.seed, matcher=matcher, use_odometry=use_odometry, fast=True,
                       out=out, serial=not distributed, progress=args.progress)
    t0 = time.monotonic()
    if distributed:
        from mrmap.deploy.distributed import run_distributed_demo

        report = run_distributed_demo(opts)
    else:
        from mrmap.deploy.serial import run_serial

        report = run_serial(opts)
    report["bench_wall_s"] = time.monotonic() - t0
    print(f"[paper] {name}: avg grid distance {_f(report.get('avg_grid_distance_m'))} m, "
          f"ATE {_f(report.get('ate_rmse_m'))} m ({report['bench_wall_s']:.0f} s)",
          file=sys.stderr, flush=True)
    return report


def _accuracy_row(label: str, report: dict, paper=None) -> dict:
    return {"run": label,
            "avg_grid_distance_m": report.get("avg_grid_distance_m"),
            "avg_grid_distance_cells": report.get("avg_grid_distance_cells"),
            "coverage": report.get("coverage"),
            "ate_rmse_m": report.get("ate_rmse_m"),
            "paper_avg_grid_distance": paper}


def throughput(args) -> dict:
    from bench import scaling

    d = args.throughput_duration
    rows = {}
    for mode in ("independent", "serial", "distributed"):
        print(f"[paper] throughput: {mode}, 3 robots, {d:g} s paced", file=sys.stderr,
              flush=True)
        if mode == "distributed":
            c, _cpu = scaling.run_distributed(3, d, args.seed)
        elif mode == "serial":
            c = scaling.paced_mapping("office_maze", 3, ["r0", "r1", "r2"], args.seed, d)
        else:
            c, _cpu = scaling.run_independent(3, d, args.seed)
        rows[mode] = {"per_robot_per_100s": scaling._per_robot(c, d),
                      "robots": {rid: {k: v for k, v in r.items()} for rid, r in c.items()}}
    return {"duration_s": d, "scans_available_per_robot_per_100s": 100.0 / scaling.SCAN_PERIOD_S,
            "modes": rows}


def write_markdown(out: Path, reports: dict, accuracy: list, tput: dict | None, args) -> Path:
    mode = "serial (one process)" if args.serial_only else \
        "distributed (center + agent processes)"
    lines = ["# The paper's experiments, reproduced", "",
             f"office_maze, 3 robots, the paper's odometry noise (α = 0.0002, 0.0001, 0.002, "
             f"0.001) and lidar noise (σ = 0.005 m), {args.duration:g} s of simulated time, seed "
             f"{args.seed}; multi-robot runs "
             f"{mode}. Regenerate with `python3 -m bench.paper`.", ""]
    figures = [("1", "the map from noisy odometry alone (3 robots)",
                f"{BASELINE_RUN}/map_odometry_only.png")]
    for name, (fig, caption, *_rest) in RUNS.items():
        figures.append((fig, caption, f"{name}/map.png"))
    order = {"1": 0, "2": 1, "6a": 2, "6b": 3, "7a": 4, "7b": 5}
    for fig, caption, rel in sorted(figures, key=lambda f: order[f[0]]):
        if (out / rel).exists():
            png = f"figure_{fig}.png"
            shutil.copyfile(out / rel, out / png)
            lines += [f"## Figure {fig}: {caption}", "", f"![Figure {fig}]({png})", ""]
    lines += ["## Accuracy", "",
              "Average grid distance: every occupied ground-truth cell the robots observed, "
              "paired with the nearest occupied map cell (mean Euclidean distance); ATE: RMSE "
              "of the estimated against the true poses.", "",
              "| run | avg grid distance [m] | [cells] | paper | coverage | ATE RMSE [m] |",
              "|---|---|---|---|---|---|"]
    for r in accuracy:
        lines.append(f"| {r['run']} | {_f(r['avg_grid_distance_m'])} | "
                     f"{_f(r['avg_grid_distance_cells'], 3)} | "
                     f"{_f(r['paper_avg_grid_distance']) if r['paper_avg_grid_distance'] else ''}"
                     f" | {_f(r['coverage'], 3)} | {_f(r['ate_rmse_m'])} |")
    if tput:
        lines += ["", "## Throughput (§6.4)", "",
                  f"Scans per robot in 100 s, 3 robots, paced to real time "
                  f"({tput['scans_available_per_robot_per_100s']:.0f} scans available per robot; "
                  f"measured over {tput['duration_s']:g} s, scaled to 100 s; Hector).", "",
                  "| arrangement | optimized | registered | dropped (late) |", "|---|---|---|---|"]
        names = {"independent": "independent single-robot mappers (own maps)",
                 "serial": "serial (one process, one map)",
                 "distributed": "mrmap (center + agents)"}
        for mode, row in tput["modes"].items():
            p = row["per_robot_per_100s"]
            lines.append(f"| {names[mode]} | {p['optimized']:.0f} | {p['registered']:.0f} | "
                         f"{p['dropped']:.0f} |")
        lines += ["", "The paper (its Gazebo bags): Hector 2855 (independent) vs 2407 (serial) "
                      "scans per robot; gMapping 257 (independent) vs 953 (proposed)."]
    path = out / "README.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=120.0, help="simulated seconds per run")
    p.add_argument("--throughput-duration", type=float, default=100.0,
                   help="paced seconds per throughput run (scaled to 100 s)")
    p.add_argument("--no-throughput", dest="throughput", action="store_false")
    p.add_argument("--serial-only", action="store_true",
                   help="multi-robot runs in one process (deploy.serial) instead of processes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "paper")
    p.add_argument("--progress", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    reports = {BASELINE_RUN: run_mapping(BASELINE_RUN, "hector", 3, True, False, args)}
    for name, (_fig, _cap, matcher, robots, odom, multi) in RUNS.items():
        reports[name] = run_mapping(name, matcher, robots, odom,
                                    multi and not args.serial_only, args)
    base = reports[BASELINE_RUN].get("odometry_only", {})
    accuracy = [_accuracy_row("odometry alone, 3 robots (Fig. 1)", base)]
    for name, (fig, caption, matcher, robots, odom, _multi) in RUNS.items():
        paper = PAPER_AVG_GRID_DISTANCE[matcher] if robots == 3 and odom else None
        accuracy.append(_accuracy_row(f"{caption} (Fig. {fig})", reports[name], paper))
    accuracy.append(_accuracy_row("multi-robot Hector, serial baseline (3 robots)",
                                  reports[BASELINE_RUN]))
    tput = throughput(args) if args.throughput else None
    md = write_markdown(out, reports, accuracy, tput, args)
    print(f"[paper] report: {md}", file=sys.stderr)
    for r in accuracy:
        print(f"{r['run']:60s} avg grid {_f(r['avg_grid_distance_m'])} m "
              f"({_f(r['avg_grid_distance_cells'], 3)} cells)  ATE {_f(r['ate_rmse_m'])} m")
    figures = {"bench": "paper", "duration_s": args.duration, "seed": args.seed,
               "accuracy": accuracy, "throughput": tput, "report": str(md)}
    print(json.dumps(figures, default=lambda v: None).replace("NaN", "null"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
