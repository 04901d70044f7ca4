"""Global placement: where in the shared map a robot that mapped in its own frame is.

A robot with an unknown start maps in its own frame (its first pose is (0, 0, 0) there).
`place_robot` looks for the rigid transform shared <- own: it cuts a few *probes* out of the
robot's kept scans (a probe: the endpoints of a few consecutive kept scans, in the frame of
the middle one, at their own-frame poses) and matches each against the whole shared map, over
x, y and the full 360 degrees of heading, by multi-resolution branch and bound
(mapping.correlative) on a coarse likelihood grid, then again locally on a fine one (the
newest `global_probes` probes; the global search is what costs). Each that scores well and
has no second hypothesis nearly as good proposes a transform (its matched pose (+)
inverse(its own-frame pose)); every probe is then matched locally around each proposal,
and the robot is placed only when the global probes agree with each other and at least
`min_agree` probes -- different scans -- land on the same transform. One match alone is
never trusted: a corridor, a repeated room or an unexplored part of the map can each
produce one. Nor is a transform when one turned by more than a quarter turn from it is
verified by as many probes nearly as well (a layout symmetric under a half turn).

The interface is arrays only, so the serial pipeline (mapping.joining) and the center's
loop-closure thread call it the same way:

    grids = shared_map_grids(occupied_points(store), config)   # rebuild as the map grows
    placement = place_robot(grids, own_poses, own_points, config)
    if placement.placed: shared_pose = se2.compose(placement.transform, own_pose)
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from mrmap.protocol import se2

from .correlative import LikelihoodGrid, build_likelihood_grid, match_correlative
from .errors import MappingError
from .grid import TileStore


class PlacementError(MappingError):
    """Bad input to the global placement (mismatched arrays, bad configuration)."""


@dataclass(frozen=True)
class PlacementConfig:
    """The global search's parameters (see the module docstring)."""

    probes: int = 4  # probes cut from the robot's most recent kept scans
    global_probes: int = 2  # of them, the newest searched over the whole map: all must agree
    probe_spacing: int = 8  # kept scans between two probes' middle scans
    probe_scans: int = 5  # consecutive kept scans in one probe
    min_agree: int = 3  # probes (global or verified locally) on the same transform
    agree_xy: float = 0.25  # [m] two transforms agree within this (at the probe) ...
    agree_theta: float = 0.05  # [rad] ... and this
    max_points: int = 300  # endpoints per probe (decimated beyond)
    coarse_points: int = 120  # of them, in the global search (its cost is linear in them)
    match_range: float = 12.0  # [m] endpoints farther than this from the probe are dropped
    coarse_resolution: float = 0.2  # [m] the global search's likelihood cell
    coarse_sigma: float = 0.15  # [m]
    coarse_min_score: float = 0.45  # coarse matches below this are pruned
    fine_resolution: float = 0.05  # [m] the local refinement's likelihood cell
    fine_sigma: float = 0.05  # [m]
    fine_window_xy: float = 0.3  # [m] the refinement searches this far around the coarse pose
    fine_window_theta: float = 0.06  # [rad]
    min_score: float = 0.6  # a probe's fine match must score this (mean endpoint likelihood)
    ambiguity_ratio: float = 0.9  # its coarse second hypothesis must score below this x best
    exclude_xy: float = 1.0  # [m] the best pose's neighbourhood for the second hypothesis
    exclude_theta: float = 0.3  # [rad]
    # a transform turned by more than rotated_turn from the found one refuses the placement
    # (a layout symmetric under a turn: the wrong one would corrupt the shared map) when the
    # newest probe scores at least rotated_ratio x its coarse score there and min_agree
    # probes verify it with a mean fine score of at least rotated_fit_ratio x the found one's
    rotated_turn: float = math.pi / 2  # [rad]
    rotated_ratio: float = 0.8
    rotated_fit_ratio: float = 0.9
    min_map_points: int = 200  # occupied map cells needed before a search is worth it
    occupied_logodds: float = 1.0  # a map cell with more log-odds is a wall point

    def as_dict(self) -> dict:
        return asdict(self)

    def min_scans(self) -> int:
        """Kept scans a robot needs before its probes can be cut."""
        return (self.probes - 1) * self.probe_spacing + self.probe_scans


