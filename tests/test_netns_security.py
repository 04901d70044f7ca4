"""The attack suite (`mrmap faults --security`) in real namespaces: every attack refused
(0 accepted) while three robots map, the map within 10 % of the fault-free run."""

import pytest

from mrmap.deploy.netns import missing_tools
from mrmap.deploy.netns.demo import MultihostOptions
from mrmap.deploy.netns.security import ATTACKS, run_security

pytestmark = [
    pytest.mark.netns,
    pytest.mark.slow,  # two 45 s deployments, ~6 min here
    pytest.mark.skipif(bool(missing_tools()), reason=f"netns needs {missing_tools()}"),
]


def test_every_attack_is_refused_and_the_map_holds(tmp_path):
    rows = run_security(tmp_path, MultihostOptions(robots=3))
    assert [r["attack"] for r in rows] == [a.name for a in ATTACKS]
    for row in rows:
        assert row["attempts"], row  # the attacker ran
        assert row["accepted"] == 0, row
        assert row["effect_on_map"]["within_10pct"] is True, row
    assert (tmp_path / "security.json").exists()
