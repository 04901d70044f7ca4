"""Record simulated scans + odometry + truth once, for benchmarks that need sensor data.

    python3 -m bench.record [--world office_maze] [--robots 3] [--duration 120] [--seed 0]

writes ``bench/data/<world>_<n>r_<duration>s_seed<seed>.npz``. Keys (flat, per robot id r):
``robot_ids`` (str array), ``angle_min``, ``angle_increment``, ``range_min``, ``range_max``
(scalars) [rad, m], ``world``, ``seed``, ``duration``, and ``<r>/stamps`` float64 [n] [s],
``<r>/ranges`` float32 [n, beams] [m] (no-hit = range_max), ``<r>/odom`` float64 [n, 3]
and ``<r>/truth`` float64 [n, 3] (x [m], y [m], theta [rad]).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

DATA_DIR = Path(__file__).resolve().parent / "data"
# bump when the simulator's output for the same arguments changes: stale caches re-record
RECORDING_VERSION = 2


def recording_path(world: str, n_robots: int, duration: float, seed: int) -> Path:
    stem = Path(str(world)).stem
    return DATA_DIR / f"{stem}_{n_robots}r_{duration:g}s_seed{seed}.npz"


def record_scans(world: str = "office_maze", n_robots: int = 3, duration: float = 120.0,
                 seed: int = 0, progress=None) -> dict:
    """Simulate and return the recording as a dict of arrays (see the module docstring)."""
    from mrmap.sim2d.simulation import Simulation
    from mrmap.sim2d.world import load_world

    w = load_world(world)
    sim = Simulation(w, w.default_robots(n_robots, seed), seed)
    per = {r: ([], [], [], []) for r in sim.robot_ids}
    scan = None
    next_report = 10.0
    for frame in sim.run(duration):
        stamps, ranges, odom, truth = per[frame.robot_id]
        stamps.append(frame.stamp)
        ranges.append(frame.scan.ranges)
        odom.append(frame.odom_pose)
        truth.append(frame.true_pose)
        scan = frame.scan
        if progress and frame.stamp >= next_report:
            progress(f"record: {frame.stamp:.0f} / {duration:g} s")
            next_report += 10.0
    lidar = sim.config.lidar
    out = {
        "robot_ids": np.array(sim.robot_ids),
        "angle_min": np.float64(scan.angle_min if scan else lidar.angle_min),
        "angle_increment": np.float64(scan.angle_increment if scan else lidar.angle_increment),
        "range_min": np.float64(lidar.range_min),
        "range_max": np.float64(lidar.range_max),
        "world": np.array(str(world)),
        "seed": np.int64(seed),
        "duration": np.float64(duration),
        "version": np.int64(RECORDING_VERSION),
    }
    for r, (stamps, ranges, odom, truth) in per.items():
        out[f"{r}/stamps"] = np.array(stamps, dtype=np.float64)
        out[f"{r}/ranges"] = (np.stack(ranges).astype(np.float32) if ranges
                              else np.zeros((0, lidar.beams), np.float32))
        out[f"{r}/odom"] = np.array(odom, dtype=np.float64).reshape(-1, 3)
        out[f"{r}/truth"] = np.array(truth, dtype=np.float64).reshape(-1, 3)
    return out


def save_recording(path: Path, rec: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")  # unique per writer
    np.savez_compressed(tmp, **rec)
    tmp.replace(path)  # atomic: concurrent readers never see half a file
    return path


def load_recording(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def load_or_record(world: str = "office_maze", n_robots: int = 3, duration: float = 120.0,
                   seed: int = 0, progress=None) -> dict:
    """The cached recording from bench/data/, recorded (and cached) first if missing."""
    path = recording_path(world, n_robots, duration, seed)
    if path.is_file():
        try:
            rec = load_recording(path)
            if int(rec.get("version", -1)) == RECORDING_VERSION:
                return rec
        except (OSError, ValueError):
            pass  # a damaged or stale cache file: record again
    rec = record_scans(world, n_robots, duration, seed, progress)
    save_recording(path, rec)
    return rec


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="office_maze")
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--duration", type=float, default=120.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    rec = record_scans(args.world, args.robots, args.duration, args.seed,
                       progress=lambda m: print(m, file=sys.stderr))
    path = save_recording(recording_path(args.world, args.robots, args.duration, args.seed), rec)
    ids = [str(r) for r in rec["robot_ids"]]
    print(json.dumps({"path": str(path), "robots": ids,
                      "scans": {r: int(len(rec[f"{r}/stamps"])) for r in ids},
                      "seconds": round(time.perf_counter() - t0, 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
