"""CPU per frame of an agent's in-process simulated robot (robot_agent.sources.SimSource:
physics ticks, the route follower's reaction, the lidar's cast, noise and clipping), the
current code against another checkout (--baseline DIR, e.g. `git archive <rev> | tar -x -C
/tmp/base`) side by side: each run a fresh process, the variants alternating, and whether
both produced the same frames (a hash of every scan's ranges, odometry and true pose).

    python3 -m bench.sim_body [--baseline DIR] [--robots 12] [--robot r3] [--frames 1200]
                              [--repeats 3]

The robot is one of the world's default fleet of --robots, simulating its own body only
(as bench.scaling's agents do), not paced. Figures: CPU [us] per frame of the thread
(time.thread_time), median over the repeats; with --baseline, current / baseline. Last
line: one JSON object; `meets_target`: the current code is cheaper than the baseline and
its frames are the same bit for bit (without --baseline: null). Measures only.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.checkouts import code_variants

WARM_FRAMES = 80  # frames before the measurement: kernels loaded, caches warm

CHILD_CODE = """
import hashlib, json, sys, time
import numpy as np
from mrmap.robot_agent.sources import SimSource
robots, robot, frames, warm = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
source = SimSource("office_maze", robot, robots, 0, 0.0, True)
for _ in range(warm):
    source.next_frame()
digest = hashlib.sha256()
cpu = 0.0
for _ in range(frames):
    t0 = time.thread_time()
    f = source.next_frame()
    cpu += time.thread_time() - t0
    digest.update(f.scan.ranges.tobytes())
    digest.update(np.array(f.odom_pose + f.true_pose, dtype=np.float64).tobytes())
print(json.dumps({"cpu_us_per_frame": 1e6 * cpu / frames, "frames_sha256": digest.hexdigest()}))
"""


def one_run(code: Path, import_dir: Path | None, robots: int, robot: str, frames: int) -> dict:
    """One fresh process of the checkout `code` (import_dir: a folder whose `mrmap` is that
    checkout; None: this one, as installed): its CPU per frame and frame hash."""
    env = dict(os.environ)
    if import_dir is not None:
        env["PYTHONPATH"] = str(import_dir)
    else:
        env.pop("PYTHONPATH", None)
    out = subprocess.run([sys.executable, "-c", CHILD_CODE, str(robots), robot, str(frames),
                          str(WARM_FRAMES)], cwd=code, env=env, capture_output=True,
                         text=True, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", type=Path, default=None, metavar="DIR")
    p.add_argument("--robots", type=int, default=12)
    p.add_argument("--robot", default="r3")
    p.add_argument("--frames", type=int, default=1200)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    if args.robots < 1 or args.frames < 1 or args.repeats < 1:
        print("bench.sim_body: --robots, --frames and --repeats must be positive",
              file=sys.stderr)
        return 2
    if args.baseline is not None and not (args.baseline / "sim2d").is_dir():
        print(f"bench.sim_body: {args.baseline} is not an mrmap checkout (no sim2d/); give "
              "the folder of `git archive <rev> | tar -x -C DIR`", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="mrmap_sim_body_") as work:
        variants = code_variants(Path(work), args.baseline)
        runs: dict[str, list[dict]] = {name: [] for name in variants}
        for _ in range(args.repeats):  # alternating: the machine's load hits both alike
            for name, (code, import_dir) in variants.items():
                runs[name].append(one_run(code, import_dir, args.robots, args.robot,
                                          args.frames))
    out: dict = {"robots": args.robots, "robot": args.robot, "frames": args.frames,
                 "repeats": args.repeats}
    for name, rs in runs.items():
        cpu = [r["cpu_us_per_frame"] for r in rs]
        out[name] = {"cpu_us_per_frame": round(statistics.median(cpu), 1),
                     "cpu_us_per_frame_runs": [round(c, 1) for c in cpu],
                     "frames_sha256": rs[0]["frames_sha256"],
                     "deterministic": len({r["frames_sha256"] for r in rs}) == 1}
        print(f"{name:9s} {out[name]['cpu_us_per_frame']:8.1f} us CPU per frame (runs "
              f"{out[name]['cpu_us_per_frame_runs']})", file=sys.stderr)
    out["meets_target"] = None
    if "baseline" in runs:
        cur, base = out["current"], out["baseline"]
        out["current_over_baseline"] = round(cur["cpu_us_per_frame"] /
                                             base["cpu_us_per_frame"], 3)
        out["same_frames"] = cur["frames_sha256"] == base["frames_sha256"]
        out["meets_target"] = out["current_over_baseline"] < 1.0 and out["same_frames"]
        print(f"current / baseline {out['current_over_baseline']}, same frames "
              f"{out['same_frames']}", file=sys.stderr)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
