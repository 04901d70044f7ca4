"""bench/secure_rtt.py: the figures per router variant (`--modes`), each against tcp's, and its
options refused with one line (it must be able to say "missed" for one variant and "met" for
another in the same run)."""

import random
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.secure_rtt import mode_figures  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _round_trips(n: int, scale: float, seed: int) -> list[float]:
    rng = random.Random(seed)
    return [scale * (0.8 + rng.expovariate(1 / 0.1)) for _ in range(n)]


def test_each_variant_is_judged_against_tcp_and_secure_keeps_its_keys():
    rtt = {"tcp": _round_trips(1000, 1.0, 1), "tcp_acl": _round_trips(1000, 1.0, 2),
           "tls": _round_trips(1000, 1.3, 3), "secure": _round_trips(1000, 1.3, 4)}
    figures = mode_figures(rtt, blocks=10)
    assert figures["tls_ratio_p50_ms"]["verdict"] == "missed"
    assert figures["ratio_p50_ms"]["verdict"] == "missed"  # secure: the two-mode run's key
    assert figures["tcp_acl_ratio_p50_ms"]["verdict"] == "met"
    assert len(figures["tls_ratio_p50_ms"]["ratios"]) == 10
    added = figures["tls_added_p50_ms"]
    assert 0.2 < added < 0.35  # 30 % of a ~0.87 ms median
    assert figures["tcp"]["n"] == 1000 and "tcp_ratio_p50_ms" not in figures


def test_blocks_use_the_pairs_every_mode_has():
    rtt = {"tcp": _round_trips(95, 1.0, 5), "tls": _round_trips(100, 1.0, 6)}
    figures = mode_figures(rtt, blocks=10)
    assert len(figures["tls_ratio_p99_ms"]["ratios"]) == 10  # 95 pairs: 10 blocks of 9
    assert figures["tls"]["n"] == 100  # the mode's own figure keeps all its samples


def test_bad_options_are_one_line_and_exit_2():
    for argv in (["--modes", "tls,secure"], ["--modes", "tcp,quic"],
                 ["--payload-bytes", "0"]):
        done = subprocess.run([sys.executable, "-m", "bench.secure_rtt", *argv], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, (argv, done.stderr)
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_the_twin_is_the_baselines_own_router_and_a_mode_of_its_own(tmp_path):
    from bench.latency_secure import parse_modes
    from bench.secure_routers import clients_secure, router_argv

    # None: deploy/secure_demo.py starts `mrmap router` as it does for tcp, plain clients
    assert router_argv("tcp_twin", tmp_path, 7999, tmp_path) is None
    assert not clients_secure("tcp_twin")
    assert parse_modes("tcp_twin,tcp") == ("tcp", "tcp_twin")
