"""`mrmap agent --robot r0`: one robot's agent (thin shell over robot_agent.agent.run_agent)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mrmap.deploy.commands._process import gate_thresholds

SWITCH_INTERVAL_S = 0.0005


def _pose(text: str) -> tuple[float, float, float]:
    try:
        x, y, th = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"pose {text!r} is not 'x,y,theta'") from None
    return x, y, th


def _scan_range(text: str) -> tuple[int, int | None]:
    try:
        a, b = text.split(":")
        return int(a or 0), (int(b) if b else None)
    except ValueError:
        raise argparse.ArgumentTypeError(f"scan range {text!r} is not 'A:B'") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.protocol.endpoints import Role, add_endpoint_arguments

    parser.add_argument("--robot", required=True, help="robot id, e.g. r0")
    parser.add_argument("--fleet", default="default", help="fleet id (key prefix)")
    parser.add_argument("--source", choices=("sim", "zenoh", "log", "ros2"), default="sim",
                        help="sim: in-process sim2d body (default); zenoh: raw scan/odom "
                             "topics from a driver (mrmap sim-robot or a real robot); log: a "
                             "CARMEN log or ROS bag (--log, --log-scans); ros2: a ROS 2 "
                             "robot's LaserScan / Odometry over rmw_zenoh")
    parser.add_argument("--ros-domain", type=int, default=0, metavar="N",
                        help="ros2 source: ROS_DOMAIN_ID (default %(default)s)")
    parser.add_argument("--ros-namespace", default="", metavar="NS",
                        help="ros2 source: the robot's namespace, e.g. /r0 (default: none)")
    parser.add_argument("--scan-topic", default=None, metavar="TOPIC",
                        help="ros2 source: LaserScan topic (default scan); log source with a "
                             "bag: its LaserScan topic (default: the bag's only one)")
    parser.add_argument("--odom-topic", default=None, metavar="TOPIC",
                        help="ros2 source: Odometry topic (default odom); bag: as --scan-topic")
    parser.add_argument("--laser-offset", type=_pose, default=None, metavar="X,Y,YAW",
                        help="the laser's mount on the robot [m, m, rad] (bag default: "
                             "/tf_static; ros2 default: none)")
    parser.add_argument("--log", type=Path, default=None, metavar="FILE",
                        help="log source: the CARMEN log (plain or .gz)")
    parser.add_argument("--log-scans", type=_scan_range, default=(0, None), metavar="A:B",
                        help="log source: replay scans A..B-1 only (default: all)")
    parser.add_argument("--usable-range", type=float, default=None, metavar="M",
                        help="ranges beyond this are no-hit beams [m] (default: the mapping "
                             "config's)")
    parser.add_argument("--gate", type=gate_thresholds, default=None, metavar="M,RAD",
                        help="registration gate: register after moving M metres or RAD "
                             "radians (default: the mapping config's, per matcher)")
    parser.add_argument("--world", default="office_maze", help="sim2d world (sim source)")
    parser.add_argument("--fleet-size", type=int, default=3,
                        help="robots in the world's default fleet (the spec of robot k)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=120.0,
                        help="simulated seconds (sim source; 0 = until stopped)")
    parser.add_argument("--fast", action="store_true",
                        help="sim source as fast as possible (the agent then waits for acks)")
    parser.add_argument("--fleet-bodies", action="store_true",
                        help="sim source: simulate the whole fleet so this robot's scans see "
                             "the other robots (the serial pipeline's world; costs the "
                             "simulation of every robot in every agent)")
    parser.add_argument("--initial-pose", type=_pose, default=None, metavar="X,Y,THETA",
                        help="known initial pose (default: the sim spec's start pose)")
    parser.add_argument("--matcher", choices=("hector", "gmapping"), default="hector")
    parser.add_argument("--no-odom", dest="use_odometry", action="store_false")
    parser.add_argument("--no-odom-prior", dest="odometry_prior", action="store_false",
                        help="--source log or zenoh: hector without the real logs' odometry "
                             "prior (mapping.presets.LOG_ODOMETRY_PRIOR)")
    parser.add_argument("--max-unacked", type=int, default=1,
                        help="fast mode: registrations in flight before waiting for acks")
    parser.add_argument("--drop-late", type=float, default=0.0, metavar="S",
                        help="paced sim source: drop scans the agent is more than S late for "
                             "(like a real driver); a driver's stream (zenoh, ros2): drop a "
                             "scan captured more than S ago when a newer one waits; default "
                             "0 = never drop")
    parser.add_argument("--install-period", type=float, default=None, metavar="S",
                        help="paced runs: a subscribed tile is installed from the center at "
                             "most every S seconds (default 0.5; the robot's own scans are in "
                             "its replica at once)")
    parser.add_argument("--start-at", type=float, default=None, metavar="UNIX_TIME",
                        help="paced sim source: start sensing at this wall-clock time (every "
                             "agent of a run on one clock); default: when ready")
    parser.add_argument("--stop-at", type=float, default=None, metavar="UNIX_TIME",
                        help="paced sim source: capture nothing from this wall-clock time on "
                             "(every agent of a run ending together), exit 1 s later")
    parser.add_argument("--idle-exit", type=float, default=0.0, metavar="S",
                        help="zenoh source: exit after S seconds without a scan (once scans "
                             "came); default 0 = run until stopped")
    parser.add_argument("--out", type=Path, default=None,
                        help="write robot_<id>.tum (+ .truth.tum) and agent_<id>.json here")
    parser.add_argument("--state-dir", type=Path, default=None, metavar="DIR",
                        help="the durable outbox's folder (unacknowledged registrations, "
                             "resent after a restart); default <out>/state, or "
                             "~/.mrmap/state/<robot> without --out")
    parser.add_argument("--outbox-max", type=int, default=20_000, metavar="N",
                        help="registrations kept unacknowledged at most; beyond, the oldest "
                             "are dropped (counted in the result's outbox.dropped)")
    parser.add_argument("--no-resume", dest="resume", action="store_false",
                        help="start from --initial-pose even if the center has registered "
                             "this robot before (default: resume from the center's last pose)")
    parser.add_argument("--unknown-start", action="store_true",
                        help="the robot's start is unknown: it maps in its own frame from "
                             "(0, 0, 0) until the center places it (its roster entry has no "
                             "initial_pose)")
    parser.add_argument("--ledger", action="store_true",
                        help="with --out: record every registration created in "
                             "<out>/registrations_created_<robot>.jsonl (the fault harness's "
                             "exactly-once check)")
    parser.add_argument("-v", "--verbose", action="store_true")
    add_endpoint_arguments(parser, Role.MEMBER)


def agent_config(args: argparse.Namespace):
    """The AgentConfig of parsed `mrmap agent` arguments."""
    from dataclasses import replace

    from mrmap.mapping.config_check import check_config
    from mrmap.mapping.matching import MatcherKind
    from mrmap.mapping.presets import simulation, with_gate, with_odometry_prior, with_usable_range
    from mrmap.robot_agent.config import AgentConfig, AgentTuning, RosConfig, SourceKind

    mapping = simulation()
    if args.source in ("log", "zenoh", "ros2") and args.odometry_prior:
        # a driver's stream (a real robot, or a sim-robot showing the robot only its own
        # body) as the real logs: without the prior, a robot starting down an empty corridor
        # slid along it (serial, office_maze r2 alone: ATE 0.126 / 0.078 m on seeds 0 / 1,
        # 0.035 with it; the in-process sim sees the fleet's bodies there and keeps it off)
        mapping = replace(mapping, hector=with_odometry_prior(mapping.hector))
    mapping = with_gate(with_usable_range(mapping, args.usable_range), args.gate)
    return check_config(AgentConfig(
        robot_id=args.robot, fleet=args.fleet, source=SourceKind(args.source),
        world=args.world, fleet_size=args.fleet_size, seed=args.seed,
        duration_s=args.duration, fast=args.fast, fleet_bodies=args.fleet_bodies,
        initial_pose=args.initial_pose, unknown_start=args.unknown_start,
        matcher=MatcherKind(args.matcher), use_odometry=args.use_odometry,
        mapping=mapping,
        log_path=args.log, log_first=args.log_scans[0], log_stop=args.log_scans[1],
        ros=RosConfig(args.ros_domain, args.ros_namespace, args.scan_topic, args.odom_topic,
                      args.laser_offset),
        out_dir=args.out, max_unacked=args.max_unacked, drop_late_s=args.drop_late,
        start_at=args.start_at, stop_at=args.stop_at,
        idle_exit_s=args.idle_exit,
        state_dir=args.state_dir or (args.out / "state" if args.out is not None
                                     else Path.home() / ".mrmap" / "state" / args.robot),
        outbox_max_pending=args.outbox_max, resume=args.resume,
        tuning=AgentTuning() if args.install_period is None
        else AgentTuning(install_period_s=args.install_period)), "mrmap agent")


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.zenoh_config import config_from_args
    from mrmap.protocol.errors import MrmapError
    from mrmap.protocol.startup_marks import mark_exec_and_imports
    from mrmap.robot_agent.agent import run_agent

    from ._process import setup_logging, stop_on_signals

    setup_logging(args.verbose)
    mark_exec_and_imports()
    # matching holds the GIL through numba; Zenoh's callbacks (tiles, acks) need it too
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    config = agent_config(args)
    if args.ledger and config.out_dir is None:
        print("mrmap agent: --ledger needs --out (the folder of its records file)",
              file=sys.stderr)
        return 2
    if args.unknown_start and args.initial_pose is not None:
        print("mrmap agent: --unknown-start and --initial-pose contradict each other; give "
              "one (an unknown start starts at 0,0,0 in its own frame)", file=sys.stderr)
        return 2
    records = None
    try:
        conf = config_from_args(args)
        if args.ledger:
            from mrmap.protocol.registration_records import RegistrationRecords, created_path

            records = RegistrationRecords(created_path(config.out_dir, config.robot_id))
        stop = stop_on_signals()
        result = run_agent(conf, config, stop, records)
    except MrmapError as e:
        print(f"mrmap agent: {e}", file=sys.stderr)
        return 2
    finally:
        if records is not None:
            records.close()
    s = result.summary()
    print(f"robot {result.robot_id}: {result.scans} scans, {result.registrations} registered, "
          f"{result.acked} acked, latency p50 {s['latency_ms']['p50']:.1f} ms "
          f"p99 {s['latency_ms']['p99']:.1f} ms", file=sys.stderr)
    return 0 if result.acked == result.registrations else 1
