"""`mrmap center`: the central map server (thin shell over center.server.run_center)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

SWITCH_INTERVAL_S = 0.0002


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.protocol.endpoints import Role, add_endpoint_arguments

    parser.add_argument("--config", type=Path, default=None,
                        help="center TOML (roster of robots with initial poses, output, timing)")
    parser.add_argument("--robots", default=None,
                        help="comma-separated robot ids to accept when there is no --config "
                             "(initial poses then 0,0,0); default r0,r1,r2")
    parser.add_argument("--fleet", default=None, help="fleet id (key prefix mrmap/<fleet>/)")
    parser.add_argument("--out", type=Path, default=None,
                        help="directory for map.pgm/yaml/png and tiles.msgpack")
    parser.add_argument("--save-period", type=float, default=None, metavar="S",
                        help="save the map every S seconds (0: only at shutdown)")
    parser.add_argument("--ledger", action="store_true",
                        help="record every registration applied in "
                             "<out>/registrations_applied.jsonl (the fault harness's "
                             "exactly-once check; needs an out folder)")
    parser.add_argument("--ros2", action="store_true",
                        help="also publish /map, /map_metadata, /<robot>/pose and /tf as ROS 2 "
                             "topics over rmw_zenoh (center/ros2_bridge.py); joins a Zenoh "
                             "router (rmw_zenohd) already listening on the default port")
    parser.add_argument("--ros-domain", type=int, default=0, metavar="N",
                        help="--ros2: ROS_DOMAIN_ID (default %(default)s)")
    parser.add_argument("--no-loop-closure", dest="loop_closure", action="store_false",
                        help="no pose graph / loop closure (the map is never revisited)")
    parser.add_argument("-v", "--verbose", action="store_true")
    add_endpoint_arguments(parser, Role.CENTER)


def _center_conf(args: argparse.Namespace) -> str:
    """The center's Zenoh config; with no endpoint flags and the default port taken (by
    rmw_zenohd, say), --ros2 joins that router as its peer, otherwise it says what to do."""
    from mrmap.deploy.ros2_port import default_port_conf

    return default_port_conf(args)


def _ros2_bridge(args: argparse.Namespace, config, conf: str):
    """The bridge in a process of its own (center/ros2_bridge_process.py), or in the center's
    when its config cannot be shared (a user's json5)."""
    if not args.ros2:
        return None
    from mrmap.center.ros2_bridge import Ros2BridgeConfig, start_ros2_bridge
    from mrmap.center.ros2_bridge_process import start_ros2_bridge_process

    bridge = Ros2BridgeConfig(fleet=config.fleet, domain=args.ros_domain)
    grid = config.grid
    return lambda session: (
        start_ros2_bridge_process(conf, bridge, grid.resolution, grid.tile_size)
        or start_ros2_bridge(session, bridge, grid.resolution, grid.tile_size))


def run(args: argparse.Namespace) -> int:
    from mrmap.center.config import CenterConfig, RobotEntry, load_center_config
    from mrmap.center.server import run_center
    from mrmap.protocol.errors import MrmapError
    from mrmap.protocol.startup_marks import mark_exec_and_imports

    from ._process import setup_logging, stop_on_signals

    setup_logging(args.verbose)
    mark_exec_and_imports()
    records = None
    # The writer thread holds the GIL through its numba kernels; Zenoh's callback thread
    # needs it for every sample. A shorter switch interval than the default 5 ms keeps the
    # intake flowing while the writer works.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        if args.config is not None:
            config = load_center_config(args.config)
        else:
            ids = (args.robots or "r0,r1,r2").split(",")
            config = CenterConfig(robots=tuple(RobotEntry(r.strip(), (0.0, 0.0, 0.0))
                                               for r in ids if r.strip()))
        if args.fleet:
            config = replace(config, fleet=args.fleet)
        if args.out:
            config = replace(config, out_dir=args.out)
        if args.save_period is not None:
            config = replace(config, save_period_s=args.save_period)
        if not args.loop_closure:
            config = replace(config, loop_closure=False)
        conf = _center_conf(args)
        if args.ledger:
            from mrmap.protocol.registration_records import RegistrationRecords, applied_path

            if config.out_dir is None:
                print("mrmap center: --ledger needs an out folder (--out or out_dir in the "
                      "TOML)", file=sys.stderr)
                return 2
            records = RegistrationRecords(applied_path(config.out_dir))
        stop = stop_on_signals()
        result = run_center(conf, config, stop, records, on_session=_ros2_bridge(args, config,
                                                                          conf))
    except MrmapError as e:
        print(f"mrmap center: {e}", file=sys.stderr)
        return 2
    finally:
        if records is not None:
            records.close()
    print(f"registered {sum(result.registered.values())} scans "
          f"({result.registered}), rejected {result.rejected}, {result.tiles} tiles",
          file=sys.stderr)
    return 0
