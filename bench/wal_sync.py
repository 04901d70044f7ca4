"""The center's per-batch WAL sync (what every ack waits for), appended + fsync against
prepared segments + fdatasync (center/wal_segments.py), side by side on one disk.

    python3 -m bench.wal_sync [--seconds 20] [--rate 40] [--dir DIR]

Two `CenterWal`s in DIR (default: a temporary folder under the system's), one appending
(prepared_bytes 0: today's fsync of an appended file) and one prepared; each batch (one
registration of a 360-beam scan) goes to both in alternating order, and each `sync()` is
timed [ms]; both rotate every --rotate-s seconds as the center's periodic save does. The
disk is shared with whatever else runs, as the center's is: the ratio is what the ack's wait
gains there. Prints one JSON line: p50 / p99 / max of each, the ratios prepared / appended
and whether the prepared p99 is the lower.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _percentiles(ms: list[float]) -> dict:
    v = sorted(ms)
    return {"p50": round(v[len(v) // 2], 3),
            "p99": round(v[min(len(v) - 1, int(0.99 * len(v)))], 3),
            "max": round(v[-1], 3), "n": len(v)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--rate", type=float, default=40.0, help="batches per second")
    p.add_argument("--rotate-s", type=float, default=10.0)
    p.add_argument("--dir", type=Path, default=None)
    args = p.parse_args(argv)
    if args.seconds <= 0 or args.rate <= 0:
        print("bench.wal_sync: --seconds and --rate must be > 0", file=sys.stderr)
        return 2
    if not __package__:  # run as a file: `bench` lives in the repository root
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from mrmap.center.wal import CenterWal
    from mrmap.protocol.messages import Registration, Scan

    root = Path(tempfile.mkdtemp(prefix="mrmap_wal_sync_", dir=args.dir))
    wals = {"appended": CenterWal(root / "appended", prepared_bytes=0),
            "prepared": CenterWal(root / "prepared")}
    for wal in wals.values():
        wal.recover()
    rng = np.random.default_rng(0)
    sync_ms: dict[str, list[float]] = {k: [] for k in wals}
    period, n = 1.0 / args.rate, int(args.seconds * args.rate)
    next_rotate = time.monotonic() + args.rotate_s
    try:
        for seq in range(n):
            ranges = rng.uniform(0.5, 8.0, 360).astype(np.float32)
            reg = Registration("r0", "boot", seq, float(seq), (0.01 * seq, 0.0, 0.0),
                               (0.0, 0.0, 0.0), Scan(0.0, -np.pi, 2 * np.pi / 360, 0.1, 30.0,
                                                     ranges), sent_at=time.time())
            order = list(wals) if seq % 2 == 0 else list(reversed(wals))
            for name in order:
                wal = wals[name]
                wal.append(reg)
                t0 = time.perf_counter()
                wal.sync()
                sync_ms[name].append(1e3 * (time.perf_counter() - t0))
            if time.monotonic() >= next_rotate:
                for wal in wals.values():
                    wal.rotate()
                next_rotate += args.rotate_s
            time.sleep(period)
    finally:
        for wal in wals.values():
            wal.close()
        shutil.rmtree(root, ignore_errors=True)
    a, b = _percentiles(sync_ms["appended"]), _percentiles(sync_ms["prepared"])
    print(json.dumps({"appended_ms": a, "prepared_ms": b,
                      "ratio_p50": round(b["p50"] / a["p50"], 3) if a["p50"] else None,
                      "ratio_p99": round(b["p99"] / a["p99"], 3) if a["p99"] else None,
                      "prepared_p99_lower": b["p99"] < a["p99"],
                      "load_avg_1min": os.getloadavg()[0]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
