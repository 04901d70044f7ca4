"""Shared bits of the long-running subcommands: logging setup and a stop event set by
SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import signal
import threading


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


def stop_on_signals() -> threading.Event:
    """An event set by the first SIGINT or SIGTERM (the process then shuts down cleanly)."""
    stop = threading.Event()

    def handler(signum, _frame):
        logging.getLogger("mrmap").info("signal %d: shutting down", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop
