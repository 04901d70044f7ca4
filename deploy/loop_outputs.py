"""A distributed run's loop-closure outputs: every live pose moved onto the center's optimized
pose graph, and the live trajectories kept beside (robot_<id>.online.tum).

The center writes its graph at shutdown (center/loop_closure.json: per node the robot,
stamp, frame and pose as registered, and the optimized pose; per robot the frames' since-
start transforms); an agent's summary has every live pose and from which scan on it was in
which frame (`corrections`). A live pose is put on the graph through the robot's newest
registration at or before it (the first one before the first): optimized node (+) (the node's
registered pose -> the live pose), both taken into frame 0 first, since the two may be in
different frames.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mrmap.protocol import se2

SUMMARY_NAME = "loop_closure.json"  # center.loop_closure_thread.SUMMARY_NAME (no import: layers)


def load_graph(center_dir: Path) -> dict | None:
    """The center's loop_closure.json (None: loop closure was off)."""
    path = Path(center_dir) / SUMMARY_NAME
    return json.loads(path.read_text()) if path.exists() else None


def live_frames(n: int, corrections: list) -> np.ndarray:
    """Per live pose [n] the map frame it is in, from an agent summary's `corrections`
    ([scan index, frame] per correction applied)."""
    frames = np.zeros(n, dtype=np.int64)
    for index, frame in corrections:
        frames[int(index):] = int(frame)
    return frames


def _to_start(since: list, poses: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Poses [n, 3] in the given frames [n] moved into frame 0."""
    chains = np.asarray(since if since else [[0.0, 0.0, 0.0]], dtype=np.float64)
    idx = np.minimum(frames, len(chains) - 1)
    return np.asarray(se2.compose(se2.inverse(chains[idx]), poses))


def optimized_trajectory(graph: dict, robot: str, stamps: np.ndarray, poses: np.ndarray,
                         frames: np.ndarray) -> np.ndarray:
    """The live poses [n, 3] (stamps [n] s, frames [n]) of a robot on the optimized graph;
    the live poses themselves when the graph has no node of it."""
    nodes = [n for n in graph["nodes"] if n[0] == robot]
    if not nodes or len(poses) == 0:
        return np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    since = graph["frames"].get(robot, [])
    node_stamps = np.array([n[1] for n in nodes])
    node_raw = _to_start(since, np.array([n[3] for n in nodes]),
                         np.array([n[2] for n in nodes], dtype=np.int64))
    node_opt = np.array([n[4] for n in nodes])
    live = _to_start(since, np.asarray(poses, dtype=np.float64), frames)
    k = np.clip(np.searchsorted(node_stamps, stamps, side="right") - 1, 0, len(nodes) - 1)
    return np.asarray(se2.compose(node_opt[k], se2.between(node_raw[k], live)))


def optimized_trajectories(graph: dict, live: dict, summaries: dict) -> dict:
    """Per robot (stamps, optimized poses) from its live (stamps, poses) and its summary."""
    out = {}
    for rid, (stamps, poses) in live.items():
        frames = live_frames(len(poses), summaries.get(rid, {}).get("corrections", []))
        out[rid] = (stamps, optimized_trajectory(graph, rid, stamps, poses, frames))
    return out


def write_online(out: Path, live: dict, what: str) -> None:
    """robot_<id>.online.tum: each robot's poses as estimated live."""
    from mrmap.protocol.tum import write_tum

    for rid, (stamps, poses) in live.items():
        write_tum(Path(out) / f"robot_{rid}.online.tum", stamps, poses,
                  header=f"{what}: robot {rid} as estimated live (before loop closure)")


def loop_closure_outputs(out: Path, live: dict, truths: dict | None, summaries: dict,
                         what: str) -> dict | None:
    """With the center's pose graph (loop closure on): robot_<id>.online.tum (the live
    poses), and the report's loop_closure (the center's counters, the live trajectories'
    ATE) with `trajectories` (optimized, to be popped by the caller); else None."""
    from .outputs import ate_report

    graph = load_graph(out / "center")
    if graph is None:
        return None
    write_online(out, live, what)
    report = {"enabled": True, **graph["summary"],
              "trajectories": optimized_trajectories(graph, live, summaries)}
    if truths:
        online = ate_report(live, truths)
        report["online_ate_rmse_m"] = online["ate_rmse_m"]
        report["online_ate_rmse_m_per_robot"] = {r: v["ate_rmse_m"]
                                                 for r, v in online["per_robot"].items()}
    return report
