"""The center's shutdown deadline: from the stop request, the whole shutdown (the queue's
drain, loop closure's last search and re-render, the final save) fits in a budget, since a
supervisor kills a process that outlives its grace period (docker stop: 10 s) and a killed
center saves nothing. Each step has a share of the budget and is cut short or skipped when
its share is spent; what is skipped loses nothing acknowledged (the write-ahead log holds
every acknowledged registration; a queued one is not acknowledged, its robot resends it)."""

from __future__ import annotations

import threading
import time

# [s] stop request -> the final save begins; docker's 10 s grace minus the save and the
# session's close
SHUTDOWN_BUDGET_S = 7.0
# the shares of the budget [fraction] by which each step must be done
DRAIN_SHARE = 0.4  # the writer applies what is queued
LOOPS_TAKE_SHARE = 0.55  # the loop thread takes what the writer offered
LOOPS_SHARE = 0.9  # the loop thread's end-of-run search, optimization and re-render


class ShutdownDeadline:
    """The budget's clock, started at the stop request; `urgent` (a second signal, see
    protocol.stop_request) spends it at once."""

    def __init__(self, budget_s: float = SHUTDOWN_BUDGET_S,
                 urgent: threading.Event | None = None):
        self.budget_s = float(budget_s)
        self._t0 = time.monotonic()
        self._urgent = urgent

    def left(self, share: float = 1.0) -> float:
        """Seconds [s] until `share` of the budget is spent (0 when spent, or urgent)."""
        if self._urgent is not None and self._urgent.is_set():
            return 0.0
        return max(0.0, self._t0 + share * self.budget_s - time.monotonic())

    def spent(self, share: float = 1.0) -> bool:
        return self.left(share) <= 0.0
