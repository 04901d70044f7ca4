"""`mrmap sim-robot --robot r0`: a sim2d body publishing raw scan/odom (and its ground truth)
over Zenoh like a hardware driver, for an agent started with `--source zenoh`."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.protocol.endpoints import Role, add_endpoint_arguments

    parser.add_argument("--robot", required=True, help="robot id, e.g. r0")
    parser.add_argument("--fleet", default="default", help="fleet id (key prefix)")
    parser.add_argument("--world", default="office_maze")
    parser.add_argument("--fleet-size", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=120.0,
                        help="simulated seconds (0 = until stopped)")
    parser.add_argument("--fast", action="store_true", help="not paced to real time")
    parser.add_argument("--stop-at", type=float, default=None, metavar="UNIX_TIME",
                        help="paced: publish nothing from this wall-clock time on (every "
                             "driver of a run ending together), exit 1 s later")
    parser.add_argument("--ros2", action="store_true",
                        help="publish as a ROS 2 robot over rmw_zenoh instead: LaserScan on "
                             "/<robot>/scan, Odometry on /<robot>/odom (for `mrmap agent "
                             "--source ros2 --ros-namespace /<robot>`)")
    parser.add_argument("--ros-domain", type=int, default=0, metavar="N")
    parser.add_argument("-v", "--verbose", action="store_true")
    add_endpoint_arguments(parser, Role.MEMBER)


def run_sim_robot(conf_json5: str, robot_id: str, fleet: str, world: str, fleet_size: int,
                  seed: int, duration_s: float, fast: bool, stop, ros2_domain: int | None = None,
                  stop_at: float | None = None) -> int:
    """Drive the body and publish odometry, truth, then the scan of every frame;
    returns the number of scans published."""
    import zenoh

    from mrmap.protocol import keys
    from mrmap.protocol.codec import encode
    from mrmap.protocol.messages import Odometry, PoseStamped
    from mrmap.protocol.session_wait import connect_endpoints, open_waiting
    from mrmap.robot_agent.sources import SimSource, frames_until

    source = SimSource(world, robot_id, fleet_size, seed, duration_s, fast, stop_at=stop_at)
    if ros2_domain is not None:
        from mrmap.deploy.ros2_talker import run_ros2_driver

        return run_ros2_driver(conf_json5, source, robot_id, ros2_domain, stop)
    published = 0
    zconf = zenoh.Config.from_json5(conf_json5)
    where = ", ".join(connect_endpoints(conf_json5)) or "its connect endpoints"
    with open_waiting(lambda: zenoh.open(zconf), where, stop) as session:
        reliable = {"reliability": zenoh.Reliability.RELIABLE,
                    "congestion_control": zenoh.CongestionControl.BLOCK}
        odom_pub = session.declare_publisher(keys.raw_odom_key(fleet, robot_id), **reliable)
        scan_pub = session.declare_publisher(keys.raw_scan_key(fleet, robot_id), **reliable)
        # reliable too: dropped truth samples left the agent pairing scans with a truth up
        # to 1 s old in the all-faults run (its TUM truth then showed a 1.5 m phantom error)
        truth_pub = session.declare_publisher(keys.truth_key(fleet, robot_id), **reliable)
        for frame in frames_until(source, stop):
            # odometry and truth first (an agent pairs each scan with those of its stamp,
            # and waits for them less often this way)
            odom_pub.put(encode(Odometry(robot_id, frame.stamp, frame.odom_pose)))
            truth_pub.put(encode(PoseStamped(robot_id, frame.stamp, frame.true_pose)))
            # stamped at the put: the agent measures its latency from here, as from a
            # ROS 2 driver's attachment (robot_agent.stage_times)
            scan_pub.put(encode(frame.scan), timestamp=session.new_timestamp())
            published += 1
    return published


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.zenoh_config import config_from_args
    from mrmap.protocol.errors import MrmapError

    from ._process import setup_logging, stop_on_signals

    setup_logging(args.verbose)
    try:
        n = run_sim_robot(config_from_args(args), args.robot, args.fleet, args.world,
                          args.fleet_size, args.seed, args.duration, args.fast,
                          stop_on_signals(), args.ros_domain if args.ros2 else None,
                          args.stop_at)
    except MrmapError as e:
        print(f"mrmap sim-robot: {e}", file=sys.stderr)
        return 2
    print(f"sim-robot {args.robot}: published {n} scans", file=sys.stderr)
    return 0
