"""Where a paced distributed run's dropped scans fall: joined on the run's start and on the
loop-closure corrections, from what any run leaves in its out folder (so an old checkout's
runs are read the same way).

A drop's instant: the agent's `source.dropped_at_s` (its first 100 drops, seconds after its
first capture instant) on the Unix clock. A correction's instant: the agent log's line
"moved into map frame" (its tracker moved: the re-rendered tiles reached its replica, so
their installs happen around it). Each drop counts once, in the first of:
- start: within START_S of the run's first capture instant;
- correction: within [-BEFORE_S, +AFTER_S] of any agent's correction;
- other.
Beside them, the share of the steady part (after START_S) the correction windows cover: drops
fall there by chance in that proportion, so `correction_enrichment` (their share of the
steady drops over that coverage) above 1 says they come with the corrections. Bursts:
quarter-seconds in which BURST_AGENTS or more agents dropped, by the same causes. And the
steady drops by the time since the last correction before them (the agent's own, and the
last fleet correction), in AFTER_BIN_S bins up to AFTER_SPAN_S: a rise in the first bins
against the flat rest says what follows a correction drops scans, and for how long.
`joins`: the steady drops joined on the other events of a run (bench.drop_joins: full
collections, own registrations and acks, the center's installs and saves, the host's steal).

    python3 -m bench.drop_causes OUT_DIR [OUT_DIR ...]   # one JSON line per run
"""

from __future__ import annotations

import argparse
import bisect
import json
import re
import sys
from datetime import datetime
from pathlib import Path

if not __package__:  # run as `python bench/drop_causes.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.drop_joins import merged, run_drop_joins  # noqa: E402

START_S = 3.0
BEFORE_S = 0.25
AFTER_S = 0.75
BIN_S = 0.25
BURST_AGENTS = 4
FLEET_AGENTS = 3  # a fleet correction: this many agents moved frames within FLEET_SPAN_S
FLEET_SPAN_S = 0.5
AFTER_BIN_S = 0.125
AFTER_SPAN_S = 2.0
_MOVED = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) .*moved into map frame")


def correction_instants(log_text: str) -> list[float]:
    """Unix times [s] of the agent log's "moved into map frame" lines (logging's local
    clock, as time.time() reads it)."""
    out = []
    for line in log_text.splitlines():
        m = _MOVED.match(line)
        if m:
            out.append(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp())
    return out


def drop_instants(summary: dict) -> tuple[float, list[float]]:
    """(the first capture instant [s, Unix], the timed drops' instants [s, Unix]) of an
    agent summary (agent_<id>.json)."""
    src = summary.get("source", {})
    start = float(src.get("start_epoch_s", 0.0))
    at_wall0 = start + max(0.0, float(src.get("ready_lag_s", 0.0)))
    return start, [at_wall0 + float(t) for t in src.get("dropped_at_s", [])]


