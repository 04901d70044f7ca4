"""What a burst of tile publications costs the center's writer thread, by the tiles' size: the
writer's CPU [ms] for one burst of N declared tile publishers' puts to K subscriber processes
(real Zenoh sessions on loopback, multicast off), as protocol 1 sent them ("raw": Tile
version 1, 16 KB of float32) against the same tiles as the codec sends them now ("codec":
Tile version 2, its data one LZ4 block, compressed inside encode) and zlib level 1 (bare
compressed bytes, for comparison) and the center writer's two ways of encoding a tile of its
map (``writer_copy``: copied out of the pool, then encode(Tile); ``writer_view``: encode_tile
from the pool's view, the same bytes), their encoding CPU counted, bursts repeated on the same
links, side by side in one run:

    python3 -m bench.tile_bursts [--tiles 70] [--subscribers 3] [--bursts 6] [--gap 0.3]

Why: a fleet's first registrations publish ~50-100 new tiles at once, and that batch is a
run's slowest registration (docs/results.md, 2026-12-21). The tiles are a typical final map's
(the stand-in: 3/5 of a tile known, mostly free, a wall across). Reports per
variant the bursts' writer CPU (each, p50, max), the bytes per tile and the ratios compressed /
raw of the burst CPU's p50 and max (target: <= 1, compressing pays for itself on the writer's
thread); one JSON line last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np

if not __package__:  # run as a file: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.stdin_children import close_and_wait  # noqa: E402

FLEET = "bursts"
VARIANTS = 5  # key spaces (levels) the subscribers subscribe to, one per variant


def _stand_in_tile(seed: int) -> np.ndarray:
    """64 x 64 float32 log-odds as a mapped room looks: the cells of 3/5 of the columns
    known, free ones a clamped sum of -0.405 growing with how often a beam crossed them
    (smooth across the tile), an occupied wall row, the rest unknown (0)."""
    rng = np.random.default_rng(seed)
    data = np.zeros((64, 64), np.float32)
    cols = 38 + int(rng.integers(-4, 5))
    hits = 4 + np.add.outer(np.arange(64) // 8, np.arange(cols) // 6)
    data[:, :cols] = np.maximum(-10.0, -0.405 * hits)
    data[int(rng.integers(0, 64)), :cols] = 2.197 * 3
    return data


def _subscriber(port: int, tiles: int, variants: int) -> int:
    """One subscriber process: every tile of every variant's key space (level = variant),
    until its stdin closes (the parent is done, or gone)."""
    import zenoh

    from mrmap.protocol import keys
    from mrmap.protocol.endpoints import zenoh_config_json

    conf = zenoh_config_json("peer", connect=[f"tcp/127.0.0.1:{port}"],
                             listen=["tcp/127.0.0.1:0"])
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        subs = [session.declare_subscriber(keys.tile_key(FLEET, lv, k, 0),
                                           zenoh.handlers.RingChannel(1))
                for lv in range(variants) for k in range(tiles)]
        print("ready", flush=True)
        sys.stdin.read()
        for sub in subs:
            sub.undeclare()
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tiles", type=int, default=70, help="tiles per burst")
    p.add_argument("--subscribers", type=int, default=3, help="subscriber processes")
    p.add_argument("--bursts", type=int, default=6, help="bursts per variant")
    p.add_argument("--gap", type=float, default=0.3, help="seconds between bursts")
    p.add_argument("--subscriber", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.subscriber is not None:
        return _subscriber(args.subscriber, args.tiles, VARIANTS)

    import zenoh

    from mrmap.deploy.distributed import free_port
    from mrmap.protocol import keys
    from mrmap.protocol.codec import encode, encode_tile
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.messages import Tile

    tiles = list(range(args.tiles))
    datas = [_stand_in_tile(k) for k in tiles]
    pool = np.stack(datas)  # the tiles as the map holds them: one pool array
    variants = {  # name -> (its key space's level, the payload of tile k)
        "raw": (0, lambda k: encode(Tile(0, k, 0, 1, datas[k], 1), compress_tiles=False)),
        "zlib1": (1, lambda k: zlib.compress(datas[k].tobytes(), 1)),
        "codec": (2, lambda k: encode(Tile(0, k, 0, 1, datas[k], 1))),
        # the center writer's way before / after 2026-12-21 (lat): a copy out of the map's
        # pool + encode(Tile), against encode_tile straight from the pool's view (same bytes)
        "writer_copy": (3, lambda k: encode(Tile(0, k, 0, 1, pool[k].copy(), 1))),
        "writer_view": (4, lambda k: encode_tile(0, k, 0, 1, pool[k], 1)),
    }
    assert len(variants) == VARIANTS
    port = free_port()
    conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    procs = []
    figures: dict[str, dict] = {}
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        try:
            for _ in range(args.subscribers):
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "bench.tile_bursts", "--subscriber", str(port),
                     "--tiles", str(args.tiles)], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, text=True))
            for proc in procs:
                proc.stdout.readline()  # "ready": its subscriptions are declared
            time.sleep(2.0)  # their declarations reach this session
            # one key space per variant, so each variant's first bursts are its own
            pubs = {name: [session.declare_publisher(
                keys.tile_key(FLEET, lv, k, 0), congestion_control=zenoh.CongestionControl.DROP)
                for k in tiles] for name, (lv, _) in variants.items()}
            bursts: dict[str, list[float]] = {name: [] for name in variants}
            sizes: dict[str, int] = {}
            for _ in range(args.bursts):  # the variants alternate, burst by burst
                for name, (_, make) in variants.items():
                    cpu0 = time.thread_time()
                    size = 0
                    for k in tiles:
                        payload = make(k)
                        size += len(payload)
                        pubs[name][k].put(payload)
                    bursts[name].append(round(1e3 * (time.thread_time() - cpu0), 3))
                    sizes[name] = size // len(tiles)
                    time.sleep(args.gap)
        finally:
            close_and_wait(procs, 10)
    for name, values in bursts.items():
        figures[name] = {"burst_cpu_ms": values, "p50": float(np.median(values)),
                         "max": max(values), "bytes_per_tile": sizes[name]}
    ratios = {name: {"p50": round(f["p50"] / figures["raw"]["p50"], 3),
                     "max": round(f["max"] / figures["raw"]["max"], 3)}
              for name, f in figures.items() if name != "raw"}
    print(json.dumps({"bench": "tile_bursts", "tiles": args.tiles,
                      "subscribers": args.subscribers, "variants": figures,
                      "subscriber_pids": [proc.pid for proc in procs],
                      "ratio_to_raw": ratios, "target_ratio": 1.0,
                      "meets": {n: r["p50"] <= 1.0 and r["max"] <= 1.0
                                for n, r in ratios.items()},
                      "load_avg_1min": os.getloadavg()[0]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
