"""What the center's observer tiles cost its process and a viewer's, one put a tile against
one batch a period: a publisher process (the center's side: a writer loop marking changed
finest tiles, center.observer_tiles.ObserverTiles or the per-tile form it replaced) and a
subscriber process (the viewer's side: a Zenoh ring channel drained every 0.03 s, payloads
taken, nothing decoded) over loopback, each measuring its own CPU (every thread: Python and
Zenoh's) over the same window. Modes alternate, `--pairs` times each.

    python3 -m bench.observer_puts [--pairs 3] [--duration 20] [--tiles 90]
                                   [--versions-per-s 870] [--modes per-tile,batched]

The load is the 12-robot fleet's (docs/results.md, session 12): ~90 finest tiles busy, ~870
level-0 versions a second from a writer iterating 50 times a second, real encoded tiles
(~3.5 KB). per-tile: each tile's newest version at most every 0.2 s on its own key
(`view/tile/0/<tx>/<ty>`, a TileCoalescer of burst 1, one publisher per key: main before
this change); batched: every tile changed in a 0.2 s period in one TileBatch on
`view/tiles/0` (ObserverTiles as the center runs it).

Each pair also runs `none` (the same writer loop and drain loop, no observer subscribed:
ObserverTiles sends nothing), and a mode's cost is its CPU minus none's in the same pair.
Target: the batched publisher's cost at most 0.5x the per-tile one's (the median of the
pairs' ratios; `--modes per-tile,per-tile` is the check that equal modes miss it). Prints
each run on stderr and one JSON line last. Measures only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/observer_puts.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PER_TILE, BATCHED, NONE = "per-tile", "batched", "none"
MODES = (PER_TILE, BATCHED)
PUBLISHER_CPU_TARGET = 0.5  # batched / per-tile, the publisher's CPU
WRITER_PERIOD_S = 0.02  # the center's writer: ~50 batches a second at 12 robots
DRAIN_PERIOD_S = 0.03  # the viewer's drain loop (deploy.viewer.process)
START_MARGIN_S = 3.0  # [s] both processes up and matched before the window opens


def _payloads(tiles: int, seed: int) -> dict[tuple[int, int, int], bytes]:
    """Realistic finest tiles' bytes (encode_tile of a partly mapped tile: free cells, a
    wall, unknown around), one per tile id."""
    from mrmap.protocol.codec import encode_tile

    rng = np.random.default_rng(seed)
    out = {}
    for k in range(tiles):
        data = np.zeros((64, 64), np.float32)
        r0, c0 = rng.integers(0, 32, 2)
        data[r0:r0 + 30, c0:c0 + 30] = rng.uniform(-4.0, -0.5, (30, 30)).astype(np.float32)
        data[r0 + 15, c0:c0 + 30] = 3.5
        out[(0, k % 10, k // 10)] = encode_tile(0, k % 10, k // 10, 1, data, 1)
    return out


def _publisher(port: int, mode: str, start_at: float, duration_s: float, tiles: int,
               versions_per_s: float, seed: int) -> dict:
    import zenoh

    from mrmap.center.coalesce import TileCoalescer
    from mrmap.center.observer_tiles import OBSERVER_TILE_INTERVAL_S, zenoh_observer_tiles
    from mrmap.protocol import keys
    from mrmap.protocol.endpoints import zenoh_config_json

    payloads = _payloads(tiles, seed)
    ids = list(payloads)
    rng = np.random.default_rng(seed + 1)
    per_iteration = versions_per_s * WRITER_PERIOD_S
    puts = 0
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json(
            "peer", connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"]))) as session:
        if mode in (BATCHED, NONE):  # none: no subscriber matches, nothing goes out
            observer = zenoh_observer_tiles(session, "default", payloads.get)
            matched = observer.observed
        else:  # one publisher per tile key, as center.observer_tiles had before
            coalescer = TileCoalescer(OBSERVER_TILE_INTERVAL_S, burst=1)
            prefix = keys.fleet_prefix("default") + "/view/tile/0"
            publishers = {t: session.declare_publisher(
                f"{prefix}/{t[1]}/{t[2]}", congestion_control=zenoh.CongestionControl.DROP)
                for t in ids}
            watch = session.declare_publisher(f"{prefix}/*/*")
            matched = lambda: watch.matching_status.matching  # noqa: E731
        while mode != NONE and not matched() and time.time() < start_at:
            time.sleep(0.05)
        time.sleep(max(0.0, start_at - time.time()))
        cpu0, t0 = time.process_time(), time.monotonic()
        end = t0 + duration_s
        next_at = t0
        while (now := time.monotonic()) < end:
            changed = [ids[i] for i in rng.integers(0, len(ids), rng.poisson(per_iteration))]
            if mode in (BATCHED, NONE):
                observer.after_agents(changed, now)
                puts = observer.batches
            else:
                coalescer.mark(changed)
                for tile in coalescer.take_due(now):
                    publishers[tile].put(payloads[tile])
                    puts += 1
            next_at += WRITER_PERIOD_S
            time.sleep(max(0.0, next_at - time.monotonic()))
        cpu = time.process_time() - cpu0
        wall = time.monotonic() - t0
        tiles_put = observer.published if mode in (BATCHED, NONE) else puts
    return {"cpu_percent": round(100.0 * cpu / wall, 2), "puts": puts,
            "tiles_put": tiles_put, "wall_s": round(wall, 2)}


def _subscriber(port: int, mode: str, start_at: float, duration_s: float) -> dict:
    import zenoh

    from mrmap.protocol import keys
    from mrmap.protocol.endpoints import zenoh_config_json

    key = {BATCHED: keys.view_tiles_key("default", 0),
           NONE: keys.fleet_prefix("default") + "/view/nothing"}.get(
        mode, keys.fleet_prefix("default") + "/view/tile/0/*/*")
    samples = taken_bytes = 0
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json(
            "peer", listen=[f"tcp/127.0.0.1:{port}"]))) as session:
        sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(4096))
        time.sleep(max(0.0, start_at - time.time()))
        cpu0, t0 = time.process_time(), time.monotonic()
        end = t0 + duration_s
        while time.monotonic() < end:
            while (sample := sub.try_recv()) is not None:
                samples += 1
                taken_bytes += len(sample.payload.to_bytes())
            time.sleep(DRAIN_PERIOD_S)
        cpu = time.process_time() - cpu0
        wall = time.monotonic() - t0
        sub.undeclare()
    return {"cpu_percent": round(100.0 * cpu / wall, 2), "samples": samples,
            "bytes": taken_bytes}


def run_once(mode: str, duration_s: float, tiles: int, versions_per_s: float,
             seed: int) -> dict:
    """One run of `mode`: the two processes over one window; their figures."""
    from mrmap.deploy.distributed import free_port

    port = free_port()
    start_at = time.time() + START_MARGIN_S
    common = [mode, str(start_at), str(duration_s)]
    me = [sys.executable, "-m", "bench.observer_puts", "--child"]
    cwd = str(Path(__file__).resolve().parents[1])
    sub = subprocess.Popen([*me, "sub", str(port), *common], stdout=subprocess.PIPE,
                           text=True, cwd=cwd)
    time.sleep(0.5)  # listening before the publisher connects
    pub = subprocess.Popen([*me, "pub", str(port), *common, str(tiles), str(versions_per_s),
                            str(seed)], stdout=subprocess.PIPE, text=True, cwd=cwd)
    limit = START_MARGIN_S + duration_s + 60
    try:
        pub_out, _ = pub.communicate(timeout=limit)
        sub_out, _ = sub.communicate(timeout=limit)
    finally:
        for proc in (pub, sub):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    if pub.returncode or sub.returncode:
        raise RuntimeError(f"{mode}: publisher exit {pub.returncode}, subscriber exit "
                           f"{sub.returncode}")
    return {"mode": mode, "publisher": json.loads(pub_out.strip().splitlines()[-1]),
            "subscriber": json.loads(sub_out.strip().splitlines()[-1])}


def summary(rows: list[dict], modes: list[str]) -> dict:
    """Per mode the median CPU of each side and its cost (CPU minus the same pair's none
    run); the median over pairs of the last mode's cost to the first's."""
    out: dict = {}
    pairs = [rows[k:k + 3] for k in range(0, len(rows), 3)]

    def cost(pair, mode, side, k):
        base = next(r for r in pair if r["mode"] == NONE)[side]["cpu_percent"]
        return [r for r in pair if r["mode"] == mode][k][side]["cpu_percent"] - base

    for mode in dict.fromkeys([*modes, NONE]):
        mine = [r for r in rows if r["mode"] == mode]
        out[mode] = {side: float(np.median([r[side]["cpu_percent"] for r in mine]))
                     for side in ("publisher", "subscriber")}
        out[mode]["puts_per_s"] = float(np.median([r["publisher"]["puts"]
                                                   / r["publisher"]["wall_s"] for r in mine]))
    first, last = modes[0], modes[-1]
    k_last = 1 if first == last else 0  # equal modes: the pair's second run of it
    ratio = {}
    for side in ("publisher", "subscriber"):
        ratios = [cost(p, last, side, k_last) / cost(p, first, side, 0) for p in pairs
                  if cost(p, first, side, 0) > 0]
        out[f"{first}_cost_{side}"] = [round(cost(p, first, side, 0), 2) for p in pairs]
        out[f"{last}_cost_{side}" + ("_again" if first == last else "")] = [
            round(cost(p, last, side, k_last), 2) for p in pairs]
        ratio[side] = round(float(np.median(ratios)), 3) if ratios else None
    return {"by_mode": out, "cost_ratio_last_to_first": ratio}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:  # one side of a run (run_once)
        role, port, mode, start_at, duration = argv[1:6]
        if role == "pub":
            tiles, versions, seed = argv[6:9]
            result = _publisher(int(port), mode, float(start_at), float(duration), int(tiles),
                                float(versions), int(seed))
        else:
            result = _subscriber(int(port), mode, float(start_at), float(duration))
        print(json.dumps(result), flush=True)
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    p.add_argument("--tiles", type=int, default=90, help="busy finest tiles")
    p.add_argument("--versions-per-s", type=float, default=870.0,
                   help="level-0 tile versions the writer publishes to the agents a second")
    p.add_argument("--modes", default=f"{PER_TILE},{BATCHED}",
                   help="two of per-tile, batched: the ratio is the second's to the first's")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",")]
    if len(modes) != 2 or any(m not in MODES for m in modes) or args.pairs < 1:
        print(f"bench.observer_puts: --modes takes two of {', '.join(MODES)}; --pairs >= 1",
              file=sys.stderr)
        return 2
    rows = []
    for k in range(args.pairs):
        order = [NONE, *modes] if k % 2 == 0 else [*modes[::-1], NONE]  # alternated
        for mode in order:
            row = run_once(mode, args.duration, args.tiles, args.versions_per_s, args.seed)
            rows.append(row)
            print(f"[observer puts] {json.dumps(row)}", file=sys.stderr, flush=True)
    result = {"bench": "observer_puts", "pairs": args.pairs, "duration_s": args.duration,
              "tiles": args.tiles, "versions_per_s": args.versions_per_s, "modes": modes,
              **summary(rows, modes), "publisher_cpu_target": PUBLISHER_CPU_TARGET,
              "runs": rows}
    ratio = result["cost_ratio_last_to_first"]["publisher"]
    result["meets"] = ratio is not None and ratio <= PUBLISHER_CPU_TARGET
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
