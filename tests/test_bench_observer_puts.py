"""bench.observer_puts: a mode's cost is its CPU minus the same pair's `none` run, the verdict
the median of the pairs' cost ratios; a real short run puts one batch a period."""

import pytest

from bench.observer_puts import BATCHED, NONE, PER_TILE, main, run_once, summary


def _row(mode: str, publisher: float, subscriber: float, puts: int = 10) -> dict:
    return {"mode": mode, "publisher": {"cpu_percent": publisher, "puts": puts, "wall_s": 1.0},
            "subscriber": {"cpu_percent": subscriber}}


def test_costs_are_net_of_each_pairs_none_run_and_the_ratio_their_median():
    rows = [_row(NONE, 2.0, 0.5), _row(PER_TILE, 5.0, 2.5), _row(BATCHED, 3.0, 1.0),
            _row(BATCHED, 4.0, 1.5), _row(PER_TILE, 6.0, 3.5), _row(NONE, 3.0, 1.0)]
    out = summary(rows, [PER_TILE, BATCHED])
    assert out["by_mode"]["per-tile_cost_publisher"] == [3.0, 3.0]
    assert out["by_mode"]["batched_cost_publisher"] == [1.0, 1.0]
    assert out["cost_ratio_last_to_first"] == {"publisher": 0.333, "subscriber": 0.225}
    # equal modes: the second run of it in each pair against the first; no cost: a miss
    same = summary([_row(NONE, 2.0, 0.5), _row(PER_TILE, 5.0, 2.5), _row(PER_TILE, 5.0, 2.0)],
                   [PER_TILE, PER_TILE])
    assert same["cost_ratio_last_to_first"]["publisher"] == 1.0


def test_bad_modes_are_refused_with_exit_2():
    assert main(["--modes", "per-tile"]) == 2
    assert main(["--modes", "per-tile,sideways"]) == 2


@pytest.mark.integration  # two processes over loopback Zenoh
def test_a_batched_run_puts_one_batch_a_period_and_per_tile_one_a_tile():
    batched = run_once(BATCHED, 2.0, 20, 400.0, 0)
    per_tile = run_once(PER_TILE, 2.0, 20, 400.0, 0)
    # 0.2 s periods over 2 s: about 10 batches, each holding the period's changed tiles
    assert 8 <= batched["publisher"]["puts"] <= 11
    assert batched["subscriber"]["samples"] >= batched["publisher"]["puts"] - 1
    assert batched["publisher"]["tiles_put"] > 5 * batched["publisher"]["puts"]
    assert per_tile["publisher"]["puts"] == per_tile["publisher"]["tiles_put"] > 50
