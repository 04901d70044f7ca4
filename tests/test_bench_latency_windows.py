"""bench.latency --secure --concurrent: the common windows of fleets run at once, the paired
window bootstrap of the pooled p99 ratio and its verdict, and the delay relay that makes one
side slower on purpose (real TCP on loopback)."""

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.latency_windows import (  # noqa: E402
    MIN_WINDOWS,
    block_windows,
    per_window_ratios,
    window_median_ratio,
    windowed_ratio,
)
from bench.latency_windows import main as windows_main  # noqa: E402
from mrmap.deploy.distributed import free_port  # noqa: E402

RELAY = Path(__file__).resolve().parents[1] / "bench" / "delay_relay.py"


def _agent(folder: Path, robot: str, rows) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"agent_{robot}.json").write_text(json.dumps(
        {"robot_id": robot, "registration_timeline": rows}))


def test_windows_run_from_the_last_first_ack_of_any_fleet_to_the_stop(tmp_path):
    # fleet a's agent is up at 100 s, fleet b's at 102 s; one stop at 130 s; 10 s windows
    a = [[k, 100.0 + 0.1 * k, 0.0, 100.0 + 0.1 * k + 0.020] for k in range(300)]
    b = [[k, 102.0 + 0.1 * k, 0.0, 102.0 + 0.1 * k + 0.030] for k in range(300)]
    _agent(tmp_path / "a" / "agents", "r0", a)
    _agent(tmp_path / "b" / "agents", "r0", b)
    windows = block_windows({"tcp": tmp_path / "a", "secure": tmp_path / "b"}, stop_at=130.0,
                            window_s=10.0, settle_s=1.0)
    start = b[0][3] + 1.0  # 103.03 s: two whole windows before 130 s
    assert len(windows) == 2
    for k, w in enumerate(windows):
        lo, hi = start + 10.0 * k, start + 10.0 * (k + 1)
        assert len(w["tcp"]) == sum(1 for r in a if lo <= r[1] < hi)
        assert len(w["secure"]) == sum(1 for r in b if lo <= r[1] < hi)
        assert w["tcp"] == pytest.approx([20.0] * len(w["tcp"]))
        assert w["secure"] == pytest.approx([30.0] * len(w["secure"]))
    assert per_window_ratios(windows, "tcp", "secure") == [1.5, 1.5]


def test_a_fleet_without_registrations_gives_no_windows(tmp_path):
    _agent(tmp_path / "a" / "agents", "r0", [[0, 1.0, 1.0, 1.1]])
    (tmp_path / "b" / "agents").mkdir(parents=True)
    assert block_windows({"tcp": tmp_path / "a", "secure": tmp_path / "b"}, 100.0, 10.0,
                         1.0) == []


def _fleet_windows(rng, n_windows: int, cost: float) -> list[dict[str, list[float]]]:
    """Windows of two fleets under one shared load: each window's load scales both alike,
    stalls (a heavy tail) hit each fleet on its own; `cost` multiplies the second's."""
    windows = []
    for _ in range(n_windows):
        load = rng.lognormal(0.0, 0.4)
        w = {}
        for mode, factor in (("tcp", 1.0), ("secure", cost)):
            base = 20.0 * load * rng.lognormal(0.0, 0.3, 120)
            stalls = rng.random(120) < 0.02
            base[stalls] += rng.exponential(60.0 * load, stalls.sum())
            w[mode] = list(base * factor)
        windows.append(w)
    return windows


def test_the_verdict_is_met_without_a_cost_and_flips_to_missed_with_one():
    # the same fleets' windows, the second with and without a 30 % cost
    same = windowed_ratio(_fleet_windows(np.random.default_rng(0), 50, 1.0), "tcp", "secure",
                          draws=500)
    slower = windowed_ratio(_fleet_windows(np.random.default_rng(0), 50, 1.3), "tcp",
                            "secure", draws=500)
    assert same["interval"][0] < 1.0 < same["interval"][1]
    assert same["verdict"] == "met"
    assert slower["ratio"] > 1.1 and slower["interval"][0] > 1.1
    assert slower["verdict"] == "missed"
    assert same["samples"] == {"tcp": 6000, "secure": 6000}


def test_the_median_of_window_ratios_is_met_without_a_cost_and_missed_with_one():
    same = window_median_ratio(_fleet_windows(np.random.default_rng(0), 100, 1.0), "tcp",
                               "secure")
    slower = window_median_ratio(_fleet_windows(np.random.default_rng(0), 100, 1.3), "tcp",
                                 "secure")
    assert same["bound"][0] < 1.0 < same["bound"][1] <= 1.1 and same["verdict"] == "met"
    assert slower["bound"][0] > 1.1 and slower["verdict"] == "missed"
    # the shared load shows as correlated window tails; the ratios themselves independent
    assert same["window_p99_correlation"] > 0.3 and abs(same["lag1_autocorrelation"]) < 0.3
    few = window_median_ratio(_fleet_windows(np.random.default_rng(0), 4, 2.0), "tcp",
                              "secure")
    assert few["bound"] is None and few["verdict"] == "undecided"


