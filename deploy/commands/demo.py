"""`mrmap demo`: the center and the agents as separate processes (or `--serial` in one),
then the map, trajectories and report.json in --out."""

from __future__ import annotations

import math

from mrmap.deploy.demo_options import add_demo_arguments, options_from_args


def add_arguments(parser) -> None:
    from mrmap.deploy.viewer.child import add_view_request_arguments

    add_demo_arguments(parser)
    add_view_request_arguments(parser)
    parser.add_argument("--multihost", action="store_true",
                        help="as root: a fleet host and one host per robot (router, driver, "
                             "agent) in network namespaces, secure (deploy/netns/multihost.py)")
    parser.add_argument("--insecure", action="store_true",
                        help="--multihost over plain tcp, no certificates or access control")


def _fmt(value, unit="", scale=1.0, digits=4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value * scale:.{digits}f}{unit}"


def summary_lines(report: dict, out) -> list[str]:
    """A short human summary of a demo report."""
    lines = [
        f"avg grid distance  {_fmt(report.get('avg_grid_distance_m'), ' m')}"
        f"  ({_fmt(report.get('avg_grid_distance_cells'), ' cells', digits=3)});"
        f"  map->truth {_fmt(report.get('avg_grid_distance_map_to_truth_m'), ' m')}",
        f"ATE RMSE           {_fmt(report.get('ate_rmse_m'), ' m')}"
        f"   coverage {_fmt(report.get('coverage'), ' %', 100.0, 1)}",
    ]
    for key, label in (("odometry_only", "odometry alone"), ("true_poses", "true poses")):
        ref = report.get(key)
        if ref:
            lines.append(f"{label:<18} {_fmt(ref.get('avg_grid_distance_m'), ' m')}"
                         f"  map->truth {_fmt(ref.get('avg_grid_distance_map_to_truth_m'), ' m')}"
                         f"  ATE {_fmt(ref.get('ate_rmse_m'), ' m')}")
    for rid, r in sorted(report.get("robots", {}).items()):
        lines.append(f"  {rid}: captured {r.get('captured', 0)} optimized "
                     f"{r.get('optimized', 0)} registered {r.get('registered', 0)}"
                     f"  ATE {_fmt(r.get('ate_rmse_m'), ' m')}")
    if report.get("joining"):
        from mrmap.deploy.unknown_start import summary_lines as joining_lines

        lines.extend(joining_lines(report["joining"]))
    if "latency_ms" in report:
        lat = report["latency_ms"]
        lines.append(f"latency p50 {_fmt(lat.get('p50'), ' ms', digits=1)} "
                     f"p99 {_fmt(lat.get('p99'), ' ms', digits=1)}")
    lines.append(f"outputs: {out}/map.yaml map.pgm map.png robot_*.tum report.json")
    return lines


def run(args) -> int:
    import sys

    from mrmap.deploy.viewer.child import view_request_from_args
    from mrmap.protocol.errors import MrmapError
    from mrmap.protocol.startup_marks import mark_exec_and_imports

    mark_exec_and_imports()
    opts = options_from_args(args)
    from mrmap.deploy.demo_config import mapping_config

    opts.viewer = view_request_from_args(args, preset="simulation",
                                         mapping_config=mapping_config(opts).to_dict())
    if opts.unknown_start and getattr(args, "multihost", False):
        print("mrmap demo: --unknown-start runs on loopback (serial or distributed), not "
              "with --multihost", file=sys.stderr)
        return 2
    if opts.unknown_start:
        from mrmap.deploy.unknown_start import check_unknown

        try:
            check_unknown([f"r{k}" for k in range(opts.robots)], opts.unknown_start)
        except MrmapError as e:
            print(f"mrmap demo: {e}", file=sys.stderr)
            return 2
    if opts.serial and opts.viewer is not None:
        print("mrmap demo: --view and --record watch the distributed demo's fleet; drop "
              "--serial", file=sys.stderr)
        return 2
    if getattr(args, "insecure", False) and not getattr(args, "multihost", False):
        print("mrmap demo: --insecure goes with --multihost (the loopback demo is plain tcp "
              "unless --secure DIR)", file=sys.stderr)
        return 2
    try:
        if getattr(args, "multihost", False):
            from mrmap.deploy.netns.multihost import run_multihost

            report = run_multihost(opts, secure=not args.insecure, say=(lambda line: print(
                line, file=sys.stderr, flush=True)) if opts.progress else (lambda _line: None))
        elif opts.serial:
            from mrmap.deploy.serial import run_serial

            report = run_serial(opts)
        else:
            from mrmap.deploy.distributed import run_distributed_demo

            report = run_distributed_demo(opts)
    except KeyboardInterrupt:
        print("mrmap demo: interrupted; child processes stopped", file=sys.stderr)
        return 130
    except MrmapError as e:  # DemoError, world/sim errors...: a clear line, no traceback
        print(f"mrmap demo: {e}", file=sys.stderr)
        return 1
    print("\n".join(summary_lines(report, opts.out)))
    return 0
