"""bench/secure_pairs.py: the order of a round and the verdict from every round's ratio (it
must be able to say "missed", and "undecided" when the spread straddles the target)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.secure_pairs import PLAIN, SECURE, ratio_summary, round_order  # noqa: E402


def test_rounds_alternate_which_mode_runs_first():
    assert [round_order(k) for k in range(3)] == [(PLAIN, SECURE), (SECURE, PLAIN),
                                                  (PLAIN, SECURE)]


def test_latency_verdicts_met_missed_undecided():
    assert ratio_summary([10, 10], [10.5, 10.9], True)["verdict"] == "met"
    missed = ratio_summary([10, 10, 10], [12, 13, 11.5], True)
    assert missed["verdict"] == "missed" and missed["ratio_median"] == 1.2
    assert ratio_summary([10, 10], [9, 12], True)["verdict"] == "undecided"


def test_throughput_is_worse_when_lower():
    assert ratio_summary([100, 100], [95, 92], False)["verdict"] == "met"
    assert ratio_summary([100, 100], [80, 85], False)["verdict"] == "missed"
    summary = ratio_summary([100, None], [120, 50], False, pooled_plain=100, pooled_secure=85)
    assert summary["ratios"] == [1.2] and summary["ratio_pooled"] == 0.85
    assert ratio_summary([None], [1.0], False)["verdict"] == "no data"
