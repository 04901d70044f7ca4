"""bench.split_relations: across / within relations, plain and matched by time gap."""

import numpy as np

from bench.split_relations import by_gap, excess


def test_gap_matching_compares_across_relations_with_within_ones_of_their_gap():
    # within: short gaps 1 cm, 500 s gaps 3 cm; across: 500 s gaps 3.3 cm, 2000 s 4 cm
    errors = np.array([0.01] * 8 + [0.03] * 2 + [0.033] * 5 + [0.04] * 5)
    gaps = np.array([0.5] * 8 + [500.0] * 2 + [500.0] * 5 + [2000.0] * 5)
    across = np.array([False] * 10 + [True] * 10)
    r = by_gap(errors, gaps, across)
    assert abs(r["within_m"] - 0.014) < 1e-12
    assert abs(r["ratio"] - 0.0365 / 0.014) < 1e-9  # 2.6x as scored
    assert abs(r["gap_matched_ratio"] - 1.1) < 1e-9  # 3.3 against 3 cm at the same gap
    assert r["across_in_matched_bins"] == 5 and r["across_n"] == 10
    assert [b["within_n"] for b in r["bins"]] == [8, 0, 0, 0, 2, 0]
    # every across relation at the within mean of its gap (2000 s: the 500 s bin's, 3 cm)
    assert abs(r["composition_ratio"] - 0.03 / 0.014) < 1e-9


def test_the_composition_ratio_takes_the_nearest_shorter_bin_with_within_relations():
    # within: 0.5 s 1 cm, 5 s 2 cm; across: 0.5 s 1 cm (as good), 50 s and 5000 s 5 cm
    errors = np.array([0.01, 0.01, 0.02, 0.02, 0.01, 0.05, 0.05])
    gaps = np.array([0.5, 0.5, 5.0, 5.0, 0.5, 50.0, 5000.0])
    across = np.array([False] * 4 + [True] * 3)
    r = by_gap(errors, gaps, across)
    assert abs(r["composition_ratio"] - (0.01 + 0.02 + 0.02) / 3 / 0.015) < 1e-9
    assert abs(r["gap_matched_ratio"] - 1.0) < 1e-9  # only the 0.5 s bin has both


def test_the_excess_says_when_a_few_relations_carry_the_across_excess():
    # 20 across relations: 18 as good as the single run's, 2 worse by 10 cm; within: +1 mm
    single = np.full(30, 0.02)
    split = single.copy()
    split[:10] += 0.001
    split[10:12] += 0.1
    across = np.array([False] * 10 + [True] * 20)
    x = excess(split, single, across)
    assert abs(x["within_excess_m"] - 0.001) < 1e-12
    assert abs(x["across_excess_m"] - 0.01) < 1e-12
    assert abs(x["worst_share_of_across_excess"] - 1.0) < 1e-12  # the worst 2 carry it all
    spread = single.copy()
    spread[10:] += 0.01  # the same excess, everywhere
    assert abs(excess(spread, single, across)["worst_share_of_across_excess"] - 0.1) < 1e-9