@dataclass(frozen=True)
class SharedMapGrids:
    """The shared map as likelihood grids: coarse (the global search, its pyramid deep enough
    to bound the whole map at once) and fine (the refinement); n_points: wall points used."""

    coarse: LikelihoodGrid
    fine: LikelihoodGrid
    n_points: int
    centre: tuple[float, float]  # [m] middle of the map's points
    half_extent: float  # [m] the search window: every point lies within it of the centre


@dataclass(frozen=True)
class ProbeMatch:
    """One probe: its middle scan's index in the robot's kept scans, own-frame pose, matched
    shared-frame pose, fine score, coarse best and second scores, and the transform
    shared <- own it proposes (None when it failed: `why`)."""

    index: int
    own_pose: tuple[float, float, float]
    shared_pose: tuple[float, float, float]
    score: float
    coarse_score: float
    second_score: float
    transform: tuple[float, float, float] | None
    why: str


@dataclass(frozen=True)
class Placement:
    """The result: transform shared <- own (x [m], y [m], theta [rad]) when placed, else None;
    why: "placed", "too_few_scans", "empty_map", "no_good_match", "inconsistent",
    "ambiguous_rotation" (a transform turned by more than rotated_turn fits nearly as well);
    probes: the global probes' matches; agreeing: probes (global or local) on the
    transform; seconds: wall time of the search."""

    transform: tuple[float, float, float] | None
    why: str
    probes: list[ProbeMatch] = field(default_factory=list)
    agreeing: int = 0
    seconds: float = 0.0
    poses_scored: int = 0

    @property
    def placed(self) -> bool:
        return self.transform is not None

    def as_dict(self) -> dict:
        return {"placed": self.placed, "why": self.why,
                "transform": None if self.transform is None else list(self.transform),
                "agreeing": self.agreeing, "probes": len(self.probes),
                "seconds": self.seconds, "poses_scored": self.poses_scored,
                "scores": [round(p.score, 3) for p in self.probes]}


def occupied_points(store: TileStore, level: int = 0, min_logodds: float = 1.0) -> np.ndarray:
    """Centres [n, 2] (world frame, metres) of the cells of a map level whose log-odds exceed
    min_logodds: the shared map's walls as points."""
    dense, (x0, y0) = store.dense(level)
    if dense.size == 0:
        return np.zeros((0, 2))
    rows, cols = np.nonzero(dense > min_logodds)
    c = store.geometry.cell_size(level)
    return np.column_stack([x0 + (cols + 0.5) * c, y0 + (rows + 0.5) * c])


def shared_map_grids(points: np.ndarray, config: PlacementConfig | None = None
                     ) -> SharedMapGrids | None:
    """The likelihood grids of the shared map's wall points [n, 2] (metres); None when there
    are fewer than config.min_map_points."""
    c = config or PlacementConfig()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) < c.min_map_points:
        return None
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (float(lo[0] + hi[0]) / 2.0, float(lo[1] + hi[1]) / 2.0)
    half = float(max(hi[0] - lo[0], hi[1] - lo[1])) / 2.0 + c.coarse_resolution
    depth = max(1, int(math.ceil(math.log2(max(2.0, 2.0 * half / c.coarse_resolution)))))
    coarse = build_likelihood_grid(pts, c.coarse_resolution, c.coarse_sigma,
                                   4.0 * c.coarse_sigma + c.coarse_resolution, depth)
    fine_depth = max(1, int(math.ceil(math.log2(max(2.0, 2.0 * c.fine_window_xy
                                                    / c.fine_resolution)))))
    fine = build_likelihood_grid(pts, c.fine_resolution, c.fine_sigma,
                                 4.0 * c.fine_sigma + c.fine_resolution, fine_depth)
    return SharedMapGrids(coarse, fine, len(pts), centre, half)


