"""`--unknown-start` of `mrmap demo --serial` and `mrmap replay --serial --split K`: which
robots start without a known pose, the mapper that keeps them in their own frames until the
global search places them (mapping.joining), and what the report says about them."""

from __future__ import annotations

import argparse
import re
from typing import TYPE_CHECKING

from mrmap.mapping.config import MappingConfig

from .user_errors import UsageError

if TYPE_CHECKING:  # the mapper's modules import numba and gtsam: the demo's own process
    # imports this module before it starts its children, on their critical path
    from mrmap.mapping.grid import TileStore
    from mrmap.mapping.loop_closure import LoopClosureConfig

_ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]+$")


def no_search() -> LoopClosureConfig:
    """With loop closure off: no closure searches; the graph still ties a placed robot in."""
    from mrmap.mapping.loop_closure import LoopClosureConfig

    return LoopClosureConfig(search_every=10 ** 9, final_search_every=0)


def robot_list(text: str) -> tuple[str, ...]:
    """argparse type of `--unknown-start r1,r2`: a comma-separated list of robot ids."""
    ids = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in ids if not _ROBOT_ID.match(t)]
    if not ids or bad:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of robot "
                                         "ids, e.g. r1,r2")
    return ids


def check_unknown(robot_ids, unknown) -> tuple[str, ...]:
    """The unknown-start robots, checked: each is a robot of the run, and not all of them
    (the first known robot's start is the shared map's frame)."""
    robot_ids = list(robot_ids)
    unknown = tuple(unknown)
    missing = [rid for rid in unknown if rid not in robot_ids]
    if missing:
        raise UsageError(f"--unknown-start: no robot {', '.join(missing)} in this run "
                         f"(robots: {', '.join(robot_ids)})")
    if len(set(unknown)) >= len(robot_ids):
        raise UsageError("--unknown-start: at least one robot needs a known start (the shared "
                         "map's frame); leave one out, e.g. r0")
    return unknown


def joining_mapper(store: TileStore, initial_poses: dict, unknown, matcher, use_odometry: bool,
                   config: MappingConfig, loops: LoopClosureConfig | None):
    """The serial mapper of a run with unknown-start robots: initial_poses of the known
    ones; loops: the loop closer's config (None: no closure searches, no_search(); the graph
    still ties a placed robot in)."""
    from mrmap.mapping.joining import JoiningMapper
    from mrmap.mapping.matching import MatcherKind

    known = {rid: p for rid, p in initial_poses.items() if rid not in unknown}
    return JoiningMapper(store, known, list(unknown), MatcherKind(matcher), use_odometry,
                         config, loops or no_search())


def summary_lines(joining: dict) -> list[str]:
    """One line per unknown-start robot: joined after how long, or why not."""
    lines = []
    for rid, j in sorted(joining.items()):
        if j.get("start") != "unknown":
            continue
        via = f", found in {j['found_in_map_of']}'s map" if j.get("found_in_map_of") else ""
        if j["joined"]:
            lines.append(f"  {rid}: unknown start, joined after {j['joined_after_s']:.1f} s "
                         f"({j['attempts']} searches{via})")
        else:
            lines.append(f"  {rid}: unknown start, NOT joined ({j['why']}; "
                         f"{j['attempts']} searches)")
    return lines


# -- distributed: the center places them (center/joining.py) ------------------------------
JOINING_NAME = "joining.json"  # center.joining.SUMMARY_NAME (no import: deploy reads files)


def center_roster(initial_poses: dict, unknown) -> dict:
    """The center TOML's roster: an unknown-start robot without an initial pose (None)."""
    return {rid: (None if rid in unknown else pose) for rid, pose in initial_poses.items()}


def agent_flags(robot_id: str, unknown) -> tuple[str, ...]:
    """`mrmap agent` arguments of a robot: --unknown-start for an unknown-start one."""
    return ("--unknown-start",) if robot_id in unknown else ()


def unknown_start_argv(argv: list[str], robot_id: str, unknown) -> list[str]:
    """An agent's command line for an unknown-start robot: --unknown-start instead of its
    --initial-pose=... (the two contradict each other); any other robot's as it is."""
    if robot_id not in unknown:
        return argv
    return [a for a in argv if not a.startswith("--initial-pose=")] + ["--unknown-start"]


def distributed_joining(center_dir, robot_ids, truths: dict | None = None) -> dict:
    """report.json `joining` of a distributed run: per robot joined / joined_after_s (from
    the center's joining.json) and, with ground truth (per robot (stamps, poses)), how far
    its placement is from the truth: the own frame's origin is the robot's true first pose,
    so the placement transform should be that pose (placement_error_m / _deg)."""
    import json
    import math
    from pathlib import Path

    from mrmap.protocol import se2

    path = Path(center_dir) / JOINING_NAME
    placed = json.loads(path.read_text())["robots"] if path.exists() else {}
    out = {}
    for rid in sorted(robot_ids):
        j = placed.get(rid)
        if j is None:
            out[rid] = {"start": "known", "joined": True, "joined_after_s": 0.0}
            continue
        j = dict(j)
        if j["joined"] and truths and rid in truths and len(truths[rid][1]):
            d = se2.between(tuple(float(v) for v in truths[rid][1][0]),
                            tuple(j["transform"]))
            j["placement_error_m"] = math.hypot(d[0], d[1])
            j["placement_error_deg"] = math.degrees(abs(se2.wrap(d[2])))
        if not j["joined"]:
            j["frame"] = "own (its trajectory is in its own frame)"
        out[rid] = j
    return out


def placed_trajectories(trajectories: dict, summaries: dict, joining: dict) -> dict:
    """Without the center's pose graph: a joined robot's live poses from before its
    placement (its own frame) moved into the shared frame by its placement transform."""
    import numpy as np

    from mrmap.protocol import se2

    out = dict(trajectories)
    for rid, (stamps, poses) in trajectories.items():
        j = joining.get(rid, {})
        placed_at = next((int(i) for i, frame in summaries.get(rid, {}).get("corrections", [])
                          if int(frame) >= 1), None)
        if not j.get("joined") or j.get("start") != "unknown" or placed_at is None:
            continue
        moved = np.asarray(poses, dtype=np.float64).copy()
        if placed_at:
            moved[:placed_at] = np.asarray(se2.compose(tuple(j["transform"]),
                                                       moved[:placed_at]))
        out[rid] = (stamps, moved)
    return out
