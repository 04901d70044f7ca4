"""The center's tile rates against their readers: the default finest rate sends no tile
faster than its fastest reader takes it (an agent's install period, an observer's batch
period); a paced fleet's center keeps the default, a fast one has no limit; the fleet_cpu
bench's rate override and its tile traffic figures."""

import json

from mrmap.center.config import CenterConfig, load_center_config
from mrmap.center.observer_tiles import OBSERVER_TILE_INTERVAL_S
from mrmap.deploy import fleet
from mrmap.deploy.distributed import FAST_TILE_RATE_HZ
from mrmap.mapping.config import MappingConfig
from mrmap.robot_agent.tile_subscriptions import INSTALL_PERIOD_S


def test_the_default_finest_rate_is_no_faster_than_its_fastest_reader():
    config = CenterConfig()
    fastest_reader_s = min(INSTALL_PERIOD_S, OBSERVER_TILE_INTERVAL_S)
    assert 0 < config.tile_max_rate_hz <= 1.0 / fastest_reader_s
    assert 0 < config.coarse_tile_max_rate_hz <= 1.0 / fastest_reader_s


def _center_toml(tmp_path, fast):
    return fleet.write_center_toml(tmp_path, {"r0": (0.0, 0.0, 0.0)},
                                   MappingConfig(), fast=fast,
                                   save_period_s=10.0)


def test_a_paced_fleet_keeps_the_centers_rates_and_a_fast_one_has_none(tmp_path):
    paced = load_center_config(_center_toml(tmp_path / "paced", fast=False))
    assert (paced.tile_max_rate_hz, paced.coarse_tile_max_rate_hz) == \
        (CenterConfig.tile_max_rate_hz, CenterConfig.coarse_tile_max_rate_hz)
    fast = load_center_config(_center_toml(tmp_path / "fast", fast=True))
    assert fast.tile_max_rate_hz == fast.coarse_tile_max_rate_hz == FAST_TILE_RATE_HZ == 0.0


def test_fleet_cpu_overrides_the_rates_only_while_open(tmp_path):
    from bench.fleet_cpu import center_overrides

    plain = fleet.write_center_toml
    with center_overrides(tile_max_rate_hz=20.0, coarse_tile_max_rate_hz=2.5):
        inside = load_center_config(_center_toml(tmp_path / "in", fast=False))
    assert fleet.write_center_toml is plain
    outside = load_center_config(_center_toml(tmp_path / "out", fast=False))
    assert (inside.tile_max_rate_hz, inside.coarse_tile_max_rate_hz) == (20.0, 2.5)
    assert inside.robots == outside.robots and inside.grid == outside.grid
    assert outside.tile_max_rate_hz == CenterConfig.tile_max_rate_hz


def test_fleet_cpu_tile_traffic_per_second_of_sim_time(tmp_path):
    from bench.fleet_cpu import tile_traffic

    (tmp_path / "center").mkdir()
    (tmp_path / "center" / "center_stats.json").write_text(
        json.dumps({"tiles_published": [900, 150]}))
    agents = {"r0": {"tiles_installed_per_s": 80.0}, "r1": {"tiles_installed_per_s": 100.0}}
    assert tile_traffic(tmp_path, 30.0, agents) == {
        "center_finest_puts_per_s": 30.0, "center_coarse_puts_per_s": 5.0,
        "agent_tiles_installed_per_s": 90.0}
    assert tile_traffic(tmp_path / "none", 30.0, {})["center_finest_puts_per_s"] is None