def place_robot(grids: SharedMapGrids | None, own_poses: np.ndarray, own_points: list,
                config: PlacementConfig | None = None) -> Placement:
    """Search the shared map for a robot mapped in its own frame.

    own_poses [k, 3]: its kept scans' poses (x [m], y [m], theta [rad], own frame), oldest
    first; own_points: per kept scan its hit endpoints [n_i, 2] (robot frame, metres). The
    probes are cut from the most recent kept scans (where the robot is now is where it most
    likely overlaps the map). Returns a Placement (see there)."""
    c = config or PlacementConfig()
    t0 = time.perf_counter()
    poses = np.asarray(own_poses, dtype=np.float64).reshape(-1, 3)
    if len(poses) != len(own_points):
        raise PlacementError(f"placement: {len(poses)} poses but {len(own_points)} scans")
    if c.min_agree < 2 or c.probes < c.min_agree or c.probe_scans < 1 \
            or not 1 <= c.global_probes <= c.probes:
        raise PlacementError(f"placement: bad config {c!r} (need probes >= min_agree >= 2, "
                             "1 <= global_probes <= probes)")
    if len(poses) < c.min_scans():
        return Placement(None, "too_few_scans", seconds=time.perf_counter() - t0)
    if grids is None:
        return Placement(None, "empty_map", seconds=time.perf_counter() - t0)
    n = len(poses)
    last_middle = n - 1 - c.probe_scans // 2
    middles = [last_middle - k * c.probe_spacing for k in range(c.probes)]
    probes, scored = [], 0
    for m in middles[:c.global_probes]:
        probe, count = _match_probe(grids, poses, own_points, m, c)
        probes.append(probe)
        scored += count
    proposals = [p.transform for p in probes if p.transform is not None]
    if len(proposals) < min(c.global_probes, c.probes):
        return Placement(None, "no_good_match", probes, 0, time.perf_counter() - t0, scored)
    if any(not _close(se2.compose(t, probes[0].own_pose),
                      se2.compose(proposals[0], probes[0].own_pose), c) for t in proposals):
        return Placement(None, "inconsistent", probes, 0, time.perf_counter() - t0, scored)
    transform, agreeing, count, fit = _verify(grids, poses, own_points, middles,
                                              proposals[0], c)
    scored += count
    if agreeing < c.min_agree:
        return Placement(None, "inconsistent", probes, agreeing, time.perf_counter() - t0,
                         scored)
    rotated, count = _rotated_alternative(grids, poses, own_points, middles, probes[0], fit,
                                          c)
    scored += count
    if rotated:
        return Placement(None, "ambiguous_rotation", probes, agreeing,
                         time.perf_counter() - t0, scored)
    return Placement(transform, "placed", probes, agreeing, time.perf_counter() - t0, scored)


def probe_points(poses: np.ndarray, own_points: list, middle: int, scans: int,
                 max_points: int, match_range: float) -> np.ndarray:
    """The endpoints [n, 2] of kept scans middle - scans//2 .. (scans in all) in the frame of
    the middle scan, within match_range [m] of it, decimated to max_points."""
    lo = max(0, middle - scans // 2)
    hi = min(len(poses), lo + scans)
    centre = tuple(poses[middle])
    parts = []
    for k in range(lo, hi):
        pts = np.asarray(own_points[k], dtype=np.float64).reshape(-1, 2)
        if len(pts):
            parts.append(se2.transform_points(se2.between(centre, tuple(poses[k])), pts))
    if not parts:
        return np.zeros((0, 2))
    pts = np.concatenate(parts)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= match_range]
    if len(pts) > max_points:
        # every scan's points are in beam order: an even stride keeps the shape of each
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    return pts


def _match_probe(grids: SharedMapGrids, poses, own_points, middle: int,
                 c: PlacementConfig) -> tuple[ProbeMatch, int]:
    own = tuple(float(v) for v in poses[middle])
    pts = probe_points(poses, own_points, middle, c.probe_scans, c.max_points, c.match_range)
    if len(pts) < 20:
        return ProbeMatch(middle, own, own, 0.0, 0.0, 0.0, None, "few_points"), 0
    guess = (grids.centre[0], grids.centre[1], 0.0)
    few = pts if len(pts) <= c.coarse_points else \
        pts[np.linspace(0, len(pts) - 1, c.coarse_points).astype(np.int64)]
    coarse = match_correlative(grids.coarse, few, guess, grids.half_extent, math.pi,
                               c.coarse_min_score, c.exclude_xy, c.exclude_theta,
                               refine_iterations=0)
    count = coarse.candidates
    if coarse.score < c.coarse_min_score:
        return ProbeMatch(middle, own, own, 0.0, coarse.score, 0.0, None, "low_score"), count
    fine = match_correlative(grids.fine, pts, coarse.pose, c.fine_window_xy,
                             c.fine_window_theta, 0.0, c.fine_window_xy, c.fine_window_theta)
    count += fine.candidates
    pose = tuple(float(v) for v in fine.pose)
    score = max(fine.refined_score, fine.score)
    if score < c.min_score:
        why, transform = "low_score", None
    elif coarse.second_score >= c.ambiguity_ratio * coarse.score:
        why, transform = "ambiguous", None
    else:
        why, transform = "ok", se2.compose(pose, se2.inverse(own))
    return ProbeMatch(middle, own, pose, float(score), float(coarse.score),
                      float(coarse.second_score), transform, why), count


