"""What a starved viewer costs the fleet's publishers over its Zenoh link, side by side in one
run: this process publishes like the center (TILES tile publishers, congestion control
drop, a burst of all of them at BURST_HZ) and like an agent (a reliable registration with
congestion control block after each burst), to one subscriber process per mode:

- `none`: no subscriber (the puts' own cost);
- `channel`: the viewer's way (deploy.viewer.fleet): ring channels that its Python never
  drains here (Python starved, Zenoh's threads running: SCHED_IDLE on the Python threads
  only, deploy.viewer.idle_policy);
- `callback`: a Python callback that waits CALLBACK_STALL_S per sample, on Zenoh's
  receiving thread (a callback waiting for the GIL of a starved thread);
- `stopped`: the channel subscriber SIGSTOPped after it is up (every thread starved: a
  viewer wholly under SCHED_IDLE, or at nice 10, on a saturated machine).

Per mode: the wall time of each burst's tile puts and of each registration put [ms], p50 /
p99 / max, and each mode's p99 against `none`'s (a ratio far above 1: the subscriber's
stall reaches the publisher). Wall time, not CPU: a put that waits is the cost.

    python3 -m bench.viewer_link [--seconds 6] [--modes none,channel,callback,stopped]

Prints each mode on stderr and one JSON line last. Measures only.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/viewer_link.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TILES = 64  # tile publishers, each put once a burst
TILE_BYTES = 2048  # incompressible payload (a compressed tile is ~0.5-1.5 KB)
REGISTRATION_BYTES = 2300
BURST_HZ = 20.0
CALLBACK_STALL_S = 0.2
MODES = ("none", "channel", "callback", "stopped")
FLEET = "default"


def _child(mode: str, port: int) -> int:
    """The subscriber: connect, subscribe the tiles and the registrations as `mode` says,
    print "ready", then idle until killed."""
    import zenoh

    from mrmap.protocol import keys
    from mrmap.protocol.endpoints import zenoh_config_json

    conf = zenoh_config_json("peer", connect=[f"tcp/127.0.0.1:{port}"],
                             listen=["tcp/127.0.0.1:0"])
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        selectors = (keys.tile_wildcard_key(FLEET, 0),
                     keys.robots_wildcard_key(FLEET, keys.KeyKind.REGISTER))
        if mode == "callback":
            subs = [session.declare_subscriber(s, lambda _sample: time.sleep(CALLBACK_STALL_S))
                    for s in selectors]
        else:
            subs = [session.declare_subscriber(s, zenoh.handlers.RingChannel(4096))
                    for s in selectors]
        print("ready", flush=True)
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            time.sleep(0.5)  # the samples wait in the rings, never taken
        del subs
    return 0


def _figures(values_s: list[float]) -> dict:
    a = np.asarray(values_s) * 1000.0
    return {"n": int(a.size), "p50_ms": round(float(np.percentile(a, 50)), 3),
            "p99_ms": round(float(np.percentile(a, 99)), 3),
            "max_ms": round(float(a.max()), 3)}


def run_mode(mode: str, seconds: float) -> dict:
    import zenoh

    from mrmap.deploy.distributed import free_port
    from mrmap.protocol import keys
    from mrmap.protocol.endpoints import zenoh_config_json

    port = free_port()
    conf = zenoh_config_json("peer", connect=[], listen=[f"tcp/127.0.0.1:{port}"])
    rng = np.random.default_rng(0)
    tile_payload = rng.bytes(TILE_BYTES)
    registration = rng.bytes(REGISTRATION_BYTES)
    child = None
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        tiles = [session.declare_publisher(keys.tile_key(FLEET, 0, k % 8, k // 8),
                                           congestion_control=zenoh.CongestionControl.DROP)
                 for k in range(TILES)]
        register = session.declare_publisher(
            keys.register_key(FLEET, "r0"), reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK)
        try:
            if mode != "none":
                child = subprocess.Popen(
                    [sys.executable, "-m", "bench.viewer_link", "--child", mode,
                     "--port", str(port)], stdout=subprocess.PIPE, text=True,
                    cwd=str(Path(__file__).resolve().parents[1]))
                if child.stdout.readline().strip() != "ready":
                    raise RuntimeError(f"the {mode} subscriber did not start")
                time.sleep(1.0)  # its subscriptions reach this session
                if mode == "stopped":
                    os.kill(child.pid, signal.SIGSTOP)
            bursts, puts = [], []
            end = time.monotonic() + seconds
            next_at = time.monotonic()
            for _ in range(int(seconds * BURST_HZ) + 1):  # bounded: one burst a period
                if time.monotonic() >= end:
                    break
                t0 = time.perf_counter()
                for pub in tiles:
                    pub.put(tile_payload)
                t1 = time.perf_counter()
                register.put(registration)
                t2 = time.perf_counter()
                bursts.append(t1 - t0)
                puts.append(t2 - t1)
                next_at += 1.0 / BURST_HZ
                time.sleep(max(0.0, next_at - time.monotonic()))
        finally:
            if child is not None:
                child.kill()
                child.wait(30)
                if child.stdout is not None:
                    child.stdout.close()
    return {"mode": mode, "tile_burst": _figures(bursts), "registration_put": _figures(puts)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=6.0, help="publishing time per mode")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--child", choices=MODES[1:], default=None, help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        return _child(args.child, args.port)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        print(f"bench.viewer_link: --modes {args.modes!r}: use a comma list of "
              f"{', '.join(MODES)}", file=sys.stderr)
        return 2
    load = [round(os.getloadavg()[0], 2)]
    rows = []
    for mode in modes:
        row = run_mode(mode, args.seconds)
        rows.append(row)
        print(f"[viewer link] {json.dumps(row)}", file=sys.stderr, flush=True)
    load.append(round(os.getloadavg()[0], 2))
    base = next((r for r in rows if r["mode"] == "none"), None)
    ratios = {}
    if base is not None:
        for r in rows:
            ratios[r["mode"]] = {
                kind: round(r[kind]["p99_ms"] / base[kind]["p99_ms"], 2)
                if base[kind]["p99_ms"] > 0 else None
                for kind in ("tile_burst", "registration_put")}
    print(json.dumps({"bench": "viewer_link", "seconds": args.seconds, "tiles": TILES,
                      "tile_bytes": TILE_BYTES, "burst_hz": BURST_HZ,
                      "load_1min_start_end": load, "p99_ratio_to_none": ratios,
                      "modes": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
