"""A sampler that reads /proc on a thread of its own while a fleet runs: started by
`with`, stopped (and joined) when the block ends. Subclasses give `_run(period_s)`, which
loops until `self._stop` is set."""

from __future__ import annotations

import os
import threading


class BackgroundSampler:
    def __init__(self, period_s: float):
        self._hz = os.sysconf("SC_CLK_TCK")  # /proc's CPU times are in these ticks
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self, period_s: float) -> None:
        raise NotImplementedError
