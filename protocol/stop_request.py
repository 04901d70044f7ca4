"""A stop request a process's signal handler sets: the first signal asks for a clean stop,
a second one (an impatient Ctrl-C, systemd's or docker's repeated TERM) for an urgent one."""

from __future__ import annotations

import threading


class StopRequest(threading.Event):
    """Set by the first signal; `urgent` set by the next: the process then skips whatever
    of its shutdown can be skipped (it still flushes what it acknowledged)."""

    def __init__(self):
        super().__init__()
        self.urgent = threading.Event()

    def request(self) -> None:
        """One more stop signal: the first sets the request, any later one makes it urgent."""
        if self.is_set():
            self.urgent.set()
        self.set()
