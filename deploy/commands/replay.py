"""`mrmap replay LOG`: map a real CARMEN laser log (serially, or as center + agent processes;
optionally split into K robots); map, TUM trajectories and report.json in --out."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from mrmap.deploy.commands._process import gate_thresholds, positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.deploy.replay import DEFAULT_USABLE_RANGE
    from mrmap.deploy.viewer.child import add_view_request_arguments

    add_view_request_arguments(parser)
    parser.add_argument("log", type=Path,
                        help="CARMEN log (FLASER/ROBOTLASER1/ODOM; .gz ok), ROS bag (ROS 1 "
                             ".bag, ROS 2 bag directory or its .db3/.mcap), or an mrmap MCAP "
                             "recording (the serial pipeline on its raw scans and odometry)")
    parser.add_argument("--scan-topic", default=None, metavar="TOPIC",
                        help="bag: the sensor_msgs/LaserScan topic (default: the bag's only one)")
    parser.add_argument("--odom-topic", default=None, metavar="TOPIC",
                        help="bag: the nav_msgs/Odometry topic (default: the bag's only one, "
                             "else /tf odom -> base)")
    parser.add_argument("--laser-offset", type=_offset, default=None, metavar="X,Y,YAW",
                        help="bag: the laser's mount on the robot [m, m, rad] (default: "
                             "from /tf_static)")
    parser.add_argument("--robot", dest="robot_topics", action="append", default=[],
                        metavar="ID=SCAN[,ODOM]",
                        help="bag: a robot's topics, e.g. r0=/r0/scan,/r0/odom; repeat it for "
                             "several robots recorded together (each starts at its odometry "
                             "pose: one shared frame)")
    parser.add_argument("--relations", type=Path, default=None, metavar="FILE",
                        help="Kümmerle et al. relations file: score the trajectory")
    parser.add_argument("--matcher", choices=("hector", "gmapping"), default="hector",
                        help="scan matcher (default %(default)s)")
    parser.add_argument("--no-odom", dest="use_odometry", action="store_false",
                        help="ignore the log's odometry in PositionUpdate (original Hector)")
    parser.add_argument("--no-odom-prior", dest="odometry_prior", action="store_false",
                        help="hector without the odometry prior in its Gauss-Newton steps")
    parser.add_argument("--no-loop-closure", dest="loop_closure", action="store_false",
                        help="no pose graph / loop closure (serial: in the pipeline; "
                             "distributed: in the center)")
    parser.add_argument("--split", type=positive_int, default=1, metavar="K",
                        help="cut the log into K time-disjoint segments replayed at once as K "
                             "robots, each starting at its pose in the single-robot run")
    parser.add_argument("--unknown-start", action="store_true",
                        help="--split K: robots after r0 start at an unknown pose and join "
                             "once the global search (serial: in the process; distributed: in "
                             "the center) places them in the shared map")
    parser.add_argument("--initial-poses", type=Path, default=None, metavar="TUM",
                        dest="initial_poses_from",
                        help="--split: take the start poses from this single-robot TUM "
                             "trajectory instead of running the single-robot replay first")
    parser.add_argument("--serial", action="store_true",
                        help="one process (SerialMapper) instead of center + agent processes")
    parser.add_argument("--first-scan", type=int, default=0, metavar="N",
                        help="start at the log's N-th scan (default 0)")
    parser.add_argument("--max-scans", type=positive_int, default=None, metavar="N",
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
    parser.add_argument("-q", "--quiet", dest="progress", action="store_false",
                        help="no progress bar on stderr")


def _offset(text: str) -> tuple[float, float, float]:
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"laser offset {text!r} is not 'x,y,yaw'") from None
    return x, y, yaw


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
    if report.get("joining"):
        from mrmap.deploy.unknown_start import summary_lines as joining_lines

        lines.extend(joining_lines(report["joining"]))
    lines.append(f"outputs: {report['options']['out']}/map.yaml map.pgm map.png robot_*.tum "
                 f"trajectory.tum report.json")
    return lines


def _replay_mcap(args: argparse.Namespace) -> int:
    """`mrmap replay FILE.mcap`: the serial pipeline on a recording's raw data."""
    from mrmap.deploy.mcap_replay import replay_recording
    from mrmap.protocol.errors import MrmapError

    if getattr(args, "view", False) or args.record is not None:
        print("mrmap replay: --view and --record are for a log's distributed replay, not "
              "for a recording", file=sys.stderr)
        return 2
    try:
        report = replay_recording(args.log, args.out, args.matcher, args.use_odometry)
    except MrmapError as e:
        print(f"mrmap replay: {e}", file=sys.stderr)
        return 2
    for rid, r in sorted(report["robots"].items()):
        rec = report["recorded"][rid]
        print(f"  {rid}: {rec['raw_scans']} recorded scans, optimized {r.get('optimized', 0)}"
              f" registered {r.get('registered', 0)}  ATE {_fmt(r.get('ate_rmse_m'), 4)} m")
    print(f"ATE RMSE {_fmt(report.get('ate_rmse_m'), 4)} m; outputs: {args.out}/map.yaml "
          "map.pgm map.png robot_*.tum report.json")
    return 0


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.mcap_replay import is_recording
    from mrmap.deploy.replay import LOG_GATE, ReplayOptions, run_replay
    from mrmap.deploy.user_errors import UsageError
    from mrmap.deploy.viewer.child import view_request_from_args
    from mrmap.protocol.errors import MrmapError

    if args.log.suffix == ".mcap" and args.log.is_file() and is_recording(args.log):
        return _replay_mcap(args)
    if args.split < 1:
        print(f"mrmap replay: --split must be >= 1, got {args.split}", file=sys.stderr)
        return 2
    if args.max_scans is not None and args.max_scans < 1:
        print(f"mrmap replay: --max-scans must be >= 1, got {args.max_scans}", file=sys.stderr)
        return 2
    if args.relations is not None:
        from mrmap.protocol.carmen import read_relations

        # a bad file fails now, not after the whole replay
        try:
            relations = read_relations(args.relations)
        except MrmapError as e:
            raise UsageError(f"--relations: {e}") from None
        if len(relations) == 0:
            raise UsageError(f"--relations {args.relations}: no relations in it (one "
                             "'t_i t_j dx dy dz droll dpitch dyaw' per line)")
    gate = args.gate or LOG_GATE
    scan_topic, odom_topic = args.scan_topic, args.odom_topic
    robots = ()
    if args.robot_topics:
        from mrmap.protocol.rosbag import parse_robot_topics

        try:
            robots = tuple(parse_robot_topics(t) for t in args.robot_topics)
        except MrmapError as e:
            print(f"mrmap replay: --robot: {e}", file=sys.stderr)
            return 2
        if len(robots) == 1:
            if robots[0].robot_id != "r0":
                print(f"mrmap replay: --robot: one robot is r0 (got {robots[0].robot_id!r})",
                      file=sys.stderr)
                return 2
            scan_topic, odom_topic = robots[0].scan_topic, robots[0].odom_topic or odom_topic
            robots = ()
    opts = ReplayOptions(
        log=args.log, relations=args.relations, matcher=args.matcher,
        use_odometry=args.use_odometry, split=args.split, serial=args.serial,
        first_scan=args.first_scan, max_scans=args.max_scans, out=args.out,
        usable_range=args.usable_range, resolution=args.resolution, levels=args.levels,
        initial_poses_from=args.initial_poses_from, progress=args.progress,
        odometry_prior=args.odometry_prior, loop_closure=args.loop_closure,
        unknown_start=args.unknown_start,
        gate_distance=gate[0], gate_angle=gate[1],
        scan_topic=scan_topic, odom_topic=odom_topic, laser_offset=args.laser_offset,
        robots=robots, viewer=view_request_from_args(args, preset="real_logs"))
    if opts.serial and opts.viewer is not None:
        print("mrmap replay: --view and --record watch the distributed replay's fleet; drop "
              "--serial", file=sys.stderr)
        return 2
    try:
        if opts.viewer is not None and opts.viewer.record:  # the config, for a later replay
            import json
            from dataclasses import replace

            from mrmap.deploy.replay import replay_config

            opts.viewer = replace(opts.viewer, mapping_config=json.dumps(
                replay_config(opts).to_dict(), sort_keys=True))
        report = run_replay(opts)
    except MrmapError as e:
        print(f"mrmap replay: {e}", file=sys.stderr)
        return 2
    print("\n".join(summary_lines(report)))
    return 0