def _rotated_alternative(grids: SharedMapGrids, poses, own_points, middles, probe: ProbeMatch,
                         fit: float, c: PlacementConfig) -> tuple[bool, int]:
    """Whether a transform turned by more than rotated_turn [rad] from the found one fits
    nearly as well (a corridor ring or a building symmetric under a half turn): the newest
    probe's best coarse pose among those headings scores at least rotated_ratio x its coarse
    score, and min_agree probes verify the transform it proposes with a mean fine score of
    at least rotated_fit_ratio x fit (the found transform's). Returns it and the poses
    scored."""
    pts = probe_points(poses, own_points, probe.index, c.probe_scans, c.max_points,
                       c.match_range)
    few = pts if len(pts) <= c.coarse_points else \
        pts[np.linspace(0, len(pts) - 1, c.coarse_points).astype(np.int64)]
    floor = c.rotated_ratio * probe.coarse_score
    guess = (grids.centre[0], grids.centre[1], probe.shared_pose[2] + math.pi)
    coarse = match_correlative(grids.coarse, few, guess, grids.half_extent,
                               max(0.0, math.pi - c.rotated_turn), floor, 0.0, 0.0,
                               refine_iterations=0, ambiguity_ratio=1.0)
    count = coarse.candidates
    if coarse.score < floor:
        return False, count
    fine = match_correlative(grids.fine, pts, coarse.pose, c.fine_window_xy,
                             c.fine_window_theta, 0.0, c.fine_window_xy, c.fine_window_theta)
    count += fine.candidates
    turned = se2.compose(tuple(float(v) for v in fine.pose), se2.inverse(probe.own_pose))
    _t, agreeing, n, turned_fit = _verify(grids, poses, own_points, middles, turned, c)
    return agreeing >= c.min_agree and turned_fit >= c.rotated_fit_ratio * fit, count + n


def _verify(grids: SharedMapGrids, poses, own_points, middles, proposal, c: PlacementConfig):
    """Every probe matched on the fine grid around proposal (+) its own pose; those scoring
    min_score whose transform agrees with the proposal are counted. Returns the mean
    transform of the agreeing ones (taken at the newest probe: a small angle difference
    would be a large lever at the own frame's origin), their number, poses scored and their
    mean fine score."""
    at = tuple(float(v) for v in poses[middles[0]])
    placed, scores, scored = [], [], 0
    for m in middles:
        own = tuple(float(v) for v in poses[m])
        pts = probe_points(poses, own_points, m, c.probe_scans, c.max_points, c.match_range)
        if len(pts) < 20:
            continue
        guess = se2.compose(proposal, own)
        fine = match_correlative(grids.fine, pts, guess, c.fine_window_xy,
                                 c.fine_window_theta, 0.0, c.fine_window_xy,
                                 c.fine_window_theta)
        scored += fine.candidates
        score = max(fine.refined_score, fine.score)
        transform = se2.compose(tuple(float(v) for v in fine.pose), se2.inverse(own))
        if score >= c.min_score and _close(se2.compose(transform, at),
                                           se2.compose(proposal, at), c):
            placed.append(se2.compose(transform, at))
            scores.append(score)
    if not placed:
        return None, 0, scored, 0.0
    p = np.array(placed)
    mean = (float(p[:, 0].mean()), float(p[:, 1].mean()),
            math.atan2(float(np.sin(p[:, 2]).mean()), float(np.cos(p[:, 2]).mean())))
    return se2.compose(mean, se2.inverse(at)), len(placed), scored, float(np.mean(scores))


def _close(a, b, c: PlacementConfig) -> bool:
    return (math.hypot(a[0] - b[0], a[1] - b[1]) <= c.agree_xy
            and abs(se2.wrap(a[2] - b[2])) <= c.agree_theta)
