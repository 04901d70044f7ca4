"""The fault scenarios of issue 6 §4 and the runner behind `mrmap faults`.

Each scenario is a fault-free deployment (deploy.netns.demo) plus timed steps. The report row
per scenario: registrations created / applied / duplicated / lost (from the agents' and the
center's JSON-lines records, see deploy.netns.ledger), seconds to recover after the last heal,
and the final map's avg grid distance, compared with the fault-free baseline of the same seed.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from mrmap.deploy.netns.demo import (
    DemoResult,
    FleetDeployment,
    MultihostOptions,
    Step,
    run_multihost_demo,
)
from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.faults import NoFaults

BASELINE = "baseline"
# every scenario drives for one of two durations, so that each is compared with a fault-free
# baseline of the same length (and seed)
SHORT_S = 45.0
LONG_S = 90.0
MAP_TOLERANCE = 0.10  # a faulty run's avg grid distance within 10 % of the baseline's
COLUMNS = ("scenario", "created", "applied", "duplicated", "lost", "recovery_s",
           "avg_grid_distance_m")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float  # how long the drivers drive
    steps: tuple[Step, ...] = ()


# -- step builders ---------------------------------------------------------------------------

def _robot_host(dep: FleetDeployment, index: int):
    return dep.topo.robots[index % len(dep.topo.robots)]


def partition(index: int, at_s: float, seconds: float) -> tuple[Step, ...]:
    return (Step(at_s, f"partition robot{index} for {seconds:g} s",
                 lambda d: d.topo.partition(_robot_host(d, index))),
            Step(at_s + seconds, f"heal robot{index}",
                 lambda d: d.topo.heal(_robot_host(d, index)), heals=True))


def loss(index: int, percent: float, at_s: float, seconds: float) -> tuple[Step, ...]:
    return (Step(at_s, f"{percent:g} % loss on robot{index}",
                 lambda d: d.topo.loss(_robot_host(d, index), percent)),
            Step(at_s + seconds, f"loss on robot{index} ends",
                 lambda d: d.topo.loss(_robot_host(d, index), 0), heals=True))


def rate_cap(index: int, kbit: int, at_s: float, seconds: float) -> tuple[Step, ...]:
    def clear(d: FleetDeployment) -> None:
        host = _robot_host(d, index)
        state = d.topo.link_state(host)
        d.topo.clear_faults(host)
        # put back what else was on the link (clear_faults removes everything)
        if state.loss_percent:
            d.topo.loss(host, state.loss_percent)
        if state.partition is not None:
            d.topo.partition(host, mode=state.partition)

    return (Step(at_s, f"robot{index} capped at {kbit} kbit/s",
                 lambda d: d.topo.rate_cap(_robot_host(d, index), kbit)),
            Step(at_s + seconds, f"robot{index} cap lifted", clear, heals=True))


def kill_restart(process: str, at_s: float, down_s: float) -> tuple[Step, ...]:
    """`process`: fleet-router, center, or robotK-agent / -router / -driver (K modulo the
    number of robots, so every scenario runs with fewer robots too)."""
    def resolve(d: FleetDeployment) -> str:
        host, sep, part = process.partition("-")
        if host.startswith("robot") and host[5:].isdigit():
            return f"{_robot_host(d, int(host[5:])).name}{sep}{part}"
        return process

    return (Step(at_s, f"kill -9 {process}", lambda d: d.kill9(resolve(d))),
            Step(at_s + down_s, f"restart {process}", lambda d: d.restart(resolve(d)),
                 heals=True))


def _scenarios() -> dict[str, Scenario]:
    # robot0: partitioned 10 s; robot1: 30 % loss, later its agent killed; robot2: capped
    # nearly all along and partitioned 60 s; the fleet router and the center each killed once
    all_in_one = (*partition(0, 8, 10), *loss(1, 30, 10, 30), *rate_cap(2, 256, 5, 80),
                  *partition(2, 15, 60), *kill_restart("fleet-router", 45, 5),
                  *kill_restart("center", 55, 5), *kill_restart("robot1-agent", 65, 5))
    items = [
        Scenario(BASELINE, "no fault (the reference map; run once per scenario duration)",
                 SHORT_S),
        Scenario("partition-10s", "robot0 partitioned (nftables drop) for 10 s", SHORT_S,
                 partition(0, 10, 10)),
        Scenario("partition-60s", "robot0 partitioned (nftables drop) for 60 s", LONG_S,
                 partition(0, 10, 60)),
        Scenario("loss-30pct", "30 % random loss on robot0's link for 30 s", SHORT_S,
                 loss(0, 30, 10, 30)),
        Scenario("cap-256kbit", "robot0's link capped at 256 kbit/s (tc tbf) for 30 s",
                 SHORT_S, rate_cap(0, 256, 5, 30)),
        Scenario("fleet-router-restart", "the fleet router killed -9, restarted after 5 s",
                 SHORT_S, kill_restart("fleet-router", 15, 5)),
        Scenario("center-kill9", "the center killed -9, restarted after 5 s", SHORT_S,
                 kill_restart("center", 15, 5)),
        Scenario("agent-kill9", "robot0's agent killed -9, restarted after 5 s", SHORT_S,
                 kill_restart("robot0-agent", 15, 5)),
        Scenario("all", "all of the above in one run", LONG_S, all_in_one),
    ]
    return {s.name: s for s in items}


SCENARIOS: dict[str, Scenario] = _scenarios()
SHORT_SET = ("partition-10s", "fleet-router-restart")  # the default-suite subset


# -- the runner ------------------------------------------------------------------------------

def scenario_row(scenario: Scenario, result: DemoResult, baseline_m: float | None) -> dict:
    acc = result.accounting
    row = {
        "scenario": scenario.name,
        "created": acc.created if acc else None,
        "applied": acc.applied if acc else None,
        "duplicated": acc.duplicated if acc else None,
        "lost": acc.lost if acc else None,
        "recovery_s": None if acc is None or acc.recovery_s is None
        else round(acc.recovery_s, 2),
        "avg_grid_distance_m": result.avg_grid_distance_m,
        "unknown_applied": acc.unknown if acc else None,
        "baseline_avg_grid_distance_m": baseline_m,
        "map_within_10pct": None,
        "exactly_once": None if acc is None else (acc.lost == 0 and acc.duplicated == 0
                                                  and acc.unknown == 0),
        "steps": result.steps_done,
        "exits": result.exits,
        "out": str(result.out),
    }
    if baseline_m is not None and result.avg_grid_distance_m is not None:
        # one-sided: a map better than the baseline's is no failure
        row["map_within_10pct"] = (result.avg_grid_distance_m
                                   <= baseline_m * (1 + MAP_TOLERANCE))
    if result.missing:
        row["error"] = result.missing
    return row


def run_scenarios(
    names: Sequence[str],
    out: Path,
    opts: MultihostOptions | None = None,
    *,
    baseline: bool = True,
    progress: Callable[[str], None] | None = None,
) -> list[dict]:
    """Run the named scenarios each in fresh namespaces, after a fault-free baseline of each
    duration they use (`baseline-45s`, `baseline-90s`; skipped when `baseline` is False);
    writes out/<scenario>/ and out/faults.json (the rows, updated after every run)."""
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise NetnsError(f"unknown scenarios {unknown}; known: {', '.join(SCENARIOS)}")
    opts = opts or MultihostOptions()
    say = progress or (lambda text: None)
    faulty = [SCENARIOS[n] for n in dict.fromkeys(names) if n != BASELINE]
    durations = sorted({s.duration_s for s in faulty} | ({SHORT_S} if BASELINE in names else
                                                          set()))
    runs = ([Scenario(baseline_name(d), SCENARIOS[BASELINE].description, d) for d in durations]
            if baseline or BASELINE in names else []) + faulty
    rows: list[dict] = []
    baseline_m: dict[float, float | None] = {}
    out = Path(out)
    for scenario in runs:
        say(f"== {scenario.name}: {scenario.description}")
        run_opts = replace(opts, duration_s=scenario.duration_s)
        faults = NoFaults() if not scenario.steps else None
        result = run_multihost_demo(run_opts, out / scenario.name, scenario.steps,
                                    faults=faults, progress=say)
        if not scenario.steps:
            baseline_m[scenario.duration_s] = result.avg_grid_distance_m
        rows.append(scenario_row(scenario, result, baseline_m.get(scenario.duration_s)))
        (out / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")
    return rows


def baseline_name(duration_s: float) -> str:
    return f"{BASELINE}-{duration_s:g}s"


def format_table(rows: Sequence[dict]) -> str:
    """The report table (one line per scenario)."""
    def cell(v) -> str:
        if v is None:
            return "-"
        return f"{v:.3f}" if isinstance(v, float) else str(v)

    table = [list(COLUMNS)] + [[cell(r.get(c)) for c in COLUMNS] for r in rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(COLUMNS))]
    lines = ["  ".join(v.ljust(w) if i == 0 else v.rjust(w)
                       for i, (v, w) in enumerate(zip(line, widths, strict=True)))
             for line in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
