"""The viewer and recorder under Linux's SCHED_IDLE policy (`--sched idle`, the default).

An observer must use only CPU the fleet leaves idle: a SCHED_IDLE thread runs only when no
normal thread wants the core, and a waking agent preempts it at once, so the viewer cannot
delay an agent's scan, whatever its niceness (nice 10 still takes ~10 % of a contended core).
The policy is per thread on Linux and threads inherit it from the thread that starts them:
`use_idle_policy` sets it on every thread the process has, so Zenoh's, the page's, the
Foxglove SDK's and the recorder's threads started later inherit it too. Leaving SCHED_IDLE
needs privileges (RLIMIT_NICE), so `--sched normal` must be chosen at start.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger("mrmap.viewer")

IDLE = "idle"
NORMAL = "normal"
POLICIES = (IDLE, NORMAL)
DEFAULT_POLICY = IDLE


def idle_policy_supported() -> bool:
    return hasattr(os, "SCHED_IDLE") and hasattr(os, "sched_setscheduler")


def thread_ids(pid: int | None = None) -> list[int]:
    """The kernel thread ids of process `pid` (None: this one), from /proc."""
    root = Path("/proc/self/task" if pid is None else f"/proc/{pid}/task")
    try:
        return sorted(int(p.name) for p in root.iterdir())
    except OSError:
        return []


def use_idle_policy() -> int:
    """Put every thread of this process under SCHED_IDLE; returns how many were set (0 where
    the policy does not exist: the process runs as it is, with a warning)."""
    if not idle_policy_supported():
        log.warning("no SCHED_IDLE on this system: the viewer runs at its niceness only")
        return 0
    param = os.sched_param(0)
    done = 0
    for tid in thread_ids() or [0]:
        try:
            os.sched_setscheduler(tid, os.SCHED_IDLE, param)
            done += 1
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
        except OSError as e:  # a sandbox refusing it: run as it is
            log.warning("could not put the viewer under SCHED_IDLE: %s", e)
            return done
    return done


def threads_not_idle(pid: int | None = None) -> list[int]:
    """The threads of `pid` (None: this process) whose policy is not SCHED_IDLE."""
    out = []
    for tid in thread_ids(pid):
        try:
            if os.sched_getscheduler(tid) != os.SCHED_IDLE:
                out.append(tid)
        except ProcessLookupError:
            continue
    return out


def apply_policy(policy: str) -> int:
    """`--sched`: IDLE puts the process under SCHED_IDLE (use_idle_policy), NORMAL leaves
    it to its niceness; returns the threads set."""
    return use_idle_policy() if policy == IDLE else 0
