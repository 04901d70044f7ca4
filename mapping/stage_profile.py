"""Where a serial pipeline's time goes, per scan and per stage (issue 19's profile).

`profile_serial` runs scans through a SerialMapper whose trackers and RegisterScan are timed:
PositionUpdate (the odometry increment and Eq. 4), Optimization split into the hector
kernel's levels and the Python around the kernel (the matcher wrapper, the slide check and
rescue logic, the numba dispatch), the gate, RegisterScan, and the rest of the per-scan
Python (the tracker's and the pipeline's bookkeeping). Stage times are CPU time of this
thread (time.thread_time_ns: the machine is shared), minus the timer's own cost measured in
the same run. The kernel's per-level split comes from the cycle counter inside it
(HectorMatcher.level_stats): each level's share of the Optimization stage's wall time
(a preemption lands in a part in proportion to its duration, so shares stay fair on a
loaded machine), applied to the stage's CPU time. The timers cost a little:
`profiled_scans_per_cpu_s` is below an untimed run's figure.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .cycles import cycles_per_second
from .pipeline import SerialMapper
from .tracking import RobotTracker

_now = time.thread_time_ns
_wall = time.perf_counter_ns


@dataclass
class StageTotals:
    """Accumulated CPU ns per stage, the Optimization calls' cycles, and counts."""

    ns: dict = field(default_factory=lambda: dict.fromkeys(
        ("position_update", "optimize", "gate", "register", "scan"), 0))
    calls: dict = field(default_factory=lambda: dict.fromkeys(
        ("position_update", "optimize", "gate", "register", "scan"), 0))
    optimize_wall_ns: int = 0  # wall time of the Optimization calls (the levels' base)

    def add(self, stage: str, ns: int) -> None:
        self.ns[stage] += ns
        self.calls[stage] += 1


class ProfiledTracker(RobotTracker):
    """A RobotTracker whose PositionUpdate, Optimization and gate are timed into `totals`
    (set by profile_serial before the first scan). It runs the staged path (the fused one
    has no stages to time)."""

    totals: StageTotals
    fused_hector = False

    def _increment(self, scan, odom):
        t0 = _now()
        out = super()._increment(scan, odom)
        self.totals.add("position_update", _now() - t0)
        return out

    def position_update(self, increment):
        t0 = _now()
        out = super().position_update(increment)
        self.totals.add("position_update", _now() - t0)
        return out

    def optimize(self, store, scan, prediction, increment, measured):
        w0, t0 = _wall(), _now()
        out = super().optimize(store, scan, prediction, increment, measured)
        self.totals.add("optimize", _now() - t0)
        self.totals.optimize_wall_ns += _wall() - w0
        return out


class _TimedGate:
    """The tracker's gate with should_register timed."""

    def __init__(self, gate, totals: StageTotals):
        self._gate, self._totals = gate, totals

    def should_register(self, pose) -> bool:
        t0 = _now()
        out = self._gate.should_register(pose)
        self._totals.add("gate", _now() - t0)
        return out


def timer_cost_ns(reads: int = 20_000) -> float:
    """CPU ns of one time.thread_time_ns read (what each timed stage over-counts)."""
    t0 = _now()
    for _ in range(reads):
        _now()
    return (_now() - t0) / (reads + 1)


def profile_serial(mapper_args: dict, scans) -> dict:
    """Run (robot_id, scan, odom_pose) items through SerialMapper(**mapper_args) with every
    stage timed; returns {stage: us per scan} (see the module docstring), the per-level
    steps, and the profiled run's scans per CPU second."""
    totals = StageTotals()
    mapper = SerialMapper(**mapper_args, tracker_class=ProfiledTracker)
    for rid in mapper.robot_ids:
        tracker = mapper.tracker(rid)
        tracker.totals = totals
        tracker.gate = _TimedGate(tracker.gate, totals)
    register = mapper.register

    def timed_register(*args):
        t0 = _now()
        register(*args)
        totals.add("register", _now() - t0)

    mapper.register = timed_register
    process = mapper.process
    cpu0 = time.process_time()
    for rid, scan, odom in scans:
        t0 = _now()
        process(rid, scan, odom)
        totals.add("scan", _now() - t0)
    cpu = time.process_time() - cpu0
    timer = timer_cost_ns()
    return _report(totals, mapper, timer, cpu, cycles_per_second() / 1e9)


def _report(totals: StageTotals, mapper: SerialMapper, timer_ns: float, cpu_s: float,
            cycles_per_ns: float) -> dict:
    n = max(1, totals.calls["scan"])
    ns, calls = totals.ns, totals.calls

    def us(stage: str) -> float:  # per scan, the timer's own cost taken out
        return max(0.0, ns[stage] - calls[stage] * timer_ns) / n / 1e3

    # the stages nested in a scan each cost the scan's timer two more reads
    nested = sum(calls[s] for s in ("position_update", "optimize", "gate", "register"))
    scan_us = max(0.0, ns["scan"] - (calls["scan"] + 2 * nested) * timer_ns) / n / 1e3
    optimize = us("optimize")
    levels = np.zeros(0, np.int64)
    for rid in mapper.robot_ids:
        c = mapper.tracker(rid)._hector.level_stats[0]
        levels = c.copy() if levels.shape != c.shape else levels + c
    wall = totals.optimize_wall_ns * cycles_per_ns
    share = levels / wall if wall > 0 else np.zeros(levels.shape)
    per_level = {f"optimize_level_{lv}_us": round(float(share[lv]) * optimize, 2)
                 for lv in range(levels.shape[0] - 1, -1, -1)}
    kernel = sum(per_level.values())
    stages = {"position_update_us": us("position_update"), **per_level,
              "optimize_python_us": max(0.0, optimize - kernel), "gate_us": us("gate"),
              "register_us": us("register")}
    rest = scan_us - (stages["position_update_us"] + optimize + stages["gate_us"]
                      + stages["register_us"])
    steps = np.zeros(0, np.int64)
    for rid in mapper.robot_ids:
        s = mapper.tracker(rid)._hector.level_stats[1]
        steps = s.copy() if steps.shape != s.shape else steps + s
    return {**{k: round(v, 2) for k, v in stages.items()},
            "python_around_us": round(max(0.0, rest), 2), "total_us": round(scan_us, 2),
            "scans": n, "optimize_calls": calls["optimize"], "registrations": calls["register"],
            "register_per_registration_us": round(
                us("register") * n / max(1, calls["register"]), 2),
            "gauss_newton_steps_per_scan": {f"level_{lv}": round(float(steps[lv]) / n, 2)
                                            for lv in range(steps.shape[0] - 1, -1, -1)},
            "timer_cost_us": round(timer_ns / 1e3, 3),
            "profiled_scans_per_cpu_s": round(n / cpu_s) if cpu_s > 0 else None}
