"""Loop closure over the registered scans: candidates, correlative matching, the pose graph.

Every registered scan of every robot becomes a node of a `PoseGraph`, chained to the same
robot's previous node by the relative motion its tracker estimated. Every `search_every`-th
node of a robot looks for a closure: candidates are earlier nodes (of any robot; of its own
only once `min_chain_gap` metres of path lie between them) within a radius that grows with
the path travelled since that robot's last accepted closure (its drift can only have grown
that much). The nearest candidate's neighbourhood on its robot's chain is a submap (its kept
scans' endpoints at their current estimates); the new node's scan is matched against it by
branch and bound (mapping.correlative) within the same window. A submap is kept across
optimizations while the graph moved its members nearly rigidly: while every one of its
endpoints, carried with the anchor node's move, stays within `submap_keep` of where a
rebuild would put it; the search then runs in the submap's frame (the guess moved into it,
the closure measured from the anchor's pose when it was built). A kept submap's endpoints
are within `submap_keep` of a rebuilt one's, so a closure's measurement moves by about that
(the search's lattice moves with the frame too). A match is a closure when it scores at
least `min_score` and the best pose outside its neighbourhood scores less than
`ambiguity_ratio` times it (a corridor matches all along itself: refused). An accepted
closure is a robust edge in the graph; the graph is optimized once a batch of them waits (see
`optimize_every_*`), and what moved is reported.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field

import numpy as np

from mrmap.protocol import se2

from .chain_information import ChainInformation, chain_edge_covariance
from .chain_mixture import (
    JumpRule,
    edge_residual,
    is_candidate,
    loose_covariance,
    odometry_disagreement,
    prefers_loose,
)
from .correlative import build_likelihood_grid, match_correlative
from .errors import MappingError
from .posegraph import PoseGraph


class LoopClosureError(MappingError):
    """A node for a robot whose chain was not started, or a bad configuration."""


@dataclass(frozen=True)
class LoopClosureConfig:
    """The loop closer's parameters (see the module docstring)."""

    search_every: int = 4  # a robot's every n-th node searches for a closure ...
    search_after: float = 0.0  # [m] ... once it travelled this far since its last closure
    min_chain_gap: float = 8.0  # [m] of own path between two nodes before they may close
    radius_base: float = 1.0  # [m] search radius right after a closure
    radius_growth: float = 0.1  # [m] more per metre travelled since the last closure
    radius_max: float = 4.0  # [m]
    window_theta_base: float = 0.15  # [rad] angular window right after a closure
    window_theta_growth: float = 0.01  # [rad] more per metre travelled
    window_theta_max: float = 0.5  # [rad]
    submap_nodes: int = 20  # chain nodes either side of the candidate in its submap
    # [m] a submap is rebuilt once one of its endpoints moved this far from its rigidly
    # carried place; 0 (the default): rebuilt after every optimization. Off by default: a
    # kept submap moves a closure's measurement by up to this much, and the closures taken
    # change with it (decision 0008)
    submap_keep: float = 0.0
    # submaps cached at most, least recently used dropped first (a submap's grid and its
    # pyramid are ~4-6 MB)
    submaps_kept: int = 16
    max_points: int = 200  # scan endpoints matched (decimated beyond)
    match_range: float = 15.0  # [m] endpoints farther than this are not matched
    resolution: float = 0.05  # [m] likelihood grid cell
    sigma: float = 0.05  # [m] likelihood falloff
    min_score: float = 0.65  # mean endpoint likelihood of an acceptable closure
    ambiguity_ratio: float = 0.9  # the second hypothesis must score below this x the best
    exclude_xy: float = 0.3  # [m] the best pose's neighbourhood for the second hypothesis
    exclude_theta: float = 0.1  # [rad]
    # the second hypothesis is searched only above ambiguity_ratio x the best score (the
    # same decisions, fewer bounds; False: above min_score)
    ambiguity_floor: bool = True
    # edges: a chain edge's sigmas grow with the motion (x, y per metre, theta per radian)
    odometry_sigma_xy: float = 0.01  # [m]
    odometry_sigma_xy_per_m: float = 0.02
    odometry_sigma_theta: float = 0.005  # [rad]
    odometry_sigma_theta_per_rad: float = 0.02
    # a chain edge's sigmas from both nodes' match covariances (mapping.chain_information):
    # Hector's sigmas x chain_match_scale, kept between the motion sigmas above and these
    # caps (0: the motion sigmas alone)
    chain_match_scale: float = 2.0
    chain_sigma_cap_xy: float = 0.2  # [m]
    chain_sigma_cap_theta: float = 0.1  # [rad]
    # True: those sigmas in the live graph too; False: in the final batch (finish) alone,
    # the live graph keeps the motion sigmas
    chain_match_live: bool = False
    closure_sigma_xy: float = 0.03  # [m]
    closure_sigma_theta: float = 0.01  # [rad]
    closure_kernel: float = 1.0  # Cauchy width [sigmas]
    # in the final batch (finish) a closure's sigmas x max(1, (1 - score) / (1 -
    # closure_score_ref)): a match whose endpoints agree less with the submap pins less
    # (0: the fixed sigmas above; the live graph keeps them either way)
    closure_score_ref: float = 0.85
    # accepted closures wait for the graph to be optimized until this many nodes were added
    # after the first of them, or this many closures are waiting (an optimization moves
    # most nodes, so iSAM2 relinearizes most of the graph: batching them keeps it cheap)
    optimize_every_nodes: int = 20
    optimize_every_closures: int = 8
    # a node drawn more than this far (or turned) from its optimized pose is re-rendered
    moved_xy: float = 0.03  # [m]
    moved_theta: float = 0.01  # [rad]
    # the re-render (and the trackers' move into the corrected frame) waits until a robot's
    # correction not yet applied exceeds this, or `rerender_every_nodes` nodes were added
    # since the last one (mapping.rerender_policy; 0, 0: after every optimization)
    rerender_correction_xy: float = 0.05  # [m]
    rerender_correction_theta: float = 0.02  # [rad]
    rerender_every_nodes: int = 400
    # at the end of a run (LoopCloser.finish): every `final_search_every`-th node (0: none)
    # searches once more, against every other node of any robot, within this window around
    # its optimized pose; then one batch optimization over the whole graph
    final_search_every: int = 2
    final_radius: float = 0.5  # [m]
    final_window_theta: float = 0.1  # [rad]
    final_each_robot: bool = True  # one search per robot's nearest node (not only the nearest)
    final_batch: bool = True
    # in the final batch a chain edge whose step disagrees with the robot's odometry by more
    # than this may be a tracker's jump: a loose component beside its own, chosen at the
    # estimate (mapping.chain_mixture, decision 0009; jump_rounds 0: none)
    jump_min_xy: float = 0.1  # [m]
    jump_min_theta: float = 0.1  # [rad]
    jump_loose_weight: float = 0.1
    jump_rounds: int = 3
    # after the final batch every `final_rematch_every`-th node (0: none) searches once more
    # within this window around the batch's pose, against each other robot's nearest node
    # (pairs closed before too: their closures were measured against submaps drawn at the
    # estimates before the batch); what it accepts is added and the batch solved again
    final_rematch_every: int = 2
    final_rematch_radius: float = 0.25  # [m]
    final_rematch_window_theta: float = 0.05  # [rad]

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class ClosureCounters:
    searched: int = 0  # searches run (nodes that looked for a closure)
    candidates: int = 0  # candidate submaps matched
    accepted: int = 0
    rejected_score: int = 0
    rejected_ambiguous: int = 0
    final_searched: int = 0  # of `searched`, in the end-of-run search (finish)
    final_accepted: int = 0  # of `accepted`, the same
    rematch_searched: int = 0  # of `searched`, after the final batch (finish)
    rematch_accepted: int = 0  # of `accepted`, the same
    rematch_s: float = 0.0  # [s] wall time of those searches
    optimizations: int = 0
    jump_candidates: int = 0  # chain edges with the loose component (chain_mixture)
    jump_loose: int = 0  # of them, loose in the final batch's result
    batch_solves: int = 0  # solves the final batch took (its plain one and the mixture's)
    submaps_built: int = 0  # likelihood grids built for candidates
    submaps_reused: int = 0  # candidates matched against a kept submap moved by the graph
    poses_scored: int = 0  # branch-and-bound bounds and leaves evaluated
    match_s: float = 0.0  # [s] wall time in the correlative matcher
    submap_s: float = 0.0  # [s] building likelihood grids
    optimize_s: float = 0.0  # [s] in the solver

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class GraphUpdate:
    """What an optimization changed: node ids that moved beyond the thresholds, their
    poses before and after [k, 3], and per robot the correction old frame -> new frame
    (new (+) inverse(old) of the robot's newest node)."""

    moved: np.ndarray
    old_poses: np.ndarray
    new_poses: np.ndarray
    corrections: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _JumpEdge:
    """A chain edge i -> j that may be a tracker's jump: its batch index (PoseGraph's), the
    step it measured, its own covariance and the loose one [3, 3]."""

    index: int
    i: int
    j: int
    relative: tuple
    tight: np.ndarray
    loose: np.ndarray


