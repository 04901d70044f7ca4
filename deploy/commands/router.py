"""`mrmap router`: a Zenoh router in Python (mode router) for runs across hosts."""

from __future__ import annotations

import argparse

# A router with connect endpoints that has had no router session for this long reopens its
# session: after a blackhole near the lease time Zenoh 1.10 can leave a router-to-router link
# down for good (seen in the partition-10s fault scenario), and a fresh session re-links.
RELINK_AFTER_S = 8.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from protocol.endpoints import Role, add_endpoint_arguments

    parser.add_argument("-v", "--verbose", action="store_true")
    parser.add_argument("--relink-after", type=float, default=RELINK_AFTER_S, metavar="S",
                        help="with --connect: reopen the session after S seconds without any "
                             f"connected router (default {RELINK_AFTER_S:g}; 0 disables)")
    add_endpoint_arguments(parser, Role.ROUTER)


def _has_connect_endpoints(conf_json5: str) -> bool:
    from protocol.endpoints import parse_json5

    try:
        conf = parse_json5(conf_json5)
    except Exception:  # noqa: BLE001 - a config we cannot read: no watchdog, zenoh decides
        return False
    endpoints = (conf.get("connect") or {}).get("endpoints") or []
    if isinstance(endpoints, dict):  # per-mode endpoints
        endpoints = endpoints.get("router") or []
    return bool(endpoints)


def run_router(conf_json5: str, stop, relink_after_s: float = RELINK_AFTER_S) -> None:
    """Serve as a Zenoh router until `stop` (a threading.Event) is set; with connect
    endpoints, reopen the session after `relink_after_s` seconds without a router link."""
    import logging
    import time

    import zenoh

    log = logging.getLogger("mrmap.router")
    watch = relink_after_s > 0 and _has_connect_endpoints(conf_json5)
    while not stop.is_set():
        with zenoh.open(zenoh.Config.from_json5(conf_json5)) as session:
            log.info("router %s up", session.zid())
            last_linked = time.monotonic()
            while not stop.wait(0.5):
                if not watch:
                    continue
                if list(session.info.routers_zid()):
                    last_linked = time.monotonic()
                elif time.monotonic() - last_linked > relink_after_s:
                    log.warning("no router link for %.0f s: reopening the session",
                                relink_after_s)
                    break


def run(args: argparse.Namespace) -> int:
    from protocol.endpoints import config_from_args

    from ._process import setup_logging, stop_on_signals

    setup_logging(args.verbose)
    run_router(config_from_args(args), stop_on_signals(), args.relink_after)
    return 0
