"""bench/secure_pairs.py: the order of a pair and the verdict from the median of the per-pair
ratios and its sign-test bound (it must be able to say "missed", and "undecided" when the
bound straddles the target or there are too few pairs for one)."""

import math
import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.secure_pairs import (  # noqa: E402
    PLAIN,
    SECURE,
    median_bounds,
    ratio_summary,
    round_order,
    verdict,
)
from bench.secure_routers import tcp_access_control  # noqa: E402


def test_pairs_alternate_which_mode_runs_first():
    assert [round_order(k) for k in range(3)] == [(PLAIN, SECURE), (SECURE, PLAIN),
                                                  (PLAIN, SECURE)]
    modes = ("tcp", "tls", "secure")
    assert [round_order(k, modes)[0] for k in range(3)] == ["tcp", "tls", "secure"]


def test_median_bound_is_the_sign_tests_order_statistics():
    assert median_bounds([1.0, 2.0, 3.0, 4.0]) is None  # 1/16 > 0.05: no bound from 4
    assert median_bounds([5.0, 1.0, 3.0, 2.0, 4.0]) == (1.0, 5.0)  # 1/32 <= 0.05
    xs = list(range(1, 21))
    lo, hi = median_bounds(xs)
    # n = 20: P(Binomial(20, 1/2) <= 5) = 0.021, <= 6: 0.058 -> the 6th smallest and largest
    k = int(lo)
    assert k == 6 and hi == 21 - k
    tail = sum(math.comb(20, j) for j in range(k)) / 2 ** 20
    assert tail <= 0.05 < tail + math.comb(20, k) / 2 ** 20


def test_the_bound_covers_the_median_as_often_as_it_says():
    rng = random.Random(7)
    misses = 0
    for _ in range(400):
        sample = [rng.lognormvariate(0.0, 0.5) for _ in range(15)]  # true median 1.0
        lo, hi = median_bounds(sample)
        misses += not lo <= 1.0 <= hi
    assert misses / 400 <= 0.12  # a 90 % interval, exact under the sign test (>= 0.9)


def test_latency_verdicts_met_missed_undecided():
    plain = [10.0] * 8
    met = ratio_summary(plain, [10.2, 10.5, 9.8, 10.9, 10.1, 10.4, 9.9, 10.6], True)
    assert met["verdict"] == "met" and met["pairs_beyond_target"] == 0
    # a 20 % cost shows as missed, however noisy each pair is
    missed = ratio_summary(plain, [12, 13, 11.5, 12.5, 11.8, 14, 12.2, 13.1], True)
    assert missed["verdict"] == "missed" and missed["median_bound"][0] > 1.1
    # a spread wider than the effect: undecided
    wide = ratio_summary(plain, [6, 15, 9, 14, 10, 20, 7, 12], True)
    assert wide["verdict"] == "undecided"
    # every pair within, but too few pairs for a bound
    assert ratio_summary([10, 10], [10.5, 10.9], True)["verdict"] == "undecided"


def test_throughput_is_worse_when_lower():
    assert verdict([0.95, 0.97, 1.02, 0.93, 0.99, 1.0], False) == "met"
    assert verdict([0.8, 0.85, 0.7, 0.82, 0.88, 0.79], False) == "missed"
    summary = ratio_summary([100, None], [120, 50], False, pooled_plain=100, pooled_secure=85)
    assert summary["ratios"] == [1.2] and summary["ratio_pooled"] == 0.85
    assert ratio_summary([None], [1.0], False)["verdict"] == "no data"


def test_tcp_router_variant_gives_every_rule_to_the_loopback(tmp_path):
    from mrmap.deploy.access_control import access_control
    from mrmap.deploy.certs import create_fleet, load_fleet

    create_fleet(tmp_path, ["r0", "r1"])
    fleet_acl = access_control(load_fleet(tmp_path))
    tcp_acl = tcp_access_control(tmp_path)
    assert tcp_acl["default_permission"] == "deny"
    assert [s["interfaces"] for s in tcp_acl["subjects"]] == [["lo"]]
    # the fleet router's allow-everything rule is left out: else nothing would be denied
    routers = [r for r in fleet_acl["rules"] if r["id"].startswith("router-")]
    assert routers and all("**" in r["key_exprs"] for r in routers)
    assert tcp_acl["rules"] == [r for r in fleet_acl["rules"] if r not in routers]
    assert tcp_acl["policies"][0]["rules"] == [r["id"] for r in tcp_acl["rules"]]
    assert not any("**" == k for r in tcp_acl["rules"] for k in r["key_exprs"])
