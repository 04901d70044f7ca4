"""`mrmap view`: watch the fleet live in a browser page and/or Foxglove (thin shell over
deploy.viewer.process.run_viewer)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def host_port(text: str) -> tuple[str, int]:
    """argparse type for HOST:PORT (port 0: any free one)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT (e.g. 127.0.0.1:8080)")
    return host, int(port)


def add_view_arguments(parser: argparse.ArgumentParser) -> None:
    """The viewer's own flags (also on `mrmap demo --view` and `mrmap replay --view`)."""
    from mrmap.deploy.viewer.fleet import POSE_SOURCES, POSES_FROM_REGISTRATIONS

    parser.add_argument("--http", type=host_port, default=("127.0.0.1", 8080),
                        metavar="HOST:PORT",
                        help="the built-in page's address (default 127.0.0.1:8080)")
    parser.add_argument("--foxglove", type=host_port, default=("127.0.0.1", 8765),
                        metavar="HOST:PORT",
                        help="the Foxglove WebSocket server's address (default "
                             "127.0.0.1:8765; open it in Foxglove or Lichtblick with "
                             "deploy/viewer/foxglove_layout.json)")
    parser.add_argument("--level", type=int, default=0,
                        help="map level shown (0: finest; coarser for large maps)")
    parser.add_argument("--poses", choices=POSE_SOURCES, default=POSES_FROM_REGISTRATIONS,
                        help="the robots' poses from their registrations (default: a few a "
                             "second, nothing more asked of the agents) or from their pose "
                             "stream (every frame, 40 Hz a robot sent to the viewer)")
    # the finest tiles on the agents' keys, every version: what a viewer cost before the
    # center's observer tiles (bench.viewer's with-agent-tiles runs)
    parser.add_argument("--agents-tiles", action="store_true", help=argparse.SUPPRESS)


def add_process_arguments(parser: argparse.ArgumentParser) -> None:
    """`mrmap view` and `mrmap record`: the recording's preset and the process's priority."""
    from mrmap.deploy.viewer.idle_policy import DEFAULT_POLICY, POLICIES
    from mrmap.deploy.viewer.process import DEFAULT_NICE

    parser.add_argument("--preset", choices=("simulation", "real_logs"), default=None,
                        help="with --record: the mapping preset the fleet runs, written into "
                             "the recording for `mrmap replay FILE.mcap` (default: not "
                             "written; the replay then maps with the simulation preset)")
    # the resolved MappingConfig as JSON, from a run that starts the viewer (demo, replay)
    parser.add_argument("--mapping-config-json", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--nice", type=int, default=DEFAULT_NICE, metavar="N",
                        help=f"raise this process's niceness by N (default {DEFAULT_NICE}; "
                             "0: not), so the viewer never takes an agent's turn on the CPU")
    parser.add_argument("--outputs-nice", type=int, default=0, metavar="N",
                        help="with --sched normal: Foxglove and the recording at N more "
                             "niceness than the page (Linux, per thread; default 0): e.g. "
                             "--nice 0 --outputs-nice 10 keeps the page prompt on a busy "
                             "machine (under SCHED_IDLE niceness counts for nothing)")
    parser.add_argument("--sched", choices=POLICIES, default=DEFAULT_POLICY,
                        help="idle (default, Linux): the Python threads under SCHED_IDLE, "
                             "only on CPU the fleet leaves idle (Zenoh's threads at --nice); "
                             "normal: every thread at --nice")


def process_argument_error(command: str, args: argparse.Namespace) -> str | None:
    """The one-line refusal of a bad --level or --nice (`mrmap view` / `mrmap record`), or
    None."""
    if not 0 <= args.level <= 7:
        return f"mrmap {command}: --level {args.level} is not a map level; use 0..7"
    for flag, value in (("--nice", args.nice), ("--outputs-nice", args.outputs_nice)):
        if value < 0:
            return f"mrmap {command}: {flag} {value} would raise the priority; use 0 or more"
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.protocol.endpoints import Role, add_endpoint_arguments

    parser.add_argument("--fleet", default="default", help="fleet id (key prefix)")
    add_view_arguments(parser)
    parser.add_argument("--no-http", dest="no_http", action="store_true",
                        help="no built-in page")
    parser.add_argument("--no-foxglove", dest="no_foxglove", action="store_true",
                        help="no Foxglove server")
    parser.add_argument("--record", type=Path, default=None, metavar="FILE.mcap",
                        help="record what the viewer sees (map as Grid, poses, scans, "
                             "stats) into an MCAP file with Foxglove schemas")
    add_process_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true")
    add_endpoint_arguments(parser, Role.MEMBER)


def viewer_config(args: argparse.Namespace):
    from mrmap.deploy.viewer.fleet import POSES_FROM_REGISTRATIONS
    from mrmap.deploy.viewer.idle_policy import NORMAL, idle_policy_wanted
    from mrmap.deploy.viewer.process import ViewerConfig

    return ViewerConfig(fleet=args.fleet, level=args.level,
                        http=None if getattr(args, "no_http", False) else args.http,
                        foxglove=None if getattr(args, "no_foxglove", False)
                        else args.foxglove,
                        record=getattr(args, "record", None),
                        preset=getattr(args, "preset", None),
                        mapping_config=getattr(args, "mapping_config_json", None),
                        outputs_nice=getattr(args, "outputs_nice", 0),
                        idle_policy=idle_policy_wanted(getattr(args, "sched", NORMAL)),
                        poses=getattr(args, "poses", POSES_FROM_REGISTRATIONS),
                        agents_tiles=getattr(args, "agents_tiles", False))


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.viewer.process import lower_priority, run_viewer
    from mrmap.protocol.endpoints import config_from_args
    from mrmap.protocol.errors import MrmapError

    from ._process import setup_logging, stop_on_signals

    setup_logging(args.verbose)
    error = process_argument_error("view", args)
    if error is not None:
        print(error, file=sys.stderr)
        return 2
    lower_priority(args.nice)
    try:
        config = viewer_config(args)
        conf = config_from_args(args)
        stop = stop_on_signals()

        def ready(addresses) -> None:
            for label, url in (("page", addresses.http_url),
                               ("foxglove", addresses.foxglove_url)):
                if url:
                    print(f"mrmap view: {label} at {url}", flush=True)
        run_viewer(conf, config, stop, on_ready=ready)
    except MrmapError as e:  # ViewerError: an address taken, a file not writable
        print(f"mrmap view: {e}", file=sys.stderr)
        return 2
    return 0


