"""bench.viewer_blocks: the verdict over blocks on made-up block figures (met, missed,
undecided, a loose A/A leaving both viewer modes undecided), the order of a block's runs
(every position and every predecessor balanced), several runs' blocks pooled, and one real
block of a one-robot fleet."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root


from bench.secure_pairs import round_order  # noqa: E402
from bench.viewer_blocks import (  # noqa: E402
    DEFAULT_MODES,
    DESIGN,
    MIN_BLOCKS_PER_POSITION,
    VIEWER_MODES,
    block_order,
    design_rows,
    main,
    parse_modes,
    pool,
    verdicts,
    williams_rows,
)

MODES = list(DEFAULT_MODES)  # without, with, with-no-record, without_twin


def _blocks(costs: dict[str, float], count: int, noise: float, seed: int,
            position_bias: float = 1.0, after_viewer: float = 1.0, order_of=block_order
            ) -> list[dict]:
    """count blocks in order_of's order: each mode's p99 ratio to `without` = its cost x
    position_bias^(its position - the without run's) x after_viewer for a run right after a
    viewer run (and not for `without` unless it is one too) x noise, p50 alike."""
    rng = np.random.default_rng(seed)
    blocks = []
    for k in range(count):
        order = order_of(k, MODES)
        carried = {m: after_viewer if i > 0 and order[i - 1] in VIEWER_MODES else 1.0
                   for i, m in enumerate(order)}
        ratios = {}
        for mode, cost in costs.items():
            shift = order.index(mode) - order.index("without")
            ratio = cost * position_bias ** shift * carried[mode] / carried["without"] \
                * math.exp(rng.normal(0.0, noise))
            figure = {"plain_ms": 20.0, "other_ms": 20.0 * ratio, "ratio": ratio}
            ratios[mode] = {"p50": figure, "p99": figure}
        blocks.append({"block": k, "position": k % design_rows(MODES), "order": list(order),
                       "ratios": ratios, "all_real_time": True})
    return blocks


def test_each_mode_takes_every_position_once_in_as_many_blocks():
    orders = [block_order(k, MODES) for k in range(design_rows(MODES))]
    assert design_rows(MODES) == len(MODES)
    for mode in MODES:
        assert sorted(o.index(mode) for o in orders) == list(range(len(MODES)))


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_every_mode_follows_every_other_equally_often(n):
    rows = williams_rows(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    for row in rows:
        assert sorted(row) == list(range(n))
    pairs = [(row[i], row[i + 1]) for row in rows for i in range(n - 1)]
    each = len(pairs) / (n * (n - 1))
    assert all(pairs.count((a, b)) == each for a in range(n) for b in range(n) if a != b)
    for t in range(n):
        assert sorted(row.index(t) for row in rows) == sorted(list(range(n)) * (len(rows) // n))


def test_a_run_that_slows_the_next_one_biases_a_rotation_not_this_design():
    # a viewer run leaves the host so that the next run is 30 % slower: in a rotation
    # `without_twin` always comes after `with-no-record` (or first) and `without` after the
    # twin, so the A/A says 1.3^(3/4); in the Williams design both follow a viewer run in
    # two blocks of four
    costs = {"with": 1.0, "with-no-record": 1.0, "without_twin": 1.0}
    rotated = verdicts(_blocks(costs, 16, 0.02, seed=2, after_viewer=1.3,
                               order_of=round_order), MODES)
    assert rotated["summary"]["without_twin"]["p99"]["geomean"] == pytest.approx(
        1.3 ** 0.75, rel=0.03)
    balanced = verdicts(_blocks(costs, 16, 0.02, seed=2, after_viewer=1.3), MODES)
    assert balanced["summary"]["without_twin"]["p99"]["geomean"] == pytest.approx(1.0, abs=0.02)


def test_met_when_the_viewer_costs_nothing_missed_when_it_costs_a_third():
    result = verdicts(_blocks({"with": 1.0, "with-no-record": 1.33, "without_twin": 1.0},
                              12, 0.03, seed=2), MODES)
    assert result["decided"]["with"]["aa_tight"]
    assert result["within_target"] == {"with": "met", "with-no-record": "missed"}
    assert result["summary"]["with"]["p99"]["interval"][1] <= 1.1
    assert result["summary"]["with-no-record"]["p99"]["interval"][0] > 1.1
    assert set(result["summary"]["with"]["p99"]["geomean_by_position"]) == {"0", "1", "2", "3"}


def test_a_cost_at_the_target_is_undecided_beside_a_tight_aa():
    result = verdicts(_blocks({"with": 1.1, "with-no-record": 1.0, "without_twin": 1.0},
                              12, 0.1, seed=2), MODES)
    lo, hi = result["summary"]["with"]["p99"]["interval"]
    assert lo <= 1.1 < hi
    assert result["decided"]["with"] == {**result["decided"]["with"], "verdict": "undecided",
                                         "own_verdict": "undecided", "aa_tight": True}


def test_a_loose_aa_leaves_met_and_missed_undecided():
    result = verdicts(_blocks({"with": 1.0, "with-no-record": 1.5, "without_twin": 1.0},
                              12, 0.3, seed=2), MODES)
    lo, hi = result["summary"]["without_twin"]["p99"]["interval"]
    assert lo < 0.9 or hi > 1.1
    assert result["within_target"] == {"with": "undecided", "with-no-record": "undecided"}
    assert result["decided"]["with-no-record"]["own_verdict"] == "missed"
    assert not result["decided"]["with"]["aa_tight"]


def test_a_position_bias_cancels_in_the_stratified_design():
    # the later run of a block 8 % slower a position: a block's ratio says so, the blocks
    # over the whole design do not, and the A/A stays tight
    blocks = _blocks({"with": 1.0, "with-no-record": 1.0, "without_twin": 1.0}, 16, 0.02,
                     seed=2, position_bias=1.08)
    result = verdicts(blocks, MODES)
    assert max(b["ratios"]["without_twin"]["p99"]["ratio"] for b in blocks) > 1.2
    assert result["summary"]["without_twin"]["p99"]["geomean"] == pytest.approx(1.0, abs=0.02)
    assert result["within_target"] == {"with": "met", "with-no-record": "met"}


def test_too_few_blocks_of_a_position_give_no_interval():
    few = _blocks({"with": 1.0, "with-no-record": 1.0, "without_twin": 1.0},
                  MIN_BLOCKS_PER_POSITION * len(MODES) - 1, 0.01, seed=2)
    result = verdicts(few, MODES)
    assert result["summary"]["without_twin"]["p99"]["interval"] is None
    assert result["within_target"] == {"with": "undecided", "with-no-record": "undecided"}


def test_modes_need_both_no_viewer_runs_and_a_viewer():
    assert parse_modes("without_twin,with,without") == ("without_twin", "with", "without")
    for bad in ("without,with", "without,without_twin", "without,with,with,without_twin",
                "without,with,without_twin,with-normal"):
        with pytest.raises(ValueError):
            parse_modes(bad)


def _run_file(tmp_path: Path, name: str, blocks: list[dict], robots: int = 12,
              design: str | None = DESIGN) -> Path:
    path = tmp_path / f"{name}.json"
    run = {"bench": "viewer_blocks", "modes": MODES, "robots": robots, "duration_s": 20.0,
           "blocks": blocks, "steal_percent": 0.1}
    if design is not None:  # None: a run of session 15's bench, which rotated (no field)
        run["design"] = design
    path.write_text("[view] a log line\n" + json.dumps(run))
    return path


def test_several_runs_blocks_are_pooled_into_one_verdict(tmp_path, capsys):
    blocks = _blocks({"with": 1.0, "with-no-record": 1.0, "without_twin": 1.0}, 12, 0.03,
                     seed=2)
    first, second = _run_file(tmp_path, "a", blocks[:6]), _run_file(tmp_path, "b", blocks[6:])
    assert verdicts(blocks[:6], MODES)["within_target"]["with"] == "undecided"
    assert main(["--pool", str(first), str(second)]) == 0
    pooled = json.loads(capsys.readouterr().out.strip())
    assert pooled["blocks"] == 12 and pooled["block_numbers"] == list(range(12))
    assert pooled["within_target"] == verdicts(blocks, MODES)["within_target"]
    assert pooled["within_target"]["with"] == "met"
    other = _run_file(tmp_path, "c", blocks[:2], robots=6)
    with pytest.raises(ValueError, match="different robots"):
        pool([first, other])
    rotated = _run_file(tmp_path, "d", blocks[:2], design=None)
    with pytest.raises(ValueError, match="designs"):
        pool([first, rotated])


# three real fleets of one robot, one with a viewer: ~1.5 min, so behind `slow`; 10 s runs,
# as a loaded host can leave a 4 s run without one on-time ack (so without samples)
@pytest.mark.slow
def test_one_real_block_runs_its_modes_in_the_design_order_each_once_settled(capsys):
    assert main(["--robots", "1", "--duration", "10", "--blocks", "1", "--first-block", "1",
                 "--modes", "without,with-no-record,without_twin"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (block,) = result["blocks"]
    assert block["order"] == ["with-no-record", "without_twin", "without"]
    assert block["position"] == 1
    for mode, run in block["runs"].items():
        assert run["samples"] > 0 and run["steady_s"] > 0, mode
        assert run["settle"]["leftover_processes"] == 0, mode  # every child waited for
        assert run["foreign_cpu_percent"] is not None, mode
    assert block["runs"]["with-no-record"]["viewer_cpu_percent"] > 0
    for mode in ("with-no-record", "without_twin"):
        p99 = block["ratios"][mode]["p99"]
        assert p99["ratio"] == pytest.approx(p99["other_ms"] / p99["plain_ms"], rel=1e-3)
    assert result["within_target"] == {"with-no-record": "undecided"}  # one block: no bound
