"""What TLS and the access control add to one registration's round trip, interleaved so that a
machine whose load drifts weighs on both alike.

    python3 -m bench.secure_rtt [--pairs 2000] [--rate 100] [--blocks 10]

Two routers side by side, one plain tcp, one `--secure` (TLS, mutual TLS, the fleet's access
control). Behind each, an echo process (a client with the center's identity) answers every
`robot/r0/register` sample with a `robot/r0/ack`; a robot process (r0's identity) sends a
registration-sized payload (541 beams, as bench.latency's) through each router in turn,
each after the other's ack, which of the two goes first alternating pair by pair: round
trip robot -> router -> center -> router -> robot [ms], four links crossed, what TLS adds to
every registration in bench.latency (the RegisterScan work behind it is the same in both
modes and not here). Reports p50 / p99 per mode, their ratios, and the ratio per block of
consecutive pairs (its spread: how far the machine's noise moves it). Prints one JSON line
last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.secure_pairs import (  # noqa: E402
    PLAIN,
    SECURE,
    TARGET_COST,
    ratio_summary,
    round_order,
)

PAYLOAD_BYTES = 2_400  # [B] a 541-beam registration, msgpack
ACK_TIMEOUT_S = 5.0
FLEET = "mrmap/default"


def _conf(port: int, certs: Path | None, identity: str) -> str:
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    text = zenoh_config_json("client", [f"tcp/127.0.0.1:{port}"])
    return text if certs is None else secure_config_json(text, certs, identity)


def echo_process(ports: dict[str, int], certs: Path, seconds: float) -> None:
    """The center's part: every register sample answered with an ack, on each router."""
    from contextlib import ExitStack

    import zenoh

    with ExitStack() as stack:
        for mode, port in ports.items():
            session = stack.enter_context(zenoh.open(zenoh.Config.from_json5(
                _conf(port, certs if mode == SECURE else None, "center"))))
            ack = session.declare_publisher(f"{FLEET}/robot/r0/ack")
            session.declare_subscriber(f"{FLEET}/robot/r0/register",
                                       lambda _sample, ack=ack: ack.put(b"ack"))
        time.sleep(seconds)


def ping_process(ports: dict[str, int], certs: Path, pairs: int, rate_hz: float) -> dict:
    """Alternate one registration through each router, each after the previous one's ack;
    returns the round trips [ms] per mode, in order."""
    from contextlib import ExitStack

    import zenoh

    rtt: dict[str, list[float]] = {mode: [] for mode in ports}
    lost = {mode: 0 for mode in ports}
    with ExitStack() as stack:
        pubs, events = {}, {}
        for mode, port in ports.items():
            session = stack.enter_context(zenoh.open(zenoh.Config.from_json5(
                _conf(port, certs if mode == SECURE else None, "r0"))))
            event = threading.Event()
            session.declare_subscriber(f"{FLEET}/robot/r0/ack", lambda _s, e=event: e.set())
            pubs[mode] = session.declare_publisher(
                f"{FLEET}/robot/r0/register", reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK)
            events[mode] = event
        payload = os.urandom(PAYLOAD_BYTES)
        deadline = time.monotonic() + 60.0  # both echoes answer before the timed pairs
        while time.monotonic() < deadline:
            for mode, pub in pubs.items():
                events[mode].clear()
                pub.put(payload)
            if all(e.wait(1.0) for e in events.values()):
                break
        period = 1.0 / rate_hz
        for k in range(pairs):
            for mode in round_order(k):  # who goes first alternates: the first of a pair
                # pays the wake-up after the sleep (measured: 0.16 ms of a 0.8 ms p50)
                events[mode].clear()
                t0 = time.perf_counter()
                pubs[mode].put(payload)
                if events[mode].wait(ACK_TIMEOUT_S):
                    rtt[mode].append((time.perf_counter() - t0) * 1e3)
                else:
                    lost[mode] += 1
            time.sleep(period)
    return {"rtt_ms": rtt, "lost": lost}


def _stats(samples: list[float]) -> dict:
    import numpy as np

    if not samples:
        return {"p50_ms": None, "p99_ms": None, "n": 0}
    p50, p99 = np.percentile(np.asarray(samples), [50, 99])
    return {"p50_ms": round(float(p50), 3), "p99_ms": round(float(p99), 3), "n": len(samples)}


def measure(pairs: int, rate_hz: float, blocks: int) -> dict:
    from mrmap.deploy.certs import create_fleet
    from mrmap.deploy.distributed import ChildProcesses, cli_argv, free_port, wait_for_port

    tmp = Path(tempfile.mkdtemp(prefix="mrmap_secure_rtt_"))
    certs = tmp / "certs"
    create_fleet(certs, ["r0"])
    ports = {PLAIN: free_port(), SECURE: free_port()}
    children = ChildProcesses(tmp / "logs")
    seconds = pairs * (1.0 / rate_hz + 0.05) + 120.0
    try:
        for mode, port in ports.items():
            secure = ("--secure", str(certs)) if mode == SECURE else ()
            children.start(f"router_{mode}", cli_argv("router", "--listen",
                                                      f"tcp/127.0.0.1:{port}", *secure))
            wait_for_port(port, 60, children)
        argv = [sys.executable, "-m", "bench.secure_rtt", "--ports",
                json.dumps(ports), "--certs", str(certs)]
        children.start("echo", [*argv, "--role", "echo", "--seconds", str(seconds)])
        ping = children.start("ping", [*argv, "--role", "ping", "--pairs", str(pairs),
                                       "--rate", str(rate_hz)])
        ping.wait(seconds)
        lines = children.log_tail("ping", 1).strip().splitlines()
        result = json.loads(lines[-1]) if lines else {"rtt_ms": {PLAIN: [], SECURE: []},
                                                      "lost": {}}
    finally:
        children.stop_all()
    rtt = result["rtt_ms"]
    n = min(len(rtt[PLAIN]), len(rtt[SECURE]))
    size = max(1, n // blocks)
    per_block = {mode: [rtt[mode][k:k + size] for k in range(0, n - size + 1, size)]
                 for mode in (PLAIN, SECURE)}
    out = {"bench": "secure_rtt", "pairs": pairs, "rate_hz": rate_hz, "blocks": blocks,
           "payload_bytes": PAYLOAD_BYTES, "target_cost": TARGET_COST,
           "lost": result["lost"], PLAIN: _stats(rtt[PLAIN]), SECURE: _stats(rtt[SECURE])}
    for key in ("p50_ms", "p99_ms"):
        out[f"ratio_{key}"] = ratio_summary(
            [_stats(b)[key] for b in per_block[PLAIN]],
            [_stats(b)[key] for b in per_block[SECURE]], True,
            out[PLAIN][key], out[SECURE][key])
    p50 = (out[PLAIN]["p50_ms"], out[SECURE]["p50_ms"])
    out["added_p50_ms"] = None if None in p50 else round(p50[1] - p50[0], 3)
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--rate", type=float, default=100.0, help="pairs per second at most")
    p.add_argument("--blocks", type=int, default=10, help="blocks of pairs for the spread")
    p.add_argument("--role", choices=("echo", "ping"), default=None, help=argparse.SUPPRESS)
    p.add_argument("--ports", default=None, help=argparse.SUPPRESS)
    p.add_argument("--certs", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role == "echo":
        echo_process(json.loads(args.ports), args.certs, args.seconds)
        return 0
    if args.role == "ping":
        print(json.dumps(ping_process(json.loads(args.ports), args.certs, args.pairs,
                                      args.rate)))
        return 0
    print(json.dumps(measure(args.pairs, args.rate, args.blocks)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
