"""`--unknown-start` of `mrmap demo --serial` and `mrmap replay --serial --split K`: which
robots start without a known pose, the mapper that keeps them in their own frames until the
global search places them (mapping.joining), and what the report says about them."""

from __future__ import annotations

import argparse
import re

from mrmap.mapping.config import MappingConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.loop_closure import LoopClosureConfig
from mrmap.mapping.matching import MatcherKind

from .user_errors import UsageError

_ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]+$")
# with loop closure off: no closure searches; the graph still ties a placed robot in
NO_SEARCH = LoopClosureConfig(search_every=10 ** 9)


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
    ones; loops: the loop closer's config (None: no closure searches, NO_SEARCH; the graph
    still ties a placed robot in)."""
    from mrmap.mapping.joining import JoiningMapper

    known = {rid: p for rid, p in initial_poses.items() if rid not in unknown}
    return JoiningMapper(store, known, list(unknown), MatcherKind(matcher), use_odometry,
                         config, loops or NO_SEARCH)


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
