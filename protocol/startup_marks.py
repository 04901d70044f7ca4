"""Start-up timeline marks: one log line per stage of a process's start,
``startup <stage> t=<unix time [s]> exec+<s since the process began> cpu=<its CPU [s]>``
(CPU time of all its threads so far: what a stage costs whatever the load), so a benchmark
can lay every process of a run on one clock (bench.startup_timeline reads them from the
children's logs and the demo's stderr). Log lines only, at info on ``mrmap.startup``: a
process that logs warnings only shows none of them. No state: each call reads the clock.
"""

from __future__ import annotations

import logging
import os
import re
import time

log = logging.getLogger("mrmap.startup")

# what bench.startup_timeline parses (the stage, the Unix time)
MARK_PATTERN = re.compile(r"startup (?P<stage>[a-z_]+) t=(?P<t>\d+\.\d+)"
                          r"(?: exec\+\S+ s cpu=(?P<cpu>\d+\.\d+))?")


def exec_epoch() -> float | None:
    """Unix time [s] at which the kernel started this process (Linux: /proc, resolution
    1/CLK_TCK, 10 ms); None where /proc is not there."""
    try:
        with open("/proc/self/stat") as f:
            # field 22, starttime [clock ticks after boot]; the command name (field 2) may
            # hold spaces, so count from its closing parenthesis
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime_s = float(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return time.time() - uptime_s + start_ticks / os.sysconf("SC_CLK_TCK")


def mark(stage: str, at: float | None = None) -> None:
    """Log that this process reached `stage` (lower case and underscores) at Unix time `at`
    [s] (None: now)."""
    t = time.time() if at is None else at
    began = exec_epoch()
    since = f"{t - began:.3f}" if began is not None else "?"
    log.info("startup %s t=%.3f exec+%s s cpu=%.3f", stage, t, since, time.process_time())


def mark_exec_and_imports() -> None:
    """The first two marks of a command: when the process began (`exec`) and now, its
    modules imported (`imports`)."""
    began = exec_epoch()
    if began is not None:
        mark("exec", began)
    mark("imports")
