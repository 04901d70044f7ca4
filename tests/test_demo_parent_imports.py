"""The distributed demo's own process gets as far as its children's command lines without
importing numba (or scipy): each child imports it itself, and before this the demo spent
~5 s in imports before starting any child."""

import json
import os
import subprocess
import sys

# what run_distributed_demo and run_fleet do before the first child starts
PARENT_UP_TO_THE_CHILDREN = r"""
import json, sys
from pathlib import Path
from mrmap.deploy.cli import build_parser
out = Path(sys.argv[1])
args = build_parser("demo").parse_args(["demo", "--out", str(out)])
from mrmap.deploy import distributed, fleet, kernels
from mrmap.deploy.demo_config import mapping_config
from mrmap.deploy.demo_options import options_from_args
from mrmap.deploy.unknown_start import agent_flags, center_roster
from mrmap.deploy.viewer.child import view_request_from_args
from mrmap.sim2d.world import load_world
opts = options_from_args(args)
config = mapping_config(opts)
view_request_from_args(args, preset="simulation", mapping_config=config.to_dict())
world = load_world(opts.world)
robots = world.default_robots(opts.robots, seed=opts.seed)
toml = fleet.write_center_toml(out, center_roster({r.robot_id: r.start_pose for r in robots},
                                                 opts.unknown_start), config,
                               fast=opts.fast, save_period_s=10.0)
flags = [agent_flags(r.robot_id, opts.unknown_start) for r in robots]
kernels.kernels_cached(opts, config)
argvs = [distributed.center_argv(toml, 7447),
         *(distributed.agent_argv(opts, r.robot_id, 7447, out) for r in robots)]
conf = distributed.member_conf(7447)
print(json.dumps({"loaded": sorted(m for m in ("numba", "scipy", "llvmlite", "pymunk")
                                   if m in sys.modules), "children": len(argvs)}))
"""


def test_the_demo_starts_its_children_without_numba(tmp_path):
    done = subprocess.run([sys.executable, "-c", PARENT_UP_TO_THE_CHILDREN,
                           str(tmp_path / "out")], capture_output=True, text=True,
                          timeout=120,
                          env={**os.environ, "MRMAP_CACHE_DIR": str(tmp_path / "cache")})
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got == {"loaded": [], "children": 4}
    assert (tmp_path / "out" / "center.toml").exists()
