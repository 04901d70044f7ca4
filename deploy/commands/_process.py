"""Shared bits of the subcommands: logging setup, a stop event set by SIGINT/SIGTERM, and
argument types used by more than one command."""

from __future__ import annotations

import argparse
import faulthandler
import logging
import signal
import threading

from mrmap.protocol.stop_request import StopRequest


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


SHUTDOWN_STACKS_AFTER_S = 10.0  # [s] the fault harness waits 30 s before its kill -9


def stop_on_signals() -> threading.Event:
    """An event set by the first SIGINT or SIGTERM (the process then shuts down cleanly);
    a second one sets its `urgent` (protocol.stop_request: the center then skips what it
    can of its shutdown)."""
    stop = StopRequest()

    def handler(signum, _frame):
        again = stop.is_set()
        logging.getLogger("mrmap").info("signal %d: %s", signum,
                                        "stopping at once" if again else "shutting down")
        stop.request()
        if again:
            return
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


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (robots, segments, scans)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (durations, resolutions)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (0 < value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
    return value
