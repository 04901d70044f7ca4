"""Robots with an unknown start in the serial pipeline: map in an own frame, join once placed.

A robot whose start is unknown gets its own private map and frame (its first pose is
(0, 0, 0) there): it tracks and registers against that map alone, and its registrations
are kept, never written into the shared map. Every `attempt_every` kept scans (longer after
failures, up to 4x) the global search (mapping.global_placement) looks for it in the shared
map. Once placed (several probes agreeing on one transform shared <- own), its kept scans
are registered into the shared map at transform (+) own pose, become pose-graph nodes
(unanchored: a robust placement edge from the nearest shared node to the probe ties them
in, so a later closure can still move them), the graph is optimized and the robot's tracker
continues in the shared frame, as any robot. A robot the shared map does not place is
searched for in the other unplaced robots' maps too: found there, it moves into that
robot's frame and map (a group), and the group joins together once any of its robots is
placed. A robot that never overlaps stays in its own frame and says so (`joining`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from mrmap.protocol import se2
from mrmap.protocol.messages import Scan

from .config import MappingConfig
from .global_placement import (
    Placement,
    PlacementConfig,
    occupied_points,
    place_robot,
    shared_map_grids,
)
from .grid import TileStore
from .loop_closure import LoopClosureConfig
from .loop_pipeline import LoopClosingMapper
from .matching import MatcherKind
from .pipeline import PipelineError
from .register import register_scan
from .rerender import scan_box
from .scan_points import scan_endpoints, within_usable_range
from .tracking import TrackStep

_ORIGIN = (0.0, 0.0, 0.0)


@dataclass
class _OwnFrame:
    """An unplaced robot: its private map, its kept scans (own frame) and, per scan handed
    in, its own-frame pose and whether it was kept."""

    store: TileStore
    kept_scans: list = field(default_factory=list)
    kept_poses: list = field(default_factory=list)
    kept_points: list = field(default_factory=list)
    scan_poses: list = field(default_factory=list)
    scan_kept: list = field(default_factory=list)
    first_stamp: float | None = None
    attempts: int = 0
    next_attempt: int = 0  # kept scans at which the next search runs
    last: Placement | None = None
    group: str = ""  # unplaced robots found in each other's maps share one frame and store
    merged_into: str | None = None  # the group it was placed into, if any
    to_group: tuple = _ORIGIN  # its first own frame -> its group's frame


@dataclass(frozen=True)
class JoinRecord:
    """How a robot joined: the transform shared <- own, after how many seconds of its own
    stream (from its first scan), after how many attempts and kept scans."""

    transform: tuple[float, float, float]  # shared <- the robot's first own frame
    via: str | None  # the unplaced robot in whose map it was found first, if any
    after_s: float
    attempts: int
    kept_scans: int
    placement: dict


class JoiningMapper(LoopClosingMapper):
    """LoopClosingMapper whose `unknown` robots start unplaced (see the module docstring).

    initial_poses: the robots with a known start; unknown: ids of robots without one;
    merge_unplaced: an unplaced robot the shared map does not place is searched for in the
    other unplaced robots' maps too, and placed there joins their frame (a group joins the
    shared map together, when any of its robots is placed)."""

    def __init__(self, store: TileStore, initial_poses: dict, unknown, matcher: MatcherKind,
                 use_odometry: bool = True, config: MappingConfig | None = None,
                 loops: LoopClosureConfig | None = None,
                 placement: PlacementConfig | None = None, attempt_every: int = 10,
                 merge_unplaced: bool = True):
        unknown = list(unknown)
        clash = [rid for rid in unknown if rid in initial_poses]
        if clash:
            raise PipelineError(f"robots {clash} have a known start and are unknown-start")
        if not initial_poses:
            raise PipelineError("unknown start: at least one robot needs a known start "
                                "(the shared map's frame)")
        if attempt_every < 1:
            raise PipelineError(f"unknown start: attempt_every must be >= 1, "
                                f"got {attempt_every}")
        super().__init__(store, {**initial_poses, **{rid: _ORIGIN for rid in unknown}},
                         matcher, use_odometry, config, loops)
        self.placement_config = placement or PlacementConfig()
        self.attempt_every = int(attempt_every)
        self._own = {rid: _OwnFrame(TileStore(store.geometry), group=rid) for rid in unknown}
        self.merge_unplaced = bool(merge_unplaced)
        self.merges: list[dict] = []
        self.joins: dict[str, JoinRecord] = {}
        self.placement_s = 0.0  # [s] wall time in the global search and its grids
        self.regrid_every = 20  # shared-map registrations before its grids are rebuilt
        self._grids = None
        self._grids_at = 0

    def placed(self, robot_id: str) -> bool:
        return robot_id not in self._own

    def process(self, robot_id: str, scan: Scan, odom_pose) -> TrackStep:
        own = self._own.get(robot_id)
        if own is None:
            return super().process(robot_id, scan, odom_pose)
        counters = self.counters[robot_id]
        counters.captured += 1
        scan = within_usable_range(scan, self.config.sensor.usable_range)
        step = self._trackers[robot_id].step(own.store, scan, odom_pose)
        if step.match is not None:
            counters.optimized += 1
        if own.first_stamp is None:
            own.first_stamp = float(scan.stamp)
        if step.register:
            register_scan(own.store, step.pose, scan, self.config.register)
            own.kept_scans.append(scan)
            own.kept_poses.append(step.pose)
            own.kept_points.append(scan_endpoints(scan))
        own.scan_poses.append(step.pose)
        own.scan_kept.append(bool(step.register))
        self._stamps[robot_id].append(float(scan.stamp))
        self._poses[robot_id].append(step.pose)
        if step.register and len(own.kept_poses) >= max(own.next_attempt,
                                                         self.placement_config.min_scans()):
            self._attempt(robot_id, own, float(scan.stamp))
            # every failed search waits longer, up to 4x: a robot far from the known map
            # would otherwise pay a whole-map search every few scans
            own.next_attempt = len(own.kept_poses) + self.attempt_every * min(
                4, 1 + own.attempts // 2)
        return step

    def _shared_grids(self):
        """The shared map's likelihood grids, rebuilt once regrid_every scans were registered
        into it since the last build (the unplaced robots share them)."""
        registered = sum(c.registered for c in self.counters.values())
        if self._grids is None or registered - self._grids_at >= self.regrid_every:
            c = self.placement_config
            self._grids = shared_map_grids(occupied_points(self.store, 0, c.occupied_logodds),
                                           c)
            self._grids_at = registered
        return self._grids

    def _attempt(self, robot_id: str, own: _OwnFrame, stamp: float) -> None:
        c = self.placement_config
        t0 = time.perf_counter()
        grids = self._shared_grids()
        self.placement_s += time.perf_counter() - t0
        poses = np.asarray(own.kept_poses)
        placement = place_robot(grids, poses, own.kept_points, c)
        own.attempts += 1
        own.last = placement
        self.placement_s += placement.seconds
        if placement.placed:
            probe = max((p for p in placement.probes if p.transform is not None),
                        key=lambda p: p.index)
            for rid in self._members(own.group):
                self._join(rid, self._own[rid], placement,
                           probe.index if rid == robot_id else None, stamp)
            return
        if not self.merge_unplaced:
            return
        for group in sorted({o.group for o in self._own.values()} - {own.group}):
            t0 = time.perf_counter()
            other = self._own[group].store
            grids = shared_map_grids(occupied_points(other, 0, c.occupied_logodds), c)
            found = place_robot(grids, poses, own.kept_points, c)
            self.placement_s += time.perf_counter() - t0
            if found.placed:
                self._merge(own.group, group, found.transform)
                return

    def _members(self, group: str) -> list[str]:
        return [rid for rid, o in self._own.items() if o.group == group]

    def _merge(self, group: str, into: str, transform) -> None:
        """Every robot of `group` moves into the frame and map of `into`: transform maps
        group-frame poses to into-frame poses."""
        target = self._own[into]
        for rid in self._members(group):
            own = self._own[rid]
            own.kept_poses = [se2.compose(transform, p) for p in own.kept_poses]
            own.scan_poses = [se2.compose(transform, p) for p in own.scan_poses]
            for scan, pose in zip(own.kept_scans, own.kept_poses, strict=True):
                register_scan(target.store, pose, scan, self.config.register)
            own.store = target.store
            own.group = into
            own.merged_into = into
            own.to_group = se2.compose(transform, own.to_group)
            self._trackers[rid].reframe(transform)
            self._poses[rid] = [se2.compose(transform, p) for p in self._poses[rid]]
        self.merges.append({"group": group, "into": into,
                            "transform": [float(v) for v in transform]})

    def _join(self, robot_id: str, own: _OwnFrame, placement: Placement,
              probe_index: int | None, stamp: float) -> None:
        """Register the robot's kept scans into the shared map in the shared frame, make
        them nodes tied in by the placement edge (at the probe's kept scan, or at its newest
        for a robot of the group that did not search), optimize, continue in the shared
        frame."""
        transform = placement.transform
        del self._own[robot_id]
        self._trackers[robot_id].reframe(transform)
        self._poses[robot_id] = [se2.compose(transform, p) for p in self._poses[robot_id]]
        closer = self.closer
        saved = closer.config
        # no optimization until the placement edge is in: the new nodes have no anchor yet
        closer.config = replace(saved, optimize_every_nodes=10 ** 9,
                                optimize_every_closures=10 ** 9)
        if probe_index is None:
            probe_index = len(own.kept_scans) - 1
        probe_node = None
        first_node = len(closer)
        try:
            k = 0
            for pose, kept in zip(own.scan_poses, own.scan_kept, strict=True):
                shared = se2.compose(transform, pose)
                if not kept:
                    self._follow(robot_id, shared)
                    continue
                scan = own.kept_scans[k]
                self.register(self.store, shared, scan, self.config.register)
                self.counters[robot_id].registered += 1
                self._keep(robot_id, shared, scan)
                if k == probe_index:
                    probe_node = closer.chains[robot_id][-1]
                k += 1
        finally:
            closer.config = saved
        self._tie_in(robot_id, probe_node, first_node, placement)
        self._apply(closer.optimize())
        self.joins[robot_id] = JoinRecord(
            tuple(float(v) for v in se2.compose(transform, own.to_group)), own.merged_into,
            stamp - (own.first_stamp if own.first_stamp is not None else stamp),
            own.attempts, len(own.kept_scans), placement.as_dict())

    def _tie_in(self, robot_id: str, probe_node: int | None, first_node: int,
                placement: Placement) -> None:
        """The placement edge: the probe's shared pose seen from the nearest node of the
        robots placed before (what the probe was matched against)."""
        closer = self.closer
        poses = closer.graph.poses()
        i = probe_node if probe_node is not None else first_node
        earlier = np.arange(first_node)
        earlier = earlier[[closer.node_robot(int(j)) != robot_id for j in earlier]]
        d = np.hypot(poses[earlier, 0] - poses[i, 0], poses[earlier, 1] - poses[i, 1])
        j = int(earlier[int(np.argmin(d))])
        score = max((p.score for p in placement.probes), default=1.0)
        closer.add_closure(j, i, se2.between(tuple(poses[j]), tuple(poses[i])), score)

    def _keep(self, robot_id: str, pose, scan: Scan) -> None:
        """A joined robot's kept scan, already in the shared map at pose (shared frame),
        becomes an unanchored node, with LoopClosingMapper's bookkeeping of a registered
        scan (no optimization runs: _join holds it back until the placement edge is in)."""
        c = self.config
        node, _ = self.closer.add_node(robot_id, pose, scan_endpoints(scan),
                                       anchored_start=False)
        self._scans.append(scan)
        if node >= len(self._boxes):
            self._boxes = np.concatenate([self._boxes, np.zeros_like(self._boxes)])
            self._rendered = np.concatenate([self._rendered, np.zeros_like(self._rendered)])
        self._boxes[node] = scan_box(scan, c.sensor.usable_range, c.register.max_range_clear)
        self._rendered[node] = pose
        self._node_local[robot_id] = tuple(float(v) for v in pose)
        self._anchor[robot_id].append(node)
        self._offset[robot_id].append((0.0, 0.0, 0.0))

    def _follow(self, robot_id: str, pose) -> None:
        """A joined robot's scan that was not kept: an offset from its newest node."""
        self._anchor[robot_id].append(self.closer.chains[robot_id][-1])
        self._offset[robot_id].append(se2.between(self._node_local[robot_id], pose))

    def trajectory(self, robot_id: str) -> tuple[np.ndarray, np.ndarray]:
        """As LoopClosingMapper's; an unplaced robot's in its own frame (as estimated)."""
        if robot_id in self._own:
            return self.online_trajectory(robot_id)
        return super().trajectory(robot_id)

    def joining(self) -> dict:
        """Per robot: joined (bool), joined_after_s (seconds of its own stream; 0 for a
        known start, None while unplaced), and how (attempts, transform, the last search)."""
        out = {}
        for rid in self._trackers:
            if rid in self.joins:
                j = self.joins[rid]
                out[rid] = {"start": "unknown", "joined": True, "joined_after_s": j.after_s,
                            "attempts": j.attempts, "kept_scans_at_join": j.kept_scans,
                            "transform": list(j.transform), "placement": j.placement,
                            "found_in_map_of": j.via}
            elif rid in self._own:
                own = self._own[rid]
                out[rid] = {"start": "unknown", "joined": False, "joined_after_s": None,
                            "attempts": own.attempts, "kept_scans": len(own.kept_scans),
                            "found_in_map_of": own.merged_into,
                            "why": (f"no search placed it (the last: {own.last.why})"
                                    if own.last is not None else
                                    "too few kept scans to search"),
                            "last_placement": None if own.last is None else own.last.as_dict(),
                            "frame": "own (its trajectory is in its own frame)"}
            else:
                out[rid] = {"start": "known", "joined": True, "joined_after_s": 0.0}
        return out

    def summary(self) -> dict:
        return {**super().summary(), "placement_s": self.placement_s, "merges": self.merges,
                "placement_config": self.placement_config.as_dict(),
                "attempt_every": self.attempt_every}