def classify(run_start: float, run_end: float, drops: dict[str, list[float]],
             corrections: dict[str, list[float]]) -> dict:
    """Drops per cause (see the module docstring). drops, corrections: agent -> instants
    [s, Unix]; the run from run_start to run_end."""
    every = sorted(t for ts in corrections.values() for t in ts)
    fleet = _fleet_moments(corrections)
    own = {a: merged([(c - BEFORE_S, c + AFTER_S) for c in ts])
           for a, ts in corrections.items()}
    windows = {"own_correction": None, "fleet_correction": merged(
        [(c - BEFORE_S, c + AFTER_S) for c in fleet]), "any_correction": merged(
        [(c - BEFORE_S, c + AFTER_S) for c in every])}

    def within(t: float, spans: list[tuple[float, float]]) -> bool:
        i = bisect.bisect_right([a for a, _ in spans], t) - 1
        return i >= 0 and t <= spans[i][1]

    steady0 = run_start + START_S
    steady = max(1e-9, run_end - steady0)
    n_steady = sum(1 for ts in drops.values() for t in ts if t >= steady0)
    out: dict = {"timed_drops": sum(len(ts) for ts in drops.values()),
                 "start": sum(1 for ts in drops.values() for t in ts if t < steady0),
                 "corrections": len(every), "fleet_corrections": len(fleet)}
    for name, spans in windows.items():
        if spans is None:  # each agent's drops against its own corrections
            hits = sum(1 for a, ts in drops.items() for t in ts
                       if t >= steady0 and within(t, own.get(a, [])))
            coverage = sum(_covered(own.get(a, []), steady0, run_end) for a in drops) \
                / max(1, len(drops)) / steady
        else:
            hits = sum(1 for ts in drops.values() for t in ts
                       if t >= steady0 and within(t, spans))
            coverage = _covered(spans, steady0, run_end) / steady
        out[name] = {"drops": hits, "coverage": round(coverage, 3),
                     "enrichment": round(hits / n_steady / coverage, 2)
                     if n_steady and coverage > 0 else None}
    out["after_own_correction"] = _after(drops, lambda a: sorted(corrections.get(a, [])),
                                         steady0)
    out["after_fleet_correction"] = _after(drops, lambda a: fleet, steady0)
    bins: dict[int, set[str]] = {}
    for agent, instants in drops.items():
        for t in instants:
            bins.setdefault(int((t - run_start) // BIN_S), set()).add(agent)
    bursts = [run_start + (b + 0.5) * BIN_S for b, a in bins.items() if len(a) >= BURST_AGENTS]
    out["burst_quarter_seconds"] = {
        "all": len(bursts), "start": sum(1 for t in bursts if t < steady0),
        "fleet_correction": sum(1 for t in bursts
                                if t >= steady0 and within(t, windows["fleet_correction"]))}
    return out


def _after(drops: dict[str, list[float]], marks_of, steady0: float) -> list[int]:
    """Steady drops per AFTER_BIN_S bin of the time since the last mark before them (marks:
    sorted instants per agent, marks_of(agent)); drops with none within AFTER_SPAN_S are
    not counted."""
    hist = [0] * int(round(AFTER_SPAN_S / AFTER_BIN_S))
    for agent, instants in drops.items():
        marks = marks_of(agent)
        for t in instants:
            i = bisect.bisect_right(marks, t) - 1
            if t >= steady0 and i >= 0 and t - marks[i] < AFTER_SPAN_S:
                hist[int((t - marks[i]) / AFTER_BIN_S)] += 1
    return hist


def _fleet_moments(corrections: dict[str, list[float]]) -> list[float]:
    """Instants [s, Unix] at which FLEET_AGENTS or more agents moved frames within
    FLEET_SPAN_S of each other (one re-render that moved several robots): the first one's."""
    marks = sorted((t, a) for a, ts in corrections.items() for t in ts)
    out, k = [], 0
    while k < len(marks):
        t0 = marks[k][0]
        e = k
        while e < len(marks) and marks[e][0] - t0 <= FLEET_SPAN_S:
            e += 1
        if len({a for _, a in marks[k:e]}) >= FLEET_AGENTS:
            out.append(t0)
            k = e
        else:
            k += 1
    return out


def _covered(spans: list[tuple[float, float]], t0: float, t1: float) -> float:
    return sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in spans)


def run_drop_causes(out_dir: Path) -> dict:
    """classify() for a distributed run's out folder (agents/agent_*.json, logs/agent_*.log)."""
    out_dir = Path(out_dir)
    drops: dict[str, list[float]] = {}
    starts, ends, corrections = [], [], {}
    for path in sorted((out_dir / "agents").glob("agent_*.json")):
        s = json.loads(path.read_text())
        start, instants = drop_instants(s)
        drops[s["robot_id"]] = instants
        starts.append(start)
        ends.append(start + float(s.get("source", {}).get("wall_s", 0.0)))
        log = out_dir / "logs" / f"agent_{s['robot_id']}.log"
        if log.exists():
            corrections[s["robot_id"]] = correction_instants(log.read_text(errors="replace"))
    if not starts:
        return {"error": f"no agent summaries in {out_dir / 'agents'}"}
    out = classify(min(starts), max(ends), drops, corrections)
    out["joins"] = run_drop_joins(out_dir, drops, min(starts), max(ends),
                                  min(starts) + START_S)
    out["dropped_total"] = sum(json.loads(p.read_text()).get("dropped", 0)
                               for p in (out_dir / "agents").glob("agent_*.json"))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="a distributed run's out folder")
    args = p.parse_args(argv)
    for run in args.runs:
        if not (run / "agents").is_dir():
            print(f"bench.drop_causes: {run} has no agents/ folder; pass a distributed "
                  "run's out folder", file=sys.stderr)
            return 2
        print(json.dumps({"run": str(run), **run_drop_causes(run)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
