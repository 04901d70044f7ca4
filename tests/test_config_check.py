"""Configs checked in one place (mapping.config_check): every default passes, and a bad key,
type or value is refused by its dotted name."""

import pytest

from mrmap.mapping.config import GridConfig, HectorConfig, MappingConfig
from mrmap.mapping.config_check import check_config, config_from_dict
from mrmap.mapping.errors import MappingError


def test_defaults_pass_and_round_trip():
    assert check_config(MappingConfig()) == MappingConfig()
    assert config_from_dict(MappingConfig, {}) == MappingConfig()
    got = config_from_dict(MappingConfig, {"grid": {"resolution": 0.1},
                                           "hector": {"rescue_angles": [0.1, -0.1]}})
    assert got.grid == GridConfig(resolution=0.1)
    assert got.hector.rescue_angles == (0.1, -0.1)
    assert got.gmapping == MappingConfig().gmapping


@pytest.mark.parametrize("raw, says", [
    ({"grid": {"resolution": "ten"}}, "grid.resolution: input should be a valid number"),
    ({"grid": {"resolution": 0}}, "grid.resolution: input should be greater than 0"),
    ({"gird": {}}, "gird: unknown key"),
    ({"hector": {"decimate_coarse": 1}}, "hector.decimate_coarse: input should be a valid bool"),
    ({"sensor": {"usable_range": float("nan")}}, "sensor.usable_range"),
    ({"sensor": {"usable_range": -1.0}}, "sensor.usable_range"),
    ({"register": {"usable_range": 30.0}}, "register.usable_range: unknown key"),
    ({"hector": {"rescue_angles": ["a"]}}, "hector.rescue_angles.0"),
    ({"gating": {"hector_min_distance": "x"}}, "gating.hector_min_distance"),
])
def test_bad_values_named(raw, says):
    with pytest.raises(MappingError, match=f"^x.toml: {says}"):
        config_from_dict(MappingConfig, raw, "x.toml")


def test_a_resolved_config_out_of_range_is_refused():
    from dataclasses import replace

    bad = replace(MappingConfig(), hector=replace(HectorConfig(), iterations_fine=-2))
    with pytest.raises(MappingError, match="hector.iterations_fine"):
        check_config(bad, "resolved")


def test_agent_tuning_defaults_are_the_modules_measured_ones():
    """The agent loop's tuning lives in its config; its defaults are the replica's and the
    tile channels' documented constants, and a bad one is refused by name."""
    from mrmap.robot_agent.config import AgentConfig, AgentTuning
    from mrmap.robot_agent.replica import INSTALLS_PER_SCAN
    from mrmap.robot_agent.tile_subscriptions import INSTALL_PERIOD_S

    tuning = AgentConfig("r0").tuning
    assert tuning == AgentTuning()
    assert (tuning.installs_per_scan, tuning.install_period_s) == (INSTALLS_PER_SCAN,
                                                                   INSTALL_PERIOD_S)
    check_config(AgentConfig("r0"), "agent")
    with pytest.raises(MappingError, match="tuning.view_every_scans"):
        config_from_dict(AgentConfig, {"robot_id": "r0", "tuning": {"view_every_scans": "4"}},
                         "agent")
