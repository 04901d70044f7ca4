"""A child process that ends with the process that started it.

The rule: a helper process (a router behind a relay, a kernel compile, a fleet's child) asks
Linux to send it `sig` when its parent dies, so a parent that is killed leaves no orphan
behind; elsewhere (or without libc) nothing happens and the parent's own cleanup is all.
"""

from __future__ import annotations

import contextlib
import signal
import sys


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """This process gets `sig` when its parent ends (Linux PR_SET_PDEATHSIG); usable as a
    Popen preexec_fn (it runs in the child before exec) or called by the child itself."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(sig))