@dataclass
class _Node:
    robot: str
    chain_index: int
    path: float  # [m] along its robot's chain from the robot's first node
    points: np.ndarray  # endpoints matched, robot frame [k, 2]
    reach: float = 0.0  # [m] the farthest of them from the sensor


@dataclass(frozen=True)
class _Submap:
    """A likelihood grid of chain neighbours, its member node ids [k], their poses when it
    was built [k, 3] and their endpoints' reach [m] [k]."""

    grid: object
    members: np.ndarray
    member_poses: np.ndarray
    member_reach: np.ndarray

    def built_pose(self, node: int) -> tuple:
        """A member's pose when the grid was built."""
        k = int(np.flatnonzero(self.members == node)[0])
        return tuple(float(v) for v in self.member_poses[k])


def submap_depth(c: LoopClosureConfig) -> int:
    """Pyramid levels of a submap's likelihood grid: enough for the widest search window
    (a numba kernel is compiled per pyramid length, so every grid of a config has this one)."""
    return max(0, int(math.ceil(math.log2(max(2.0, 2 * c.radius_max / c.resolution)))))

class LoopCloser:
    """Nodes, the graph, the closure search. add_node returns a GraphUpdate when the node
    led to an optimization (after a batch of closures), else None."""

    def __init__(self, config: LoopClosureConfig | None = None):
        self.config = config or LoopClosureConfig()
        c = self.config
        if c.search_every < 1 or c.submap_nodes < 1 or not 0.0 < c.ambiguity_ratio <= 1.0:
            raise LoopClosureError(f"loop closure: bad config {c!r}")
        self.graph = PoseGraph(c.closure_kernel)
        self.counters = ClosureCounters()
        self._nodes: list[_Node] = []
        self._chains: dict[str, list[int]] = {}
        self._last_local: dict[str, tuple] = {}  # newest node's pose in its tracker's frame
        self._last_cov: dict[str, np.ndarray | None] = {}  # newest node's match, robot frame
        self._last_odom: dict[str, tuple | None] = {}  # newest node's odometry pose
        self._jump_rule = JumpRule(c.jump_min_xy, c.jump_min_theta, c.jump_loose_weight,
                                   c.jump_rounds)
        self._jumps: list[_JumpEdge] = []
        self._chain_info = ChainInformation(c.chain_match_scale, c.chain_sigma_cap_xy,
                                            c.chain_sigma_cap_theta)
        self._path_at_closure: dict[str, float] = {}
        self._submaps: OrderedDict = OrderedDict()  # key -> _Submap, least recent first
        self.closures: list[tuple[int, int, tuple, float]] = []  # (from, to, relative, score)
        self._waiting: list[int] = []  # node ids at which closures wait for the optimizer

    def __len__(self) -> int:
        return len(self._nodes)

    @property
    def chains(self) -> dict[str, list[int]]:
        return self._chains

    def node_robot(self, i: int) -> str:
        return self._nodes[i].robot

    def add_node(self, robot: str, pose, points: np.ndarray, anchored_start: bool = True,
                 match_cov: np.ndarray | None = None, odom=None
                 ) -> tuple[int, GraphUpdate | None]:
        """A registered scan of a robot at its tracker's pose (x [m], y [m], theta [rad],
        the current map frame), with its hit endpoints [n, 2] (robot frame [m]), its
        match's covariance in the robot frame (chain_information.body_covariance; None:
        unknown, the chain edge to it gets the motion sigmas) and the robot's odometry pose
        there (x [m], y [m], theta [rad], its odometry frame; None: unknown, the chain edge
        to it is never taken for a jump). Returns (node id, the update if the graph was
        optimized)."""
        c = self.config
        pose = tuple(float(v) for v in pose)
        chain = self._chains.setdefault(robot, [])
        i = self.graph.add_node(pose, anchored=anchored_start and not chain)
        path = 0.0
        if chain:
            prev = chain[-1]
            rel = se2.between(self._last_local[robot], pose)
            dist = math.hypot(rel[0], rel[1])
            path = self._nodes[prev].path + dist
            sigmas = (c.odometry_sigma_xy + c.odometry_sigma_xy_per_m * dist,
                      c.odometry_sigma_xy + c.odometry_sigma_xy_per_m * dist,
                      c.odometry_sigma_theta + c.odometry_sigma_theta_per_rad * abs(rel[2]))
            cov_prev = self._last_cov.get(robot)
            covariance = None if cov_prev is None or match_cov is None or \
                c.chain_match_scale <= 0.0 else chain_edge_covariance(
                    cov_prev, match_cov, rel, sigmas, self._chain_info)
            if c.chain_match_live:
                index = self.graph.add_odometry(prev, i, rel, sigmas, covariance)
            else:
                index = self.graph.add_odometry(prev, i, rel, sigmas,
                                                batch_covariance=covariance)
            self._note_jump(index, prev, i, rel, sigmas, covariance,
                            self._last_odom.get(robot), odom)
        else:
            self._path_at_closure[robot] = 0.0
        chain.append(i)
        matched = _matched_points(points, c)
        reach = float(np.hypot(matched[:, 0], matched[:, 1]).max()) if len(matched) else 0.0
        self._nodes.append(_Node(robot, len(chain) - 1, path, matched, reach))
        self._last_local[robot] = pose
        self._last_cov[robot] = match_cov
        self._last_odom[robot] = None if odom is None else tuple(float(v) for v in odom)
        if len(chain) % c.search_every == 0 and \
                path - self._path_at_closure.get(robot, 0.0) >= c.search_after:
            self._search(i, pose)
        if self._waiting and (i - self._waiting[0] >= c.optimize_every_nodes
                              or len(self._waiting) >= c.optimize_every_closures):
            return i, self.optimize()
        return i, None

    def _note_jump(self, index: int, prev: int, i: int, rel, sigmas, covariance,
                   odom_prev, odom) -> None:
        """Keep the chain edge prev -> i as a possible jump when its step disagrees with the
        odometry's (chain_mixture)."""
        if odom_prev is None or odom is None:
            return
        d = odometry_disagreement(rel, se2.between(odom_prev, tuple(float(v) for v in odom)))
        if not np.all(np.isfinite(d)) or not is_candidate(d, self._jump_rule):
            return
        tight = np.diag(np.square(sigmas)) if covariance is None else np.asarray(covariance)
        self._jumps.append(_JumpEdge(index, prev, i, tuple(rel), tight,
                                     loose_covariance(tight, d)))
        self.counters.jump_candidates += 1

    def _final_batch(self, deadline: float = math.inf, from_incremental: bool = True) -> float:
        """The whole graph in one batch, then the possible jumps as a max-mixture
        (chain_mixture): all loose, then each edge the component its residual prefers,
        re-solved until no edge changes or jump_rounds solves. deadline (time.perf_counter()
        [s]): no solve that the last one's time says would end past it; the mixture only with
        time for two; cut after its all-loose solve, the plain batch's result stays.
        from_incremental: from iSAM2's estimate (False: from the latest, a batch's). Returns
        the plain solve's time [s]."""
        rule = self._jump_rule
        t0 = time.perf_counter()
        self.graph.batch_solve(from_incremental=from_incremental)
        solve_s = time.perf_counter() - t0
        plain_s = solve_s
        self.counters.batch_solves += 1
        if self._jumps and rule.rounds > 0 and time.perf_counter() + 2.0 * solve_s <= deadline:
            plain = self.graph.checkpoint()
            loose, solved, solves = [True] * len(self._jumps), None, 0
            for _ in range(rule.rounds):
                if solves and time.perf_counter() + solve_s > deadline:
                    break
                t0 = time.perf_counter()
                solved = loose
                poses = self.graph.batch_solve(
                    {e.index: e.loose for e, is_loose in zip(self._jumps, solved, strict=True)
                     if is_loose}, from_incremental=False)
                solve_s = time.perf_counter() - t0
                solves += 1
                self.counters.batch_solves += 1
                loose = [prefers_loose(edge_residual(e.relative, poses[e.i], poses[e.j]),
                                       e.tight, e.loose, rule.loose_weight)
                         for e in self._jumps]
                if loose == solved:
                    break
            if solves == 1 and loose != solved:  # cut short after the all-loose solve
                self.graph.restore(plain)
            else:
                self.counters.jump_loose = int(sum(solved))
        self.graph.restart_incremental()
        return plain_s

    def _final_rematch(self, t_end: float) -> int:
        """After the final batch: every `final_rematch_every`-th node searches again within
        the re-match window around its batch pose, once per other robot (against its nearest
        node there), a pair closed here not again; no search starts past t_end
        (time.perf_counter() [s]). Returns the closures accepted."""
        c = self.config
        t0 = time.perf_counter()
        poses = self.graph.poses().copy()
        closed: set = set()
        accepted = self.counters.accepted
        for i in range(c.final_rematch_every // 2, len(self._nodes), c.final_rematch_every):
            if time.perf_counter() > t_end:
                break
            me = self._nodes[i].robot
            for robot in self._chains:
                if robot == me:
                    continue
                self.counters.rematch_searched += 1
                closures = len(self.closures)
                self._search(i, tuple(poses[i]),
                             window=(c.final_rematch_radius, c.final_rematch_window_theta),
                             anywhere=True, skip_pairs=closed, of_robot=robot)
                if len(self.closures) > closures:
                    j, k = self.closures[-1][:2]
                    closed |= {(j, k), (k, j)}
        new = self.counters.accepted - accepted
        self.counters.rematch_accepted += new
        self.counters.rematch_s += time.perf_counter() - t0
        return new

    def closures_by_pair(self) -> dict[str, int]:
        """Closures kept in the graph per robot pair ("r0-r1", names sorted; "r0-r0": a
        robot's own)."""
        out: dict[str, int] = {}
        for j, i, _rel, _score in self.closures:
            key = "-".join(sorted((self._nodes[j].robot, self._nodes[i].robot)))
            out[key] = out.get(key, 0) + 1
        return dict(sorted(out.items()))

    def corrected(self, robot: str, correction) -> None:
        """The robot's tracker moved into the corrected frame (see GraphUpdate)."""
        self._last_local[robot] = se2.compose(correction, self._last_local[robot])

    def add_closure(self, j: int, i: int, relative, score: float = 1.0) -> None:
        """A closure edge j -> i (pose i seen from pose j), optimized with the next batch:
        what a search accepts, and what tests use to inject wrong closures."""
        c = self.config
        sigmas = (c.closure_sigma_xy, c.closure_sigma_xy, c.closure_sigma_theta)
        self.graph.add_closure(j, i, relative, sigmas,
                               batch_sigmas=closure_batch_sigmas(sigmas, score,
                                                                 c.closure_score_ref))
        self.closures.append((j, i, tuple(float(v) for v in relative), float(score)))
        self._path_at_closure[self._nodes[i].robot] = self._nodes[i].path
        self._waiting.append(i)

    def optimize(self) -> GraphUpdate:
        """Optimize the graph now (the waiting closures with it)."""
        self._waiting.clear()
        old = self.graph.poses().copy()
        t0 = time.perf_counter()
        self.graph.optimize()
        self.counters.optimize_s += time.perf_counter() - t0
        self.counters.optimizations += 1
        if self.config.submap_keep <= 0.0:
            self._submaps.clear()
        return self._update_since(old)

    def _update_since(self, old: np.ndarray) -> GraphUpdate:
        """The GraphUpdate from the node estimates old [n, 3] to the graph's current ones."""
        c = self.config
        new = self.graph.poses().copy()
        d = se2.between(old, new) if len(old) else np.zeros((0, 3))
        moved = np.flatnonzero((np.hypot(new[:, 0] - old[:, 0], new[:, 1] - old[:, 1])
                                > c.moved_xy) | (np.abs(d[:, 2]) > c.moved_theta))
        corrections = {}
        for robot, chain in self._chains.items():
            k = chain[-1]
            corrections[robot] = se2.compose(tuple(new[k]), se2.inverse(tuple(old[k])))
        return GraphUpdate(moved, old[moved], new[moved], corrections)

    def finish(self, budget_s: float | None = None,
               batch_deadline: float | None = None) -> GraphUpdate | None:
        """The end of a run: the closures still waiting, a last search of every
        `final_search_every`-th node against all others (earlier and later, any robot) around
        its optimized pose (the whole run's map is known now, and drift is small after the
        optimization, so a narrow window suffices), one batch optimization of the whole
        graph, then the re-match at the batch's poses (`final_rematch_every`) and the batch
        again with what it closed. budget_s: the search stops after this many seconds, and so
        does the re-match; batch_deadline (time.perf_counter() [s]): the batch's mixture
        starts no solve that would end past it, the re-match stops where the batch again would
        not fit, and that batch runs only in time (a center's shutdown is bounded; None: no
        limit). Returns the update (None with nothing to do)."""
        c = self.config
        t_end = math.inf if budget_s is None else time.perf_counter() + budget_s
        if not self._nodes:
            return None
        before = self.graph.poses().copy()
        if self._waiting:
            self.optimize()
        if c.final_search_every > 0:
            pairs = {(a, b) for a, b, _r, _s in self.closures}
            pairs |= {(b, a) for a, b in pairs}
            poses = self.graph.poses().copy()
            accepted = self.counters.accepted
            robots = list(self._chains) if c.final_each_robot else [None]
            for i in range(c.final_search_every // 2, len(self._nodes), c.final_search_every):
                if time.perf_counter() > t_end:
                    break
                for robot in robots:
                    self.counters.final_searched += 1
                    closures = len(self.closures)
                    self._search(i, tuple(poses[i]),
                                 window=(c.final_radius, c.final_window_theta),
                                 anywhere=True, skip_pairs=pairs, of_robot=robot)
                    if len(self.closures) > closures:  # closed once: not again from j
                        j, k = self.closures[-1][:2]
                        pairs |= {(j, k), (k, j)}
            self.counters.final_accepted += self.counters.accepted - accepted
        if self._waiting:
            self.optimize()
        if c.final_batch:
            deadline = math.inf if batch_deadline is None else batch_deadline
            t0 = time.perf_counter()
            solve_s = self._final_batch(deadline)
            self.counters.optimize_s += time.perf_counter() - t0
            self.counters.optimizations += 1
            # the re-match leaves time for the batch again (its plain solve and the mixture's)
            # and takes no longer than the search's budget
            rematch_end = min(deadline - 3.0 * solve_s, math.inf if budget_s is None
                              else time.perf_counter() + budget_s)
            if c.final_rematch_every > 0 and self._final_rematch(rematch_end) \
                    and time.perf_counter() + solve_s <= deadline:
                t0 = time.perf_counter()
                self._final_batch(deadline, from_incremental=False)
                self.counters.optimize_s += time.perf_counter() - t0
                self.counters.optimizations += 1
            self._waiting.clear()
        if self.config.submap_keep <= 0.0:
            self._submaps.clear()
        return self._update_since(before)

    # -- search ---------------------------------------------------------------------------
    def _search(self, i: int, pose, window: tuple | None = None, anywhere: bool = False,
                skip_pairs: set | None = None, of_robot: str | None = None) -> None:
        """Match node i's scan against the submap of its nearest candidate. window: (radius
        [m], theta [rad]) instead of the one grown since the robot's last closure; anywhere:
        candidates later than i too; skip_pairs: (j, i) pairs not to close again; of_robot:
        the nearest candidate of that robot only."""
        c = self.config
        node = self._nodes[i]
        if window is None:
            travelled = node.path - self._path_at_closure.get(node.robot, 0.0)
            radius = min(c.radius_max, c.radius_base + c.radius_growth * travelled)
            window_theta = min(c.window_theta_max,
                               c.window_theta_base + c.window_theta_growth * travelled)
        else:
            radius, window_theta = window
        j = self._nearest_candidate(i, pose, radius, anywhere, of_robot)
        self.counters.searched += 1
        if j is None or (skip_pairs is not None and (j, i) in skip_pairs):
            return None
        sub = self._submap(j, i)
        if sub is None:
            return None
        self.counters.candidates += 1
        anchor_now = tuple(float(v) for v in self.graph.pose(j))
        anchor_built = sub.built_pose(j)
        guess = pose
        if anchor_built != anchor_now:  # a kept submap: search in the frame it was built in
            guess = se2.compose(anchor_built, se2.between(anchor_now, pose))
        t0 = time.perf_counter()
        m = match_correlative(sub.grid, node.points, guess, radius, window_theta, c.min_score,
                              c.exclude_xy, c.exclude_theta,
                              ambiguity_ratio=c.ambiguity_ratio if c.ambiguity_floor else 0.0)
        self.counters.match_s += time.perf_counter() - t0
        self.counters.poses_scored += m.candidates
        if m.score < c.min_score:
            self.counters.rejected_score += 1
            return None
        if m.second_score >= c.ambiguity_ratio * m.score:
            self.counters.rejected_ambiguous += 1
            return None
        self.counters.accepted += 1
        self.add_closure(j, i, se2.between(anchor_built, m.pose), m.score)

    def _nearest_candidate(self, i: int, pose, radius: float, anywhere: bool = False,
                           of_robot: str | None = None) -> int | None:
        c = self.config
        node = self._nodes[i]
        xy = self.graph.poses()[:len(self._nodes) if anywhere else i, :2]
        d = np.hypot(xy[:, 0] - pose[0], xy[:, 1] - pose[1])
        near = np.flatnonzero(d <= radius)
        best, best_d = None, math.inf
        for j in near:
            other = self._nodes[j]
            if of_robot is not None and other.robot != of_robot:
                continue
            if other.robot == node.robot and abs(node.path - other.path) < c.min_chain_gap:
                continue
            if d[j] < best_d:
                best, best_d = int(j), float(d[j])
        return best

    def _submap(self, j: int, i: int) -> _Submap | None:
        """The likelihood grid of j's chain neighbourhood (nodes recent to i excluded): a
        kept one while its members moved nearly rigidly (_still_rigid), else built now."""
        c = self.config
        anchor = self._nodes[j]
        chain = self._chains[anchor.robot]
        step = max(1, c.submap_nodes // 2)
        centre = (anchor.chain_index // step) * step
        lo, hi = max(0, centre - c.submap_nodes), min(len(chain), centre + c.submap_nodes + 1)
        me = self._nodes[i]
        members = [k for k in chain[lo:hi] if not (
            self._nodes[k].robot == me.robot and abs(me.path - self._nodes[k].path)
            < c.min_chain_gap)]
        if j not in members:  # (never: the candidate passed the same test)
            return None
        key = (anchor.robot, centre, members[-1])
        poses = self.graph.poses()
        sub = self._submaps.get(key)
        if sub is not None:
            unmoved = not (poses[sub.members] - sub.member_poses).any()
            if unmoved or _still_rigid(sub, j, poses, c.submap_keep):
                self._submaps.move_to_end(key)
                self.counters.submaps_reused += 0 if unmoved else 1
                return sub
            del self._submaps[key]
        pts = [se2.transform_points(tuple(poses[k]), self._nodes[k].points)
               for k in members if len(self._nodes[k].points)]
        if not pts:
            return None
        t0 = time.perf_counter()
        margin = 4.0 * c.sigma + c.resolution
        grid = build_likelihood_grid(np.concatenate(pts), c.resolution, c.sigma, margin,
                                     submap_depth(c))
        ids = np.asarray(members, dtype=np.int64)
        sub = _Submap(grid, ids, poses[ids].copy(),
                      np.array([self._nodes[k].reach for k in members]))
        self._submaps[key] = sub
        while len(self._submaps) > max(1, c.submaps_kept):
            self._submaps.popitem(last=False)
        self.counters.submaps_built += 1
        self.counters.submap_s += time.perf_counter() - t0
        return sub


def closure_batch_sigmas(sigmas, score: float, score_ref: float) -> tuple | None:
    """A closure's sigmas (x [m], y [m], theta [rad]) in the final batch: x max(1, (1 -
    score) / (1 - score_ref)) for its match's score (mean endpoint likelihood, 0..1), so a
    closure is never stiffer than the fixed sigmas; None (the fixed ones) when score_ref is
    0 or the factor is 1."""
    if score_ref <= 0.0 or score_ref >= 1.0:
        return None
    f = (1.0 - float(score)) / (1.0 - score_ref)
    if not f > 1.0:  # (also a score that is not a number: the fixed sigmas)
        return None
    return tuple(float(s) * f for s in sigmas)


def _still_rigid(sub: _Submap, anchor: int, poses: np.ndarray, keep: float) -> bool:
    """Every endpoint of the submap, carried with the anchor node's move since it was
    built, is within `keep` [m] of where the members' current poses [n, 3] put it. A
    member's endpoint at range r moves by at most |dxy| + |dtheta| r under a pose change
    (dxy, dtheta)."""
    now = poses[sub.members]
    if not (now - sub.member_poses).any():
        return True
    if keep <= 0.0:
        return False
    carry = se2.compose(tuple(float(v) for v in poses[anchor]),
                        se2.inverse(sub.built_pose(anchor)))  # build frame -> now
    carried = se2.compose(carry, sub.member_poses)
    d = se2.between(carried, now)
    shift = np.hypot(d[:, 0], d[:, 1]) + np.abs(d[:, 2]) * sub.member_reach
    return bool(shift.max() <= keep)


def _matched_points(points: np.ndarray, c: LoopClosureConfig) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= c.match_range]
    if len(pts) > c.max_points:
        pts = pts[np.linspace(0, len(pts) - 1, c.max_points).astype(np.int64)]
    return pts
