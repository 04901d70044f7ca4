"""Between a block's sequential runs: the next run starts only once the previous run's
processes are gone and the host's CPU is back to what it was when the block began, and each
run says how much CPU the host spent on things not of this bench while it ran.

Why: a block compares runs one after the other, so whatever one run leaves on the host
(a child still exiting, a grandchild the center started and left, the kernel's work after
it) lands on the next run, whichever mode that is. The bench process makes itself the
subreaper of its descendants (`become_subreaper`), so a grandchild orphaned by its parent's
exit is still ours to wait for rather than init's. The host's share is measured over
QUIET_WINDOW_S windows of /proc/stat and compared with the block's start (`quiet`): on a
shared machine others' work may never go away, so the wait is bounded (SETTLE_MAX_S) and
what the host did beside the run is kept in its figures (`ForeignCpu`) instead.
"""

from __future__ import annotations

import ctypes
import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path

from bench.machine_series import cpu_times

PR_SET_CHILD_SUBREAPER = 36  # linux/prctl.h
QUIET_WINDOW_S = 1.0  # [s] one reading of the host's busy share
QUIET_MARGIN = 0.10  # the host is back when busy at most this share of it above the start
SETTLE_MAX_S = 30.0  # [s] then the run starts anyway (settled False says so)
PROCESS_POLL_S = 0.05  # [s]


def become_subreaper() -> bool:
    """Make this process the reaper of its orphaned descendants (Linux); whether it is."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _parents() -> dict[int, int]:
    out = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
                out[int(entry)] = int(stat[stat.rindex(")") + 2:].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    return out


def descendants(root: int | None = None) -> list[int]:
    """The pids of every process below `root` (None: this one), from /proc."""
    children: dict[int, list[int]] = {}
    for pid, ppid in _parents().items():
        children.setdefault(ppid, []).append(pid)
    out, todo = [], [os.getpid() if root is None else root]
    while todo:
        for pid in children.get(todo.pop(), ()):
            out.append(pid)
            todo.append(pid)
    return sorted(out)


def _reap(pids) -> None:
    """Collect the exit of those of pids that are this process's exited children (an
    orphan reparented to the subreaper stays a zombie until then)."""
    for pid in pids:
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            continue


def host_jiffies() -> tuple[int, int]:
    """(all, idle + iowait) jiffies of the host so far, /proc/stat's first line."""
    values = (cpu_times() or [0] * 8)[:8]  # guest time is in user's already: not summed
    return sum(values), values[3] + values[4]


def busy_share(window_s: float = QUIET_WINDOW_S) -> float:
    """The host's busy share (0..1 of all its cores) over the next window_s [s]."""
    total0, idle0 = host_jiffies()
    time.sleep(window_s)
    total1, idle1 = host_jiffies()
    return 1.0 - (idle1 - idle0) / max(1, total1 - total0)


def quiet(share: float, start_share: float, margin: float = QUIET_MARGIN) -> bool:
    """Whether a busy share is back to the block's start (within margin of the host)."""
    return share <= start_share + margin


def settle(start_share: float, max_wait_s: float = SETTLE_MAX_S,
           margin: float = QUIET_MARGIN, window_s: float = QUIET_WINDOW_S) -> dict:
    """Wait until no descendant of this process is left and the host is quiet() against
    start_share, at most max_wait_s [s]. Returns {"leftover_processes": how many were there
    at the call, "settle_wait_s", "busy_share": the last window's, "settled": both held}."""
    t0 = time.monotonic()
    deadline = t0 + max_wait_s
    leftover = descendants()
    while True:
        left = descendants()
        _reap(left)
        if not left or time.monotonic() >= deadline:
            break
        time.sleep(PROCESS_POLL_S)
    share = None
    while time.monotonic() < deadline or share is None:
        share = busy_share(window_s)
        if quiet(share, start_share, margin):
            break
    return {"leftover_processes": len(leftover),
            "settle_wait_s": round(time.monotonic() - t0, 2),
            "busy_share": round(share, 3),
            "settled": not descendants() and quiet(share, start_share, margin)}


@dataclass
class ForeignCpu:
    """The host's CPU over a `with` block that was not this process's or its reaped
    children's [% of one core]: others' work beside a run, and anything of ours left
    running unreaped."""

    percent: float | None = None

    def __enter__(self):
        self._host0 = host_jiffies()
        self._own0 = _own_cpu_s()
        self._wall0 = time.monotonic()
        return self

    def __exit__(self, *exc) -> None:
        total1, idle1 = host_jiffies()
        total0, idle0 = self._host0
        ticks = os.sysconf("SC_CLK_TCK")
        host_busy_s = ((total1 - total0) - (idle1 - idle0)) / ticks
        own_s = _own_cpu_s() - self._own0
        wall = time.monotonic() - self._wall0
        self.percent = round(100.0 * max(0.0, host_busy_s - own_s) / wall, 2) if wall > 0 \
            else None


def _own_cpu_s() -> float:
    """CPU seconds of this process and its reaped children so far."""
    return sum(u.ru_utime + u.ru_stime for u in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))
