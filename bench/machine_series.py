"""The whole machine's stolen and idle CPU share per short period while a fleet runs, from
/proc/stat (Linux), so a dropped scan can be joined on what the host took at that instant
(bench.drop_joins), not only on the run's mean steal.

    with MachineSeries(0.25) as series: ...   # then series.rows, or series.write(path)

rows: [t_end (Unix s), steal %, idle %] per period, the shares of all CPUs' time in it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from bench.background_sampler import BackgroundSampler

PERIOD_S = 0.25


def cpu_times() -> list[int] | None:
    """The host's cpu line of /proc/stat (jiffies by state); None where there is none."""
    try:
        with open("/proc/stat") as f:
            return [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def shares(t0: list[int], t1: list[int]) -> tuple[float, float]:
    """(steal %, idle + iowait %) of all CPU time between two /proc/stat cpu lines."""
    d = [b - a for a, b in zip(t0, t1, strict=False)]
    total = sum(d) or 1
    steal = 100.0 * d[7] / total if len(d) > 7 else 0.0
    return steal, 100.0 * (d[3] + d[4]) / total


class MachineSeries(BackgroundSampler):
    def __init__(self, period_s: float = PERIOD_S):
        self.rows: list[list[float]] = []
        self.period_s = float(period_s)
        super().__init__(period_s)

    def _run(self, period_s: float) -> None:
        last = cpu_times()
        while not self._stop.wait(period_s):
            now = cpu_times()
            if last is not None and now is not None:
                steal, idle = shares(last, now)
                self.rows.append([round(time.time(), 3), round(steal, 2), round(idle, 2)])
            last = now

    def write(self, path: Path) -> None:
        Path(path).write_text(json.dumps({"period_s": self.period_s, "fields":
                                          ["t_end", "steal_percent", "idle_percent"],
                                          "rows": self.rows}))
