"""One timed serial replay, run by bench.replay_speed in a child process so that two versions
of the code (PYTHONPATH) can be timed side by side. Not a user entry point.

    python bench/replay_speed_child.py LOG --gate M,RAD [--max-scans N] --poses OUT.npy [--flat]

Prints one JSON line: the code's location, CPU seconds of the mapping loop (warm-up and log
reading excluded), scans, registrations; writes the estimated poses [n, 3] to OUT.npy.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("log", type=Path)
    ap.add_argument("--gate", required=True)
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--poses", type=Path, required=True)
    ap.add_argument("--flat", action="store_true",
                    help="the code's packages are top-level (before the mrmap.* rename)")
    args = ap.parse_args(argv)
    import importlib

    import numpy as np

    # a checkout from before the mrmap.* rename has top-level packages (deploy, mapping, ...)
    package = "deploy" if args.flat else "mrmap.deploy"
    replay = importlib.import_module(package + ".replay")
    ReplayOptions, initial_poses_for = replay.ReplayOptions, replay.initial_poses_for
    load_span, replay_config = replay.load_span, replay.replay_config
    run_serial_mapping = replay.run_serial_mapping

    distance, angle = (float(v) for v in args.gate.split(","))
    opts = ReplayOptions(log=args.log, serial=True, progress=False, max_scans=args.max_scans,
                         gate_distance=distance, gate_angle=angle, out=args.poses.parent)
    config = replay_config(opts)
    span = load_span(opts)
    initial, _ = initial_poses_for(span, opts, config)
    mapper, times = run_serial_mapping(span, initial, config, "hector", True, False)
    _stamps, poses = mapper.trajectory("r0")
    np.save(args.poses, poses)
    n = span.stop - span.first
    print(json.dumps({"code": str(Path(replay.__file__).resolve().parents[1]),
                      "mapping_cpu_s": times.mapping_cpu, "mapping_s": times.mapping,
                      "scans": n, "registered": mapper.counters["r0"].registered,
                      "process_cpu_s": time.process_time()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
