"""A paced run's steady drops (after the start) joined on what else happened at that instant,
beyond bench.drop_causes' start and corrections: the agent's own full collections, its own
registrations (the frame that registers) and their acks (the write-back the ack starts), its
slow frames (robot_agent.slow_frames: what the frame before a drop did, since session 13), the
center's re-render installs and periodic saves, and the host's stolen or exhausted CPU
(machine_series.json, written by bench.scaling since session 13). And the start itself: the
drops by time since the first capture instant, the agents late for it, the first frames'
work.

Each join gives the steady drops inside its windows, the share of the steady run the windows
cover, and the enrichment (that share of drops over the coverage: above 1, drops come with
the event; about 1, they fall there by chance). Windows of one agent's events are joined
with that agent's drops only; fleet events (the center's, the host's) with every agent's.
"""

from __future__ import annotations

import bisect
import json
from pathlib import Path

GC_WINDOW_S = (-0.05, 0.15)  # a full collection started at t: drops in [t-0.05, t+0.15]
OWN_REG_WINDOW_S = (0.0, 0.1)  # after the capture instant of a scan that was registered
OWN_ACK_WINDOW_S = (0.0, 0.1)  # after an own ack's arrival (its write-back, tiles with it)
INSTALL_WINDOW_S = (-0.05, 0.5)  # around the writer's install of a re-render
SAVE_WINDOW_S = (0.0, 0.0)  # within a periodic save
STEAL_HIGH_PERCENT = 5.0  # a machine period with this much stolen counts as "stolen"
IDLE_LOW_PERCENT = 1.0  # a machine period this idle or less: every core was wanted
START_BIN_S = 0.25
START_SPAN_S = 3.0
FIRST_FRAME_LATE_MS = 25.0  # one scan period: a first frame that took longer drops one
SLOW_FRAME_REACH_S = 0.03  # a drop this soon after a slow frame's end is that frame's
COMPUTED_SHARE = 0.5  # a slow frame whose thread CPU is this share of its wall time computed


def merged(spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _within(t: float, spans: list[tuple[float, float]], starts: list[float]) -> bool:
    i = bisect.bisect_right(starts, t) - 1
    return i >= 0 and t <= spans[i][1]


def _covered(spans: list[tuple[float, float]], t0: float, t1: float) -> float:
    return sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in spans)


def join(drops: dict[str, list[float]], spans_of, steady0: float, run_end: float) -> dict:
    """Steady drops (instants >= steady0) inside spans_of(agent) (merged [s, Unix] spans),
    the mean coverage of the steady run and the enrichment."""
    steady = max(1e-9, run_end - steady0)
    hits = n = 0
    coverage = 0.0
    for agent, instants in drops.items():
        spans = spans_of(agent)
        starts = [a for a, _ in spans]
        coverage += _covered(spans, steady0, run_end) / steady
        for t in instants:
            if t >= steady0:
                n += 1
                hits += _within(t, spans, starts)
    coverage /= max(1, len(drops))
    return {"drops": hits, "of_steady": n, "coverage": round(coverage, 3),
            "enrichment": round(hits / n / coverage, 2) if n and coverage > 0 else None}


def around(instants, window: tuple[float, float]) -> list[tuple[float, float]]:
    return merged([(t + window[0], t + window[1]) for t in instants])


def machine_spans(series: dict, keep) -> list[tuple[float, float]]:
    """The machine periods (rows [t_end, steal, idle]) for which keep(steal, idle) holds."""
    p = float(series.get("period_s", 0.25))
    return merged([(t - p, t) for t, steal, idle in series.get("rows", []) if keep(steal, idle)])


def start_detail(summaries: list[dict], drops: dict[str, list[float]], run_start: float) -> dict:
    """The first START_SPAN_S: drops per START_BIN_S bin since the run's first capture
    instant; agents that were not ready at it (ready_lag_s > 0) and their drops; the first
    frames (bench: source.first_work_ms) longer than a scan period."""
    bins = [0] * int(round(START_SPAN_S / START_BIN_S))
    for instants in drops.values():
        for t in instants:
            k = int((t - run_start) / START_BIN_S)
            if 0 <= k < len(bins):
                bins[k] += 1
    late_agents = [s["robot_id"] for s in summaries
                   if float(s.get("source", {}).get("ready_lag_s", 0.0)) > 0.0]
    slow_first = {}
    for s in summaries:
        work = s.get("source", {}).get("first_work_ms", [])
        slow = [[i, w] for i, w in enumerate(work) if w > FIRST_FRAME_LATE_MS]
        if slow:
            slow_first[s["robot_id"]] = slow
    return {"by_bin_since_first_capture": bins, "agents_not_ready": late_agents,
            "first_frames_over_one_period": slow_first}


