"""Where a driver's frame spends its time before the agent has it, per stage [ms]:

* ``link``: the driver's put (its source timestamp) -> the sample's callback in the agent;
* ``decode``: the callback's decoding (CDR or msgpack) until the frame is queued;
* ``to_agent``: the put -> the agent loop takes the paired frame (link + decode + queue and
  pairing wait + the agent's work on the frames before it).

A driver stream's `stats()` carries `stages_ms` (p50 / p99 / max / n of each) in the agent's
summary, so a benchmark can say which stage the latency comes from. Each list keeps at most
MAX_SAMPLES values (a bounded record of a long run's first frames).
"""

from __future__ import annotations

MAX_SAMPLES = 100_000
# a put stamp this far [s] from the arrival means the two clocks disagree: use the arrival
PLAUSIBLE_LINK_S = 1.0
CLOCK_SLACK_S = 0.005  # a put stamped up to this far [s] after its arrival: clock jitter


def put_time(put_at: float | None, received_at: float) -> float:
    """The frame's capture time [s, Unix]: the publisher's put stamp when it is plausible
    (not more than CLOCK_SLACK_S after the arrival, at most PLAUSIBLE_LINK_S before it),
    else the arrival. Why: across hosts whose clocks are not in sync the put stamp is
    meaningless, and a latency measured from it would be too."""
    if put_at is None or not (-CLOCK_SLACK_S <= received_at - put_at <= PLAUSIBLE_LINK_S):
        return received_at
    return min(put_at, received_at)


class StageTimes:
    """Durations per stage name [s in, ms out]; thread-safe enough for one writer per name
    (list.append is atomic under the GIL)."""

    def __init__(self):
        self._values: dict[str, list[float]] = {}

    def add(self, stage: str, seconds: float) -> None:
        values = self._values.setdefault(stage, [])
        if len(values) < MAX_SAMPLES:
            values.append(seconds)

    def summary(self) -> dict:
        """{stage: {"p50", "p99", "max" [ms], "n"}}."""
        out = {}
        for stage, values in self._values.items():
            v = sorted(values)
            if not v:
                continue
            out[stage] = {"p50": round(1e3 * v[len(v) // 2], 3),
                          "p99": round(1e3 * v[min(len(v) - 1, int(0.99 * len(v)))], 3),
                          "max": round(1e3 * v[-1], 3), "n": len(v)}
        return out
