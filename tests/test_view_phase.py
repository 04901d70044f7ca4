"""robot_agent.agent.view_phase: a fleet's view updates spread over the scans between two,
each robot's the same run to run."""

from __future__ import annotations

from collections import Counter

from mrmap.robot_agent.agent import view_phase


def test_twelve_robots_spread_evenly_over_four_phases_and_keep_theirs():
    phases = [view_phase(f"r{k}", 4) for k in range(12)]
    assert Counter(phases) == {0: 3, 1: 3, 2: 3, 3: 3}
    assert phases == [view_phase(f"r{k}", 4) for k in range(12)]


def test_every_scan_leaves_no_phase():
    assert {view_phase(f"r{k}", 1) for k in range(12)} == {0}
    assert view_phase("r3", 0) == 0  # a zero cadence is taken as every scan
