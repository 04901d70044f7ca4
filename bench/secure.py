"""What `--secure` costs: the same router + center topology over plain tcp and over TLS with
mutual TLS and the routers' access control, side by side in one run (modes alternate).

    python3 -m bench.secure [--seconds 20] [--rounds 1]

Modes: plain tcp; TLS + mutual TLS without access control (a bare Zenoh router: what the
rules add); `--secure`. Per mode: a router, `mrmap center` (a client of it) and robot
processes publishing real-sized registrations (541 beams) through the router. First 3
robots at 40 Hz each for --seconds: registration put -> its ack back at the robot, p50 / p99
[ms] (the center applies it with RegisterScan first, as in bench.latency's ack round trip).
Then one robot flat out for --seconds / 2: registrations acked per second (as
bench.capacity's flood). Ratios are against plain tcp (latency: > 1 is slower; throughput:
< 1 is slower); the target is a cost of at most 10 % for `--secure`. Prints one JSON line
last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

BEAMS = 541
LATENCY_ROBOTS = 3
RATE_HZ = 40.0
TARGET_COST = 0.10
CENTER_WAIT_S = 120.0  # [s] a robot waits this long at most for the center's token
# plain tcp; TLS + mutual TLS alone (a bare router); `--secure` (TLS + access control)
MODES = ("insecure", "tls", "secure")


def _registration_payload(robot: str, boot: str, seq: int) -> bytes:
    import numpy as np

    from mrmap.protocol.codec import encode
    from mrmap.protocol.messages import Registration, Scan

    ranges = (3.0 + np.sin(np.arange(BEAMS) * 0.05 + seq * 0.01)).astype(np.float32)
    scan = Scan(float(seq), -2.356, 4.712 / (BEAMS - 1), 0.1, 30.0, ranges)
    pose = (1.0 + 0.01 * seq, 14.0, 0.0)
    return encode(Registration(robot, boot, seq, float(seq), pose, pose, scan,
                               sent_at=time.time()))


def robot_process(conf_json: str, robot: str, seconds: float, rate_hz: float | None) -> dict:
    """Publish registrations (at rate_hz, or as fast as acks allow a window of 64) and time
    each one's ack; returns counts and round-trip times [ms]."""
    import uuid

    import zenoh

    from mrmap.protocol import keys
    from mrmap.protocol.codec import decode
    from mrmap.protocol.messages import Ack

    boot = uuid.uuid4().hex
    sent_at: dict[int, float] = {}
    rtt_ms: list[float] = []
    acked = [-1]
    cond = threading.Condition()

    def on_ack(sample) -> None:
        ack = decode(sample.payload.to_bytes(), expected_type=Ack)
        if ack.boot_id != boot or not ack.durable:
            return
        now = time.perf_counter()
        with cond:
            for seq in range(acked[0] + 1, ack.seq + 1):
                t = sent_at.pop(seq, None)
                if t is not None:
                    rtt_ms.append((now - t) * 1e3)
            acked[0] = max(acked[0], ack.seq)
            cond.notify_all()

    with zenoh.open(zenoh.Config.from_json5(conf_json)) as session:
        session.declare_subscriber(keys.ack_key("default", robot), on_ack)
        pub = session.declare_publisher(keys.register_key("default", robot),
                                        reliability=zenoh.Reliability.RELIABLE,
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + CENTER_WAIT_S  # the center is up (its token), bounded
        while time.monotonic() < deadline and not any(
                r.ok for r in session.liveliness().get(keys.alive_center_key("default"),
                                                       timeout=1.0)):
            time.sleep(0.2)
        time.sleep(1.0)
        start = time.perf_counter()
        seq = 0
        while time.perf_counter() - start < seconds:
            if rate_hz:
                due = start + seq / rate_hz
                time.sleep(max(0.0, due - time.perf_counter()))
            else:
                with cond:
                    cond.wait_for(lambda s=seq: s - acked[0] < 64, timeout=1.0)
            payload = _registration_payload(robot, boot, seq)
            with cond:
                sent_at[seq] = time.perf_counter()
            pub.put(payload)
            seq += 1
        elapsed = time.perf_counter() - start
        with cond:
            cond.wait_for(lambda: acked[0] >= seq - 1, timeout=10.0)
            done = acked[0] + 1
            times = list(rtt_ms)
    return {"robot": robot, "sent": seq, "acked": done, "seconds": elapsed, "rtt_ms": times}


def router_process(conf_json: str) -> None:
    """A bare Zenoh router (the bench's TLS-without-access-control mode) until SIGTERM."""
    import zenoh

    from mrmap.deploy.commands._process import stop_on_signals

    stop = stop_on_signals()
    with zenoh.open(zenoh.Config.from_json5(conf_json)):
        while not stop.wait(0.5):
            pass


def _run_mode(mode: str, certs: Path, tmp: Path, seconds: float) -> dict:
    import numpy as np

    from mrmap.deploy.distributed import ChildProcesses, cli_argv, free_port, wait_for_port
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    secure = mode != "insecure"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    flags = ("--secure", str(certs)) if secure else ("--mode", "client")
    children = ChildProcesses(tmp / mode / "logs")
    (tmp / mode).mkdir(parents=True, exist_ok=True)
    robots = [f"r{k}" for k in range(LATENCY_ROBOTS)]
    try:
        if mode == "tls":  # TLS and mutual TLS, no access control: what the rules cost
            router_conf = tmp / mode / "router.json5"
            router_conf.write_text(secure_config_json(
                zenoh_config_json("router", listen=[endpoint]), certs, "router", router=True))
            children.start("router", [sys.executable, "-m", "bench.secure", "--router-role",
                                      "--conf", str(router_conf)])
        else:
            children.start("router", cli_argv("router", "--listen", endpoint,
                                              *(("--secure", str(certs)) if secure else ())))
        wait_for_port(port, 60, children)
        children.start("center", cli_argv("center", "--robots", ",".join(robots),
                                          "--connect", endpoint, *flags))

        def conf(robot: str) -> Path:
            text = zenoh_config_json("client", [endpoint])
            if secure:
                text = secure_config_json(text, certs, robot)
            path = tmp / mode / f"{robot}.json5"
            path.write_text(text)
            return path

        def run_robots(names, rate, secs) -> list[dict]:
            procs = {}
            for r in names:
                argv = [sys.executable, "-m", "bench.secure", "--robot-role", r,
                        "--conf", str(conf(r)), "--seconds", str(secs)]
                if rate:
                    argv += ["--rate", str(rate)]
                procs[r] = children.start(f"robot-{r}-{rate}", argv)
            out = []
            for r, proc in procs.items():
                proc.wait(secs + 120)
                tail = children.log_tail(f"robot-{r}-{rate}", 1).strip()
                out.append(json.loads(tail) if tail.startswith("{") else {"error": tail})
            return out

        paced = run_robots(robots, RATE_HZ, seconds)
        rtt = np.concatenate([np.asarray(r.get("rtt_ms", []), dtype=float) for r in paced])
        flood = run_robots(robots[:1], None, seconds / 2)[0]
    finally:
        children.stop_all()
    return {"mode": mode,
            "rtt_p50_ms": float(np.percentile(rtt, 50)) if rtt.size else None,
            "rtt_p99_ms": float(np.percentile(rtt, 99)) if rtt.size else None,
            "paced_sent": sum(r.get("sent", 0) for r in paced),
            "paced_acked": sum(r.get("acked", 0) for r in paced),
            "flood_acked_per_s": flood.get("acked", 0) / max(flood.get("seconds", 1.0), 1e-9)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--rounds", type=int, default=1, help="insecure/secure pairs, alternating")
    p.add_argument("--robot-role", default=None, help=argparse.SUPPRESS)
    p.add_argument("--router-role", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--conf", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--rate", type=float, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.router_role:
        router_process(args.conf.read_text())
        return 0
    if args.robot_role:
        result = robot_process(args.conf.read_text(), args.robot_role, args.seconds, args.rate)
        print(json.dumps(result))
        return 0

    from mrmap.deploy.certs import create_fleet

    tmp = Path(tempfile.mkdtemp(prefix="mrmap_bench_secure_"))
    certs = tmp / "certs"
    create_fleet(certs, [f"r{k}" for k in range(LATENCY_ROBOTS)])
    runs = []
    for _ in range(args.rounds):
        for mode in MODES:
            run = _run_mode(mode, certs, tmp, args.seconds)
            print(json.dumps(run), file=sys.stderr)
            runs.append(run)

    def mean(mode, key):
        vals = [r[key] for r in runs if r["mode"] == mode and r[key] is not None]
        return sum(vals) / len(vals) if vals else None

    summary = {"bench": "secure", "seconds": args.seconds, "rounds": args.rounds}
    for key in ("rtt_p50_ms", "rtt_p99_ms", "flood_acked_per_s"):
        a = mean("insecure", key)
        for mode in MODES:
            summary[f"{mode}_{key}"] = mean(mode, key)
        for mode in MODES[1:]:
            b = mean(mode, key)
            summary[f"ratio_{key}" if mode == "secure" else f"ratio_{mode}_{key}"] = \
                None if not a or b is None else b / a
    p99, flood = summary["ratio_rtt_p99_ms"], summary["ratio_flood_acked_per_s"]
    summary["within_target"] = None if p99 is None or flood is None else \
        (p99 <= 1 + TARGET_COST and flood >= 1 - TARGET_COST)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
