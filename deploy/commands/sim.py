"""`mrmap sim`: drive simulated robots; write ground truth, the odometry-only map (the
paper's Figure 1), TUM trajectories and a report (see sim2d.runner.run_sim)."""

from __future__ import annotations

import json
import sys


def add_arguments(p) -> None:
    p.add_argument("--world", default="office_maze",
                   help="bundled world name (office_maze, box), a .world file, or a ROS "
                        "map_server YAML (default: office_maze)")
    p.add_argument("--robots", type=int, default=3, help="number of robots (default 3)")
    p.add_argument("--duration", type=float, default=120.0, help="sim seconds (default 120)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/sim", help="output folder (default out/sim)")
    p.add_argument("--resolution", type=float, default=0.05,
                   help="cell size of the written maps [m] (default 0.05)")
    p.add_argument("--odometry-noise", choices=["std", "variance"], default="std",
                   help="read Eq. 12's b as the noise's standard deviation (the paper's "
                        "text, default) or as its variance (much larger drift)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--fast", dest="realtime", action="store_false", default=False,
                      help="run as fast as possible (default)")
    pace.add_argument("--realtime", dest="realtime", action="store_true",
                      help="pace the simulation to the wall clock")


def run(args) -> int:
    import dataclasses

    from mrmap.protocol.errors import MrmapError
    from mrmap.sim2d.clock import Pacing
    from mrmap.sim2d.config import NoiseForm, OdometryNoiseConfig, SimConfig
    from mrmap.sim2d.runner import run_sim

    if args.robots < 1 or args.duration <= 0:
        print("mrmap sim: --robots must be >= 1 and --duration > 0", file=sys.stderr)
        return 2
    noise = OdometryNoiseConfig(form=NoiseForm(args.odometry_noise))
    config = dataclasses.replace(SimConfig(), odometry=noise)
    try:
        result = run_sim(args.world, args.robots, args.duration, args.seed, args.out,
                         pacing=Pacing.REALTIME if args.realtime else Pacing.FAST,
                         config=config, resolution=args.resolution,
                         progress=lambda line: print(line, file=sys.stderr, flush=True))
    except MrmapError as exc:
        print(f"mrmap sim: {exc}", file=sys.stderr)
        return 1
    r = result.report
    print(json.dumps({"out": str(result.out_dir), "world": r["world"], "scans": r["scans"],
                      "real_time_factor": r["real_time_factor"],
                      "coverage_of_free_space": r["coverage_of_free_space"],
                      "final_odometry_error_m": {k: v.get("final_position_error_m")
                                                 for k, v in r["odometry"].items()}}))
    return 0
