"""`mrmap replay LOG`: map a real CARMEN laser log (serially, or as center + agent processes;
optionally split into K robots); map, TUM trajectories and report.json in --out."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from mrmap.deploy.commands._process import gate_thresholds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.deploy.replay import DEFAULT_USABLE_RANGE

    parser.add_argument("log", type=Path, help="CARMEN log (FLASER/ROBOTLASER1/ODOM; .gz ok)")
    parser.add_argument("--relations", type=Path, default=None, metavar="FILE",
                        help="Kümmerle et al. relations file: score the trajectory")
    parser.add_argument("--matcher", choices=("hector", "gmapping"), default="hector",
                        help="scan matcher (default %(default)s)")
    parser.add_argument("--no-odom", dest="use_odometry", action="store_false",
                        help="ignore the log's odometry in PositionUpdate (original Hector)")
    parser.add_argument("--no-odom-prior", dest="odometry_prior", action="store_false",
                        help="hector without the odometry prior in its Gauss-Newton steps")
    parser.add_argument("--no-loop-closure", dest="loop_closure", action="store_false",
                        help="serial: no pose graph / loop closure (the mapping as before)")
    parser.add_argument("--split", type=int, default=1, metavar="K",
                        help="cut the log into K time-disjoint segments replayed at once as K "
                             "robots, each starting at its pose in the single-robot run")
    parser.add_argument("--initial-poses", type=Path, default=None, metavar="TUM",
                        dest="initial_poses_from",
                        help="--split: take the start poses from this single-robot TUM "
                             "trajectory instead of running the single-robot replay first")
    parser.add_argument("--serial", action="store_true",
                        help="one process (SerialMapper) instead of center + agent processes")
    parser.add_argument("--first-scan", type=int, default=0, metavar="N",
                        help="start at the log's N-th scan (default 0)")
    parser.add_argument("--max-scans", type=int, default=None, metavar="N",
                        help="replay at most N scans")
    parser.add_argument("--usable-range", type=float, default=DEFAULT_USABLE_RANGE,
                        metavar="M", help="readings beyond this are no-hit beams "
                                          "(default %(default)s m)")
    parser.add_argument("--gate", type=gate_thresholds, default=None, metavar="M,RAD",
                        help="registration gate: register a scan after moving M metres or "
                             "RAD radians (default 0.1,0.05)")
    parser.add_argument("--resolution", type=float, default=0.05, metavar="M",
                        help="finest map cell (default %(default)s m)")
    parser.add_argument("--levels", type=int, default=3,
                        help="map resolution levels (default %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("out/replay"),
                        help="output folder (default %(default)s)")
    parser.add_argument("--quiet", dest="progress", action="store_false",
                        help="no progress bar on stderr")


def _fmt(value, digits=3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}"


def summary_lines(report: dict) -> list[str]:
    lines = [f"{report['mode']} replay of {report['log']}: {report['scans_replayed']} scans "
             f"({_fmt(report.get('log_seconds'), 1)} s of log), "
             f"{_fmt(report.get('scans_per_s'), 0)} scans/s"]
    for key, what in (("kummerle", "mapping"), ("kummerle_online", "  live (no loops)"),
                      ("kummerle_intra", "  within a robot"),
                      ("kummerle_inter", "  across robots"),
                      ("kummerle_odometry", "odometry alone")):
        k = report.get(key)
        if k:
            lines.append(f"{what:16s} trans {_fmt(k['trans_mean_m'])} ± {_fmt(k['trans_std_m'])}"
                         f" m (max {_fmt(k['trans_max_m'], 2)})  rot {_fmt(k['rot_mean_deg'], 2)}"
                         f" ± {_fmt(k['rot_std_deg'], 2)} deg  ({k['n']} relations)")
    lines.append(f"outputs: {report['options']['out']}/map.yaml map.pgm map.png robot_*.tum "
                 f"trajectory.tum report.json")
    return lines


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.replay import LOG_GATE, ReplayOptions, run_replay
    from mrmap.protocol.errors import MrmapError

    if args.split < 1:
        print(f"mrmap replay: --split must be >= 1, got {args.split}", file=sys.stderr)
        return 2
    if args.max_scans is not None and args.max_scans < 1:
        print(f"mrmap replay: --max-scans must be >= 1, got {args.max_scans}", file=sys.stderr)
        return 2
    gate = args.gate or LOG_GATE
    opts = ReplayOptions(
        log=args.log, relations=args.relations, matcher=args.matcher,
        use_odometry=args.use_odometry, split=args.split, serial=args.serial,
        first_scan=args.first_scan, max_scans=args.max_scans, out=args.out,
        usable_range=args.usable_range, resolution=args.resolution, levels=args.levels,
        initial_poses_from=args.initial_poses_from, progress=args.progress,
        odometry_prior=args.odometry_prior, loop_closure=args.loop_closure,
        gate_distance=gate[0], gate_angle=gate[1])
    try:
        report = run_replay(opts)
    except MrmapError as e:
        print(f"mrmap replay: {e}", file=sys.stderr)
        return 2
    print("\n".join(summary_lines(report)))
    return 0
