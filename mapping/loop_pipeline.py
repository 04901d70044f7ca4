"""The serial pipeline with loop closure: SerialMapper + a LoopCloser over its registrations.

Every scan the gate registers is also a pose-graph node. When a node closes a loop the
graph is optimized; the tiles under the scans that moved are re-rendered from the kept
scans at their new poses (mapping.rerender), and every robot's tracker moves into the
corrected frame (old frame -> new frame of its newest node), so it keeps matching against
the corrected map. The re-render waits while every robot's correction not yet applied is
small (mapping.rerender_policy): meanwhile each tracker stays in the frame of the map it
sees, and its poses enter the graph through that pending correction. `flush` re-renders
what still waits; `finish` (the replay calls it at the end) first lets the loop closer search
once more and optimize the whole graph in one batch. Each scan's pose is also kept relative
to its robot's newest node: the optimized trajectory is that node's optimized pose (+) the
offset (`trajectories`), the live one what the tracker said (`online_trajectories`).
"""

from __future__ import annotations

import time

import numpy as np

from mrmap.protocol import se2
from mrmap.protocol.messages import Scan

from .chain_information import body_covariance
from .config import MappingConfig
from .grid import TileStore
from .loop_closure import LoopCloser, LoopClosureConfig
from .matching import MatcherKind
from .pipeline import SerialMapper
from .rerender import rerender, scan_box
from .rerender_policy import rerender_due
from .scan_points import scan_endpoints, within_usable_range
from .tracking import TrackStep


class LoopClosingMapper(SerialMapper):
    """SerialMapper whose registrations feed a LoopCloser (see the module docstring)."""

    def __init__(self, store: TileStore, initial_poses: dict, matcher: MatcherKind,
                 use_odometry: bool = True, config: MappingConfig | None = None,
                 loops: LoopClosureConfig | None = None):
        super().__init__(store, initial_poses, matcher, use_odometry, config)
        self.closer = LoopCloser(loops)
        self._scans: list[Scan] = []
        self._boxes = np.zeros((64, 4))  # per node: its scan's footprint, own frame
        self._rendered = np.zeros((64, 3))  # per node: the pose it is drawn at in the map
        self._anchor: dict[str, list[int]] = {rid: [] for rid in initial_poses}
        self._offset: dict[str, list[tuple]] = {rid: [] for rid in initial_poses}
        self._node_local: dict[str, tuple] = {}  # newest node, its tracker's frame
        # per robot: tracker frame -> graph frame, the corrections not yet applied
        self._pending: dict[str, tuple] = {rid: (0.0, 0.0, 0.0) for rid in initial_poses}
        self._rerendered_at = 0  # nodes in the graph at the last re-render
        self.tiles_rerendered = 0
        self.rerenders = 0
        self.rerender_s = 0.0  # [s] wall time re-rendering

    def process(self, robot_id: str, scan: Scan, odom_pose) -> TrackStep:
        step = super().process(robot_id, scan, odom_pose)  # raises for an unknown robot
        update = None
        if step.register:
            c = self.config
            # kept as RegisterScan saw it: capped at the usable range where it entered
            scan = within_usable_range(scan, c.sensor.usable_range)
            points = scan_endpoints(scan)
            node, update = self.closer.add_node(
                robot_id, se2.compose(self._pending[robot_id], step.pose), points,
                match_cov=None if step.match is None else
                body_covariance(step.pose[2], step.match.covariance), odom=odom_pose)
            self._scans.append(scan)
            if node >= len(self._boxes):
                self._boxes = np.concatenate([self._boxes, np.zeros_like(self._boxes)])
                self._rendered = np.concatenate([self._rendered, np.zeros_like(self._rendered)])
            self._boxes[node] = scan_box(scan, c.sensor.usable_range,
                                         c.register.max_range_clear)
            self._rendered[node] = step.pose
            self._node_local[robot_id] = step.pose
            self._anchor[robot_id].append(node)
            self._offset[robot_id].append((0.0, 0.0, 0.0))
        else:
            anchor = self.closer.chains[robot_id][-1]
            self._anchor[robot_id].append(anchor)
            self._offset[robot_id].append(se2.between(self._node_local[robot_id], step.pose))
        if update is not None:
            self._apply(update)
        return step

    def _apply(self, update) -> None:
        """Take an optimization's corrections; re-render when rerender_due says so."""
        for rid, correction in update.corrections.items():
            self.closer.corrected(rid, correction)
            self._pending[rid] = tuple(float(v) for v in
                                       se2.compose(correction, self._pending[rid]))
        if rerender_due(self.closer.config, self._pending,
                        len(self.closer) - self._rerendered_at):
            self.flush()

    def finish(self) -> int:
        """The end of a run: the loop closer's last search and whole-graph optimization
        (LoopCloser.finish), then the re-render at the final poses; returns the tiles
        rewritten."""
        update = self.closer.finish()
        if update is not None:
            for rid, correction in update.corrections.items():
                self.closer.corrected(rid, correction)
                self._pending[rid] = tuple(float(v) for v in
                                           se2.compose(correction, self._pending[rid]))
        return self.flush()

    def flush(self) -> int:
        """Re-render the nodes drawn too far from their optimized poses and move every
        tracker into the graph's frame; returns the tiles rewritten."""
        poses = self.closer.graph.poses()
        n = len(poses)
        self._rerendered_at = n
        drawn = self._rendered[:n]
        lc = self.closer.config
        d = se2.between(drawn, poses)
        moved = np.flatnonzero((np.hypot(d[:, 0], d[:, 1]) > lc.moved_xy)
                               | (np.abs(d[:, 2]) > lc.moved_theta))
        written = 0
        if moved.size:
            t0 = time.perf_counter()
            written = rerender(self.store, self._scans, self._boxes[:n], poses, moved,
                               drawn[moved].copy(), self.config.register)
            self.tiles_rerendered += written
            self._rendered[moved] = poses[moved]
            self.rerenders += 1
            self.rerender_s += time.perf_counter() - t0
        for rid, correction in self._pending.items():
            if correction != (0.0, 0.0, 0.0):
                self._trackers[rid].reframe(correction)
                self._node_local[rid] = se2.compose(correction, self._node_local[rid])
                self._pending[rid] = (0.0, 0.0, 0.0)
        return written

    def trajectory(self, robot_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(stamps [n] [s], poses [n, 3]) of every scan of a robot, optimized: its newest
        node's optimized pose (+) the scan's offset from that node."""
        stamps, _ = self.online_trajectory(robot_id)
        anchors = np.asarray(self._anchor[robot_id], dtype=np.int64)
        if anchors.size == 0:
            return stamps, np.zeros((0, 3))
        nodes = self.closer.graph.poses()[anchors]
        return stamps, np.asarray(se2.compose(nodes, np.asarray(self._offset[robot_id])))

    def online_trajectory(self, robot_id: str) -> tuple[np.ndarray, np.ndarray]:
        return super().trajectory(robot_id)

    def online_trajectories(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return {rid: self.online_trajectory(rid) for rid in self._trackers}

    def summary(self) -> dict:
        """The loop closer's counters, for the report."""
        return {**self.closer.counters.as_dict(), "nodes": len(self.closer),
                "rerenders": self.rerenders, "tiles_rerendered": self.tiles_rerendered,
                "rerender_s": self.rerender_s,
                "closures_by_pair": self.closer.closures_by_pair(),
                "config": self.closer.config.as_dict()}

