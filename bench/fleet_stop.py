"""One stop for a benchmark fleet's sources, and what counts.

The rule: every source of a run (the agents' simulated sensors, or the drivers) is given one
instant, `--stop-at T` (robot_agent.sources.SimSource); none captures anything from T on,
and each process stays up SimSource.SETTLE_AFTER_STOP_S after T before it closes. Only
registrations captured before T count. So no agent or driver closes (its summary files, its
session) while another's last registrations are still in flight, and the run's figure holds
the fleet running, not its teardown. T is planned at the launch, a start-up allowance plus
the run's duration ahead; a source ready later senses for less than the duration (each
robot's `sensed_s` in the benchmark's JSON says how long it ran before T).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

STOP_FILE = "stop_at.json"  # {"stop_at": T [s, Unix time]} in the run's out folder


def plan_stop(out: Path, start_allowance_s: float, duration_s: float) -> float:
    """The run's stop instant [s, Unix time], start_allowance_s + duration_s from now,
    written into out/STOP_FILE for bench.latency_stages."""
    stop_at = time.time() + start_allowance_s + duration_s
    out.mkdir(parents=True, exist_ok=True)
    (out / STOP_FILE).write_text(json.dumps({"stop_at": stop_at}))
    return stop_at


def stop_of(out: Path) -> float | None:
    """The run's stop instant, or None for a run without one (older runs, --fast)."""
    path = out / STOP_FILE
    return float(json.loads(path.read_text())["stop_at"]) if path.exists() else None


def latencies_before(summaries, stop_at: float | None) -> list[float]:
    """Capture -> ack [ms] of every registration captured before stop_at (None: all), from
    the agents' summaries (their registration_timeline: seq, capture, put, ack)."""
    return [1e3 * (ack - capture) for s in summaries
            for _seq, capture, _put, ack in s.get("registration_timeline", [])
            if stop_at is None or capture < stop_at]


def sensing_windows(summaries, stop_at: float | None) -> dict:
    """Per robot: its first registration's capture before the stop [s] (how long it sensed
    before the one stop) and its registrations counted."""
    out = {}
    for s in summaries:
        captures = [c for _seq, c, _put, _ack in s.get("registration_timeline", [])
                    if stop_at is None or c < stop_at]
        out[s["robot_id"]] = {
            "sensed_s": round(stop_at - min(captures), 2) if stop_at and captures else None,
            "counted": len(captures)}
    return out
