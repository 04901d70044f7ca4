"""bench/secure_cpu.py and bench/secure_merge.py: CPU per thread kind from two snapshots,
perf's flat profile sorted into kinds, several --secure runs' pairs merged into one sample,
and the pooled-percentile ratio's bootstrap verdict (it must be able to say "missed")."""

import json
import os
import random
import sys
import threading
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.secure_cpu import perf_kinds, thread_cpu, thread_groups  # noqa: E402
from bench.secure_merge import last_json, merge, pooled_ratio  # noqa: E402


def test_thread_groups_sum_by_kind_and_count_new_threads_from_zero():
    before = {"rx-0/11": 1.0, "rx-1/12": 2.0, "python/10": 5.0}
    after = {"rx-0/11": 1.5, "rx-1/12": 2.25, "python/10": 5.5, "tx-0/13": 0.125}
    assert thread_groups(before, after) == {"rx": 0.75, "python": 0.5, "tx": 0.125}


def test_thread_cpu_reads_this_process_and_grows_with_work():
    first = thread_cpu(os.getpid())
    assert first and all(v >= 0 for v in first.values())
    total = 0
    for k in range(200_000):  # bounded work on this thread
        total += k * k
    assert total > 0
    # this thread's own entry: other threads of the test process may end in between
    mine = next(k for k in first if k.endswith(f"/{threading.get_native_id()}"))
    assert thread_cpu(os.getpid())[mine] > first[mine]


def test_perf_kinds_sorts_symbols_and_keeps_uring_out_of_tls():
    report = "\n".join([
        "# comment",
        "    40.00%  [kernel.kallsyms]  [k] finish_task_switch.isra.0      -      -  ",
        "    10.00%  zenoh.abi3.so  [.] <rustls::conn::ConnectionCore<X>>::process_new_packets",
        "     5.00%  zenoh.abi3.so  [.] ring_core_0_17_14__gcm_ghash_vpclmulqdq_avx2_1",
        "     7.50%  zenoh.abi3.so  [.] <zenoh::net::routing::interceptor::access_control::"
        "EgressAclEnforcer as X>::action",
        "     2.50%  zenoh.abi3.so  [.] zenoh_transport::unicast::universal::link::"
        "rx_task_non_uring::{closure#0}",
        "     1.00%  zenoh.abi3.so  [.] <KeyExprTreeNode<zenoh::net::routing::interceptor::"
        "low_pass::LowPassFilter>>::next",
        "    34.00%  libc.so.6  [.] epoll_wait",
    ])
    assert perf_kinds(report) == {"kernel": 40.0, "tls": 15.0, "access_control": 7.5,
                                  "transport": 2.5, "other_interceptors": 1.0,
                                  "other": 34.0}


def _result(bench, plain_values, secure_values, figure, out=None):
    runs = []
    for k, (p, s) in enumerate(zip(plain_values, secure_values, strict=True)):
        runs += [{"pair": k, "mode": "tcp", figure: p}, {"pair": k, "mode": "secure", figure: s}]
    result = {"bench": bench, "modes": ["tcp", "secure"], "pairs": len(runs) // 2,
              "runs": runs}
    if out is not None:
        result["out"] = str(out)
    return result


def test_merge_puts_the_pairs_of_several_runs_into_one_sign_test():
    first = _result("capacity", [100.0] * 3, [70.0, 75.0, 80.0], "registrations_per_s")
    second = _result("capacity", [100.0] * 3, [72.0, 78.0, 71.0], "registrations_per_s")
    merged = merge([first, second])
    rate = merged["registrations_per_s"]
    assert merged["pairs"] == 6 and rate["pairs"] == 6
    assert rate["verdict"] == "missed"  # 6 pairs, every one 20-30 % short
    alone = merge([first])["registrations_per_s"]
    assert alone["verdict"] == "undecided"  # 3 pairs: no bound


def test_merge_takes_a_figure_only_from_the_runs_that_have_it():
    # runs from before the generator's CPU was measured merge with newer ones
    old = _result("capacity", [100.0] * 2, [90.0, 95.0], "registrations_per_s")
    new = _result("capacity", [20.0] * 5, [30.0] * 5, "generator_cpu_us_per_registration")
    merged = merge([old, new])
    assert merged["pairs"] == 7
    generator = merged["generator_cpu_us_per_registration"]
    assert generator["pairs"] == 5 and generator["verdict"] == "missed"  # 1.5x in every pair
    assert merged["registrations_per_s"]["pairs"] == 2


def test_merge_refuses_runs_of_different_benchmarks():
    with pytest.raises(ValueError):
        merge([_result("capacity", [1.0], [1.0], "registrations_per_s"),
               _result("latency", [1.0], [1.0], "p99_ms")])


def test_last_json_takes_the_result_line(tmp_path):
    path = tmp_path / "run.json"
    path.write_text('not json\n{"bench": "latency", "pairs": 1}\n')
    assert last_json(path) == {"bench": "latency", "pairs": 1}
    path.write_text("nothing here\n")
    with pytest.raises(ValueError):
        last_json(path)


def _pairs(n, cost, seed=3):
    rng = random.Random(seed)
    pairs = []
    for _ in range(n):
        load = rng.uniform(0.8, 1.6)  # each pair its own machine load, both modes alike
        plain = [load * rng.lognormvariate(2.3, 0.4) for _ in range(150)]
        secure = [load * (1 + cost) * rng.lognormvariate(2.3, 0.4) for _ in range(150)]
        pairs.append({"tcp": plain, "secure": secure})
    return pairs


def test_pooled_ratio_says_missed_for_a_real_cost_and_met_for_none():
    missed = pooled_ratio(_pairs(12, 0.5), "secure", 99)
    assert missed["verdict"] == "missed" and missed["interval"][0] > 1.1
    met = pooled_ratio(_pairs(12, 0.0), "secure", 50)
    assert met["verdict"] == "met" and met["interval"][1] <= 1.1
    few = pooled_ratio(_pairs(2, 0.0), "secure", 99)
    assert few["verdict"] in ("met", "undecided")


def test_merge_adds_the_pooled_latency_from_the_run_folders(tmp_path):
    pairs = _pairs(3, 0.0)
    for k, pair in enumerate(pairs):
        for mode, samples in pair.items():
            agents = tmp_path / f"pair{k}_{mode}" / "agents"
            agents.mkdir(parents=True)
            # the loader keeps registrations captured SETTLE_S after the first ack (the
            # last agent's; here the only one): rows seq, capture, put, ack [s]
            warm = [[0, 100.0, 100.0, 100.5]]
            steady = [[k + 1, 102.0 + k, 102.0 + k, 102.0 + k + v / 1e3]
                      for k, v in enumerate(samples)]
            (agents / "agent_r0.json").write_text(json.dumps(
                {"registration_timeline": warm + steady,
                 "latency_samples_ms": [500.0] + samples}))
    result = _result("latency", [10.0] * 3, [10.0] * 3, "p99_ms", out=tmp_path)
    pooled = merge([result])["pooled"]["secure"]
    assert pooled["p99"]["pairs"] == 3 and 0.7 < pooled["p50"]["ratio"] < 1.3
