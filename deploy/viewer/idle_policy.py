"""The viewer and recorder under Linux's SCHED_IDLE policy (`--sched idle`, the default).

An observer must use only CPU the fleet leaves idle: a SCHED_IDLE thread runs only when no
normal thread wants the core, and a waking agent preempts it at once, so the viewer cannot
delay an agent's scan, whatever its niceness (a niced thread still takes a share of a
contended core).
The policy is per thread on Linux and threads inherit it from the thread that starts them.
Zenoh's own threads (its runtimes' app-, net-, acc-, rx-, tx- threads, which start the link
threads themselves) are kept at the process's niceness: they only move bytes into ring
channels, and a starved receiving thread would back up its links, so that the agents'
reliable registration puts to the viewer block (up to seconds: bench.viewer_link).
`use_idle_policy` is called once the session is open and before the page's,
Foxglove's and the recorder's threads start (they inherit it). Leaving SCHED_IDLE needs
privileges (RLIMIT_NICE), so `--sched normal` must be chosen at start.
"""

from __future__ import annotations

import logging
import os
import threading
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


# thread names (comm, up to the first "-") of Zenoh's tokio runtimes
ZENOH_RUNTIME_THREADS = frozenset({"app", "net", "acc", "rx", "tx"})


def thread_name(tid: int, pid: int | None = None) -> str:
    path = f"/proc/self/task/{tid}/comm" if pid is None else f"/proc/{pid}/task/{tid}/comm"
    try:
        return Path(path).read_text().strip()
    except OSError:
        return ""


def is_zenoh_runtime_thread(tid: int, pid: int | None = None) -> bool:
    name = thread_name(tid, pid)
    head, sep, tail = name.partition("-")
    return bool(sep) and head in ZENOH_RUNTIME_THREADS and tail.isdigit()


def use_idle_policy(keep=None) -> int:
    """Put every thread of this process under SCHED_IDLE but those keep(tid) is true for
    (None: every thread); the calling thread always. Returns how many were set (0 where
    the policy does not exist: the process runs as it is, with a warning)."""
    if not idle_policy_supported():
        log.warning("no SCHED_IDLE on this system: the viewer runs at its niceness only")
        return 0
    param = os.sched_param(0)
    done = 0
    me = threading.get_native_id()
    for tid in thread_ids() or [me]:
        if tid != me and keep is not None and keep(tid):
            continue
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


def idle_policy_wanted(policy: str) -> bool:
    """`--sched`: IDLE (ViewerConfig.idle_policy), NORMAL: the niceness only."""
    return policy == IDLE