def slow_frame_causes(summaries: list[dict], drops: dict[str, list[float]],
                      steady0: float) -> dict:
    """The steady drops each joined on the agent's slow frame (summary `slow_frames.kept`,
    robot_agent.slow_frames) that ended within SLOW_FRAME_REACH_S before it: how many had
    one, whether it computed (thread CPU >= COMPUTED_SHARE of its wall time) or waited (and of
    those, how many mostly runnable for a core: `runq_ms` that share of the wait), its
    longest stage, and what it did (installs, a correction, a registration, a view)."""
    out = {"drops": 0, "with_slow_frame": 0, "computed": 0, "waited": 0,
           "waited_in_run_queue": 0, "longest_stage": {},
           "did": {"installed": 0, "corrected": 0, "registered": 0, "looked": 0,
                   "collected": 0}, "frames": []}
    for s in summaries:
        kept = s.get("slow_frames", {}).get("kept", [])
        ends = [f["at_epoch_s"] + f["wall_ms"] / 1e3 for f in kept]
        for t in drops.get(s["robot_id"], []):
            if t < steady0:
                continue
            out["drops"] += 1
            i = bisect.bisect_right(ends, t + SLOW_FRAME_REACH_S) - 1
            if i < 0 or t - ends[i] > SLOW_FRAME_REACH_S:
                continue
            f = kept[i]
            out["with_slow_frame"] += 1
            computed = f["cpu_ms"] >= COMPUTED_SHARE * f["wall_ms"]
            out["computed" if computed else "waited"] += 1
            runq = f.get("runq_ms")
            if not computed and runq is not None and \
                    runq >= COMPUTED_SHARE * (f["wall_ms"] - f["cpu_ms"]):
                out["waited_in_run_queue"] += 1
            stages = f.get("stages_ms", {})
            if stages:
                top = max(stages, key=stages.get)
                out["longest_stage"][top] = out["longest_stage"].get(top, 0) + 1
            for k, flag in (("installed", f.get("installed", 0) > 0),
                            ("corrected", f.get("corrected")),
                            ("registered", f.get("registered")), ("looked", f.get("looked")),
                            ("collected", f.get("collections", 0) > 0)):
                out["did"][k] += bool(flag)
            if len(out["frames"]) < 20:
                out["frames"].append({"robot_id": s["robot_id"], **f})
    return out


def run_drop_joins(out_dir: Path, drops: dict[str, list[float]], run_start: float,
                   run_end: float, steady0: float) -> dict:
    """The joins of the module docstring for a distributed run's out folder; drops: agent ->
    drop instants [s, Unix] (bench.drop_causes.drop_instants)."""
    out_dir = Path(out_dir)
    summaries = [json.loads(p.read_text()) for p in sorted((out_dir / "agents")
                                                           .glob("agent_*.json"))]
    by_id = {s["robot_id"]: s for s in summaries}
    out: dict = {"start_detail": start_detail(summaries, drops, run_start),
                 "slow_frames": slow_frame_causes(summaries, drops, steady0)}
    full = {a: around(s.get("collector", {}).get("full_at_epoch_s", []), GC_WINDOW_S)
            for a, s in by_id.items()}
    out["full_collection"] = {**join(drops, lambda a: full.get(a, []), steady0, run_end),
                              "collections": [sum(s.get("collector", {}).get("collections",
                                                                             [0, 0, 0])[g]
                                                  for s in summaries) for g in range(3)],
                              "max_ms": max((max(s.get("collector", {}).get("max_ms", [0.0]))
                                             for s in summaries), default=0.0)}
    timeline = {a: s.get("registration_timeline", []) for a, s in by_id.items()}
    regs = {a: around([r[1] for r in rows], OWN_REG_WINDOW_S) for a, rows in timeline.items()}
    acks = {a: around([r[3] for r in rows], OWN_ACK_WINDOW_S) for a, rows in timeline.items()}
    out["own_registration"] = join(drops, lambda a: regs.get(a, []), steady0, run_end)
    out["own_ack"] = join(drops, lambda a: acks.get(a, []), steady0, run_end)
    stages = _read(out_dir / "center" / "center_stages.json")
    if stages is not None:
        installs = merged([(a + INSTALL_WINDOW_S[0], b + INSTALL_WINDOW_S[1])
                           for a, b in stages.get("installs", [])])
        saves = merged([(a + SAVE_WINDOW_S[0], b + SAVE_WINDOW_S[1])
                        for a, b in stages.get("saves", [])])
        out["center_install"] = {**join(drops, lambda a: installs, steady0, run_end),
                                 "installs": len(stages.get("installs", []))}
        out["center_save"] = join(drops, lambda a: saves, steady0, run_end)
    series = _read(out_dir / "machine_series.json")
    if series is not None:
        stolen = machine_spans(series, lambda steal, idle: steal >= STEAL_HIGH_PERCENT)
        busy = machine_spans(series, lambda steal, idle: idle <= IDLE_LOW_PERCENT)
        out["machine_stolen"] = join(drops, lambda a: stolen, steady0, run_end)
        out["machine_no_idle"] = join(drops, lambda a: busy, steady0, run_end)
    return out


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
