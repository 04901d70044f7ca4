"""What TLS and the access control add to one registration's round trip, interleaved so that a
machine whose load drifts weighs on both alike.

    python3 -m bench.secure_rtt [--pairs 2000] [--rate 100] [--blocks 10]
        [--modes tcp,secure] [--payload-bytes 2400]

Two routers side by side, one plain tcp, one `--secure` (TLS, mutual TLS, the fleet's access
control); `--modes tcp,tcp_acl,tls,secure` adds the variants of bench/secure_routers.py (the
rules over tcp, TLS without the rules), a router each, to say which part costs. Behind each,
an echo process (a client with the center's identity) answers every `robot/r0/register`
sample with a `robot/r0/ack`; a robot process (r0's identity) sends a registration-sized
payload (541 beams, as bench.latency's; `--payload-bytes`: another size, to tell a cost per
byte from one per message) through each router in turn, each after the previous one's ack,
which goes first rotating pair by pair: round trip robot -> router -> center -> router ->
robot [ms], four links crossed, what the links add to every registration in bench.latency
(the RegisterScan work behind it is the same in every mode and not here). Reports p50 / p99
per mode, their ratios to tcp's, and the ratios per block of consecutive pairs (their
spread: how far the machine's noise moves them). Prints one JSON line last. Measures only;
asserts nothing.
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
from bench.secure_routers import clients_secure, router_argv  # noqa: E402

PAYLOAD_BYTES = 2_400  # [B] a 541-beam registration, msgpack
ACK_TIMEOUT_S = 5.0
FLEET = "mrmap/default"


def _conf(port: int, certs: Path | None, identity: str) -> str:
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    text = zenoh_config_json("client", [f"tcp/127.0.0.1:{port}"])
    return text if certs is None else secure_config_json(text, certs, identity)


def echo_process(ports: dict[str, int], certs: Path, seconds: float) -> None:
    """The center's part: every register sample answered with an ack, on each router (a
    TLS client with the center's certificate where the mode's clients are)."""
    from contextlib import ExitStack

    import zenoh

    with ExitStack() as stack:
        for mode, port in ports.items():
            session = stack.enter_context(zenoh.open(zenoh.Config.from_json5(
                _conf(port, certs if clients_secure(mode) else None, "center"))))
            ack = session.declare_publisher(f"{FLEET}/robot/r0/ack")
            session.declare_subscriber(f"{FLEET}/robot/r0/register",
                                       lambda _sample, ack=ack: ack.put(b"ack"))
        time.sleep(seconds)


def ping_process(ports: dict[str, int], certs: Path, pairs: int, rate_hz: float,
                 payload_bytes: int = PAYLOAD_BYTES) -> dict:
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
                _conf(port, certs if clients_secure(mode) else None, "r0"))))
            event = threading.Event()
            session.declare_subscriber(f"{FLEET}/robot/r0/ack", lambda _s, e=event: e.set())
            pubs[mode] = session.declare_publisher(
                f"{FLEET}/robot/r0/register", reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK)
            events[mode] = event
        payload = os.urandom(payload_bytes)
        deadline = time.monotonic() + 60.0  # both echoes answer before the timed pairs
        while time.monotonic() < deadline:
            for mode, pub in pubs.items():
                events[mode].clear()
                pub.put(payload)
            if all(e.wait(1.0) for e in events.values()):
                break
        period = 1.0 / rate_hz
        for k in range(pairs):
            for mode in round_order(k, tuple(pubs)):  # who goes first rotates: the first
                # of a pair pays the wake-up after the sleep (measured: 0.16 ms of 0.8 ms)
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


def measure(pairs: int, rate_hz: float, blocks: int,
            modes: tuple[str, ...] = (PLAIN, SECURE), payload_bytes: int = PAYLOAD_BYTES) -> dict:
    from mrmap.deploy.certs import create_fleet
    from mrmap.deploy.distributed import ChildProcesses, cli_argv, free_port, wait_for_port

    tmp = Path(tempfile.mkdtemp(prefix="mrmap_secure_rtt_"))
    certs = tmp / "certs"
    create_fleet(certs, ["r0"])
    ports = {mode: free_port() for mode in modes}
    children = ChildProcesses(tmp / "logs")
    seconds = pairs * len(modes) * (1.0 / rate_hz + 0.05) + 120.0
    try:
        for mode, port in ports.items():
            argv = router_argv(mode, certs, port, tmp / "routers")
            if argv is None:  # tcp and secure: `mrmap router` as deploy/secure_demo.py runs it
                secure = ("--secure", str(certs)) if mode == SECURE else ()
                argv = cli_argv("router", "--listen", f"tcp/127.0.0.1:{port}", *secure)
            children.start(f"router_{mode}", argv)
            wait_for_port(port, 60, children)
        argv = [sys.executable, "-m", "bench.secure_rtt", "--ports",
                json.dumps(ports), "--certs", str(certs)]
        children.start("echo", [*argv, "--role", "echo", "--seconds", str(seconds)])
        ping = children.start("ping", [*argv, "--role", "ping", "--pairs", str(pairs),
                                       "--rate", str(rate_hz),
                                       "--payload-bytes", str(payload_bytes)])
        ping.wait(seconds)
        lines = children.log_tail("ping", 1).strip().splitlines()
        result = json.loads(lines[-1]) if lines else {"rtt_ms": {m: [] for m in modes},
                                                      "lost": {}}
    finally:
        children.stop_all()
    out = {"bench": "secure_rtt", "pairs": pairs, "rate_hz": rate_hz, "blocks": blocks,
           "modes": list(modes), "payload_bytes": payload_bytes, "target_cost": TARGET_COST,
           "lost": result["lost"]}
    out.update(mode_figures(result["rtt_ms"], blocks))
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    return out


def mode_figures(rtt: dict[str, list[float]], blocks: int) -> dict:
    """Per mode its p50 / p99; per mode but tcp its ratios to tcp (per block of consecutive
    pairs, their median and bound; pooled) and the p50 it adds [ms]. The two-mode run keeps
    its keys (`ratio_p50_ms`, `added_p50_ms` for secure); the others are `<mode>_...`."""
    n = min(len(v) for v in rtt.values())
    size = max(1, n // blocks)
    per_block = {mode: [v[k:k + size] for k in range(0, n - size + 1, size)]
                 for mode, v in rtt.items()}
    out = {mode: _stats(v) for mode, v in rtt.items()}
    for mode in rtt:
        if mode == PLAIN:
            continue
        prefix = "" if mode == SECURE else f"{mode}_"
        for key in ("p50_ms", "p99_ms"):
            out[f"{prefix}ratio_{key}"] = ratio_summary(
                [_stats(b)[key] for b in per_block[PLAIN]],
                [_stats(b)[key] for b in per_block[mode]], True,
                out[PLAIN][key], out[mode][key])
        p50 = (out[PLAIN]["p50_ms"], out[mode]["p50_ms"])
        out[f"{prefix}added_p50_ms"] = None if None in p50 else round(p50[1] - p50[0], 3)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--rate", type=float, default=100.0, help="pairs per second at most")
    p.add_argument("--blocks", type=int, default=10, help="blocks of pairs for the spread")
    p.add_argument("--payload-bytes", type=int, default=PAYLOAD_BYTES,
                   help=f"the registration's size [B] (default {PAYLOAD_BYTES})")
    p.add_argument("--modes", default=f"{PLAIN},{SECURE}",
                   help="the router variants, tcp among them (tcp, tcp_acl, tls, secure, tcp_twin; "
                        "bench/secure_routers.py)")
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
                                      args.rate, args.payload_bytes)))
        return 0
    from bench.latency_secure import parse_modes

    try:
        modes = parse_modes(args.modes, "bench.secure_rtt")
    except SystemExit as e:  # its one-line reason, with argparse's code for a bad option
        p.exit(2, f"{e}\n")
    if args.payload_bytes < 1:
        p.exit(2, "bench.secure_rtt: --payload-bytes must be >= 1\n")
    print(json.dumps(measure(args.pairs, args.rate, args.blocks, modes, args.payload_bytes)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
