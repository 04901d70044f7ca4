"""`mrmap router`: a Zenoh router in Python (mode router) for runs across hosts."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from protocol.endpoints import Role, add_endpoint_arguments

    parser.add_argument("-v", "--verbose", action="store_true")
    add_endpoint_arguments(parser, Role.ROUTER)


def run_router(conf_json5: str, stop) -> None:
    """Serve as a Zenoh router until `stop` (a threading.Event) is set."""
    import logging

    import zenoh

    with zenoh.open(zenoh.Config.from_json5(conf_json5)) as session:
        logging.getLogger("mrmap.router").info("router %s up", session.zid())
        while not stop.wait(0.5):
            pass


def run(args: argparse.Namespace) -> int:
    from protocol.endpoints import config_from_args

    from ._process import setup_logging, stop_on_signals

    setup_logging(args.verbose)
    run_router(config_from_args(args), stop_on_signals())
    return 0
