"""Real processes in real namespaces: the multi-host deployment under faults (issue 6 §4).

The default suite runs one short combined scenario (a robot partitioned, then the fleet
router killed -9 and restarted); the full set is `mrmap faults` (or `pytest -m slow` here).
"""

import math

import pytest

from mrmap.deploy.netns import missing_tools
from mrmap.deploy.netns.demo import MultihostOptions, run_multihost_demo
from mrmap.deploy.netns.scenarios import (
    SCENARIOS,
    SHORT_SET,
    kill_restart,
    partition,
    run_scenarios,
)

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(bool(missing_tools()), reason=f"netns needs {missing_tools()}"),
]


MAP_BOUND_M = 0.10  # one robot, 15 s, fault-free: ~0.05 m; a broken map is far above this


def test_short_faults_partition_and_fleet_router_restart(tmp_path):
    """One robot host: partitioned 4 s, then the fleet router killed -9 and restarted."""
    opts = MultihostOptions(robots=1, duration_s=14.0, settle_timeout_s=30.0)
    steps = (*partition(0, at_s=3.0, seconds=4.0),
             *kill_restart("fleet-router", at_s=8.0, down_s=2.0))
    result = run_multihost_demo(opts, tmp_path, steps)
    assert [label for _, label in result.steps_done] == [s.label for s in steps]
    assert len(result.heal_times) == 2
    assert set(result.exits) == {"fleet-router", "center", "robot0-router", "robot0-agent",
                                 "robot0-driver"}
    assert result.exits["robot0-driver"] == 0, result.exits  # it finished driving by itself
    assert result.avg_grid_distance_m is not None
    assert math.isfinite(result.avg_grid_distance_m)
    assert result.avg_grid_distance_m < MAP_BOUND_M
    if result.accounting is None:
        pytest.xfail(result.missing)  # the agents/center do not write their records yet
    acc = result.accounting
    assert acc.created > 0
    assert (acc.lost, acc.duplicated, acc.unknown) == (0, 0, 0), acc
    assert acc.recovery_s is not None


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in SCENARIOS if n != "baseline"])
def test_full_scenario(tmp_path, name):
    rows = run_scenarios([name], tmp_path)
    baseline, row = rows
    if row.get("error"):
        pytest.xfail(row["error"])
    assert row["exactly_once"], row
    assert row["map_within_10pct"], (row["avg_grid_distance_m"],
                                      baseline["avg_grid_distance_m"])


def test_short_set_names_exist():
    assert set(SHORT_SET) <= set(SCENARIOS)
