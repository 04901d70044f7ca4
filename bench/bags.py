"""ROS bags against their CARMEN logs, side by side in one run: each log is written as a ROS 1
.bag, a ROS 2 sqlite3 bag and a ROS 2 mcap bag (rosbags' writers, the laser mounted off the
base via /tf_static), then the CARMEN log and every bag are replayed serially with the same
options (`mrmap replay --serial`, with the log's relations).

    python3 -m bench.bags [--logs intel,aces] [--max-scans N] [--out out/bench_bags]

Per log and kind: scans per CPU second of pipeline time (and its ratio to the CARMEN replay
of the same run: the target is >= 1, i.e. no slower), the seconds to read the log, the
largest pose difference from the CARMEN trajectory and the Kümmerle translational error
(the target: the same as CARMEN's). The last line is one JSON object with every figure and
`ok` (all bags within POSE_TOLERANCE_M of the CARMEN trajectory and at least SPEED_FLOOR of
its speed: the pipeline is the same, so slower means noise or a real regression). The poses
are not bit-identical: yaw goes through a quaternion and stamps through sec + nanosec, and
13,631 scans of intel amplify those 1e-16 differences to ~6e-5 m.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/bags.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.logs import DATASETS, LOGS  # noqa: E402

KINDS = ("ros1", "sqlite3", "mcap")
MOUNT = (0.1, 0.0, 0.0)  # [m, m, rad] a laser 10 cm ahead of the base
SPEED_FLOOR = 0.9  # a bag replay below this share of the CARMEN one's speed fails
POSE_TOLERANCE_M = 1e-3  # [m] largest pose difference from the CARMEN trajectory


def _replay(log: Path, relations: Path, out: Path, max_scans):
    from mrmap.deploy.replay import ReplayOptions, run_replay
    from mrmap.protocol.tum import read_tum

    t0 = time.process_time()
    report = run_replay(ReplayOptions(log=log, relations=relations, serial=True, out=out,
                                      max_scans=max_scans, progress=False))
    total_cpu = time.process_time() - t0
    return report, read_tum(out / "robot_r0.tum")[1], total_cpu


def run_log(name: str, out: Path, max_scans) -> list[dict]:
    from mrmap.protocol.log_files import read_log
    from mrmap.protocol.rosbag_write import write_bag

    log_path, rel, _published = LOGS[name]
    carmen = DATASETS / log_path
    relations = DATASETS / rel
    log = read_log(carmen)
    rows = []
    t0 = time.process_time()
    read_log(carmen, max_range=30.0)
    carmen_read = time.process_time() - t0
    base, base_poses, _ = _replay(carmen, relations, out / name / "carmen", max_scans)
    rows.append({"log": name, "kind": "carmen", "scans": base["scans_replayed"],
                 "scans_per_cpu_s": base["scans_per_cpu_s"], "speed_ratio": 1.0,
                 "read_cpu_s": carmen_read, "max_pose_diff_m": 0.0,
                 "trans_mean_m": base["kummerle"]["trans_mean_m"]})
    for kind in KINDS:
        bag = out / name / (f"{name}.bag" if kind == "ros1" else f"{name}_{kind}")
        if bag.is_dir():
            shutil.rmtree(bag)
        elif bag.exists():
            bag.unlink()
        write_bag(bag, log, kind, mount=MOUNT)
        t0 = time.process_time()
        read_log(bag, max_range=30.0)
        read_s = time.process_time() - t0
        report, poses, _ = _replay(bag, relations, out / name / kind, max_scans)
        rows.append({"log": name, "kind": kind, "scans": report["scans_replayed"],
                     "scans_per_cpu_s": report["scans_per_cpu_s"],
                     "speed_ratio": report["scans_per_cpu_s"] / base["scans_per_cpu_s"],
                     "read_cpu_s": read_s,
                     "max_pose_diff_m": float(np.abs(poses[:, :2] - base_poses[:, :2]).max()),
                     "trans_mean_m": report["kummerle"]["trans_mean_m"]})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--logs", default="intel", help="comma-separated (intel,aces,mit-csail)")
    parser.add_argument("--max-scans", type=int, default=None)
    parser.add_argument("--out", type=Path, default=Path("out/bench_bags"))
    args = parser.parse_args(argv)
    rows = []
    for name in args.logs.split(","):
        rows += run_log(name.strip(), args.out, args.max_scans)
    print(f"{'log':10s} {'kind':8s} {'scans':>6s} {'scans/cpu s':>12s} {'ratio':>6s} "
          f"{'read s':>7s} {'max diff m':>11s} {'trans m':>8s}")
    for r in rows:
        print(f"{r['log']:10s} {r['kind']:8s} {r['scans']:6d} {r['scans_per_cpu_s']:12.0f} "
              f"{r['speed_ratio']:6.2f} {r['read_cpu_s']:7.2f} {r['max_pose_diff_m']:11.2e} "
              f"{r['trans_mean_m']:8.3f}")
    bags = [r for r in rows if r["kind"] != "carmen"]
    ok = all(r["max_pose_diff_m"] < POSE_TOLERANCE_M and r["speed_ratio"] >= SPEED_FLOOR
             for r in bags)
    print(json.dumps({"bench": "bags", "rows": rows, "ok": ok}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
