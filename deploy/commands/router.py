"""`mrmap router`: a Zenoh router in Python (mode router) for runs across hosts (see
deploy.router for its upstream-link watchdog)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.protocol.endpoints import Role, add_endpoint_arguments

    from ..router import RELINK_AFTER_S

    parser.add_argument("-v", "--verbose", action="store_true")
    parser.add_argument("--relink-after", type=float, default=RELINK_AFTER_S, metavar="S",
                        help="with --connect: reopen the session when it has had no router "
                             "link for S seconds while an upstream endpoint accepts TCP "
                             f"connections (default {RELINK_AFTER_S:g}; 0 disables)")
    add_endpoint_arguments(parser, Role.ROUTER)


def run(args: argparse.Namespace) -> int:
    from mrmap.protocol.endpoints import config_from_args

    from ..router import run_router
    from ._process import setup_logging, stop_on_signals

    setup_logging(args.verbose)
    run_router(config_from_args(args), stop_on_signals(), args.relink_after)
    return 0
