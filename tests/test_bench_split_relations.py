"""bench.split_relations: across / within relations, plain and matched by time gap."""

import numpy as np

from bench.split_relations import by_gap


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
