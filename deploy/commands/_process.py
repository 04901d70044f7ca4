"""Shared bits of the subcommands: logging setup, a stop event set by SIGINT/SIGTERM, and
argument types used by more than one command."""

from __future__ import annotations

import argparse
import faulthandler
import logging
import signal
import threading


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


SHUTDOWN_STACKS_AFTER_S = 10.0  # [s] the fault harness waits 30 s before its kill -9


def stop_on_signals() -> threading.Event:
    """An event set by the first SIGINT or SIGTERM (the process then shuts down cleanly)."""
    stop = threading.Event()

    def handler(signum, _frame):
        logging.getLogger("mrmap").info("signal %d: shutting down", signum)
        stop.set()
        # still here this long after: every thread's stack to stderr (the log), from
        # faulthandler's own thread, so a shutdown that hangs says where (a fault run's
        # agent once outlived its 5 s and was killed -9 without a trace)
        faulthandler.dump_traceback_later(SHUTDOWN_STACKS_AFTER_S, exit=False)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def gate_thresholds(text: str) -> tuple[float, float]:
    """argparse type for --gate 'metres,radians' (registration gate thresholds)."""
    try:
        d, a = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"gate {text!r} is not 'metres,radians'") from None
    if not (d >= 0 and a >= 0):
        raise argparse.ArgumentTypeError(f"gate {text!r}: both must be >= 0")
    return d, a