def test_runs_are_reread_from_their_folders(tmp_path, capsys):
    # one concurrent block, both fleets up at 100 s, stop at 160 s: 11 windows of 5 s
    for mode, latency in (("tcp", 0.020), ("secure", 0.050)):
        out = tmp_path / f"pair0_{mode}"
        rows = [[k, 100.0 + 0.1 * k, 0.0, 100.0 + 0.1 * k + latency] for k in range(600)]
        _agent(out / "agents", "r0", rows)
        (out / "stop_at.json").write_text(json.dumps({"stop_at": 160.0}))
    run = tmp_path / "run.json"
    run.write_text("progress\n" + json.dumps({"bench": "latency", "concurrent": True,
                                              "modes": ["tcp", "secure"], "pairs": 1,
                                              "out": str(tmp_path)}))
    assert windows_main([str(run), "--window", "5"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    p99 = result["windowed"]["secure"]["p99"]
    assert result["windows"] == 11
    assert p99["median_of_windows"]["median"] == 2.5
    assert p99["median_of_windows"]["verdict"] == "missed"
    assert p99["pooled"]["ratio"] == 2.5 and p99["pooled"]["verdict"] == "missed"
    run.write_text(json.dumps({"bench": "latency", "concurrent": False}))
    with pytest.raises(SystemExit, match="bench.latency_windows: runs of bench.latency"):
        windows_main([str(run)])


def test_too_few_windows_are_undecided_however_large_the_ratio():
    rng = np.random.default_rng(2)
    few = windowed_ratio(_fleet_windows(rng, MIN_WINDOWS - 1, 2.0), "tcp", "secure")
    assert few["ratio"] > 1.5 and few["interval"] is None and few["verdict"] == "undecided"
    assert windowed_ratio([], "tcp", "secure")["verdict"] == "no data"


def test_the_interval_is_the_same_for_the_same_windows():
    windows = _fleet_windows(np.random.default_rng(3), 20, 1.0)
    assert windowed_ratio(windows, "tcp", "secure", draws=300) == \
        windowed_ratio(windows, "tcp", "secure", draws=300)


ECHO_SERVER = """
import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("127.0.0.1", int(sys.argv[1]))); s.listen(4)
while True:
    c, _ = s.accept()
    while True:
        data = c.recv(65536)
        if not data:
            break
        c.sendall(data)
    c.close()
"""


def _connect(port: int, timeout_s: float = 30.0) -> socket.socket:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return socket.create_connection(("127.0.0.1", port), timeout=10)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def test_the_relay_forwards_every_byte_in_order_later_and_ends_with_its_router():
    listen, inner, delay_ms = free_port(), free_port(), 40.0
    relay = subprocess.Popen([sys.executable, str(RELAY), "--listen-port", str(listen),
                              "--to-port", str(inner), "--delay-ms", str(delay_ms), "--",
                              sys.executable, "-c", ECHO_SERVER, str(inner)])
    try:
        with _connect(listen) as conn:
            payload = bytes(range(256)) * 2000  # 512 kB: many chunks each way
            t0 = time.monotonic()
            conn.sendall(payload[:10])
            first = b""
            while len(first) < 10:
                first += conn.recv(10 - len(first))
            # a lower bound only (the relay holds each chunk delay_ms each way), never flaky
            assert time.monotonic() - t0 >= 2 * delay_ms / 1e3
            assert first == payload[:10]
            conn.sendall(payload[10:])
            echoed = b""
            while len(echoed) < len(payload) - 10:
                chunk = conn.recv(65536)
                assert chunk, "the relay closed early"
                echoed += chunk
            assert first + echoed == payload
        relay.send_signal(signal.SIGTERM)
        assert relay.wait(30) == 0
        with socket.socket() as probe:  # its router is gone with it
            assert probe.connect_ex(("127.0.0.1", inner)) != 0
    finally:
        if relay.poll() is None:
            relay.kill()
            relay.wait(10)


@pytest.mark.parametrize("argv, message", [
    (["--secure", "--slow-mode", "tls"], "--slow-mode 'tls': give one of --modes"),
    (["--secure", "--concurrent", "--window", "0"], "--window must be > 0"),
])
def test_bad_options_are_one_line_and_exit_2(argv, message, capsys):
    from bench.latency import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench.latency: ") and message in err[0]


def test_the_runs_verdict_needs_both_figures():
    from bench.latency_windows import joint_verdict

    assert joint_verdict("met", "met") == "met"
    assert joint_verdict("met", "undecided") == "undecided"
    assert joint_verdict("undecided", "missed") == "missed"
    assert joint_verdict("met", "missed") == "missed"
    assert joint_verdict() == "undecided"
