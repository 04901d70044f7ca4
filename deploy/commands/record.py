"""`mrmap record --out FILE.mcap`: record a live fleet (a viewer with no page and no
Foxglove server: deploy.viewer.process.run_viewer with record set)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.protocol.endpoints import Role, add_endpoint_arguments

    parser.add_argument("--out", type=Path, required=True, metavar="FILE.mcap",
                        help="the MCAP file (overwritten)")
    parser.add_argument("--fleet", default="default", help="fleet id (key prefix)")
    parser.add_argument("--level", type=int, default=0,
                        help="map level recorded as the Grid (0: finest)")
    from .view import add_process_arguments

    add_process_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true")
    add_endpoint_arguments(parser, Role.MEMBER)


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.viewer.idle_policy import idle_policy_wanted
    from mrmap.deploy.viewer.process import ViewerConfig, lower_priority, run_viewer
    from mrmap.protocol.endpoints import config_from_args
    from mrmap.protocol.errors import MrmapError

    from ._process import setup_logging, stop_on_signals
    from .view import process_argument_error

    setup_logging(args.verbose)
    if args.out.suffix != ".mcap":
        print(f"mrmap record: --out {args.out} must end in .mcap", file=sys.stderr)
        return 2
    error = process_argument_error("record", args)
    if error is not None:
        print(error, file=sys.stderr)
        return 2
    lower_priority(args.nice)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        stop = stop_on_signals()
        run_viewer(config_from_args(args),
                   ViewerConfig(fleet=args.fleet, level=args.level, http=None, foxglove=None,
                                record=args.out, preset=args.preset,
                                mapping_config=args.mapping_config_json,
                                outputs_nice=args.outputs_nice,
                                idle_policy=idle_policy_wanted(args.sched)), stop)
    except MrmapError as e:
        print(f"mrmap record: {e}", file=sys.stderr)
        return 2
    print(f"mrmap record: wrote {args.out}", file=sys.stderr)
    return 0
