"""Start poses and exploring routes for worlds that do not give them.

Routes are planned with A* on the ground-truth grid inflated by the robot's size, between
goals sampled from the not-yet-covered free space ("nearest of a few random unexplored
cells"), deterministically from (seed, robot index). Robot k's plan may depend on robots
0..k-1 (it prefers what they do not cover) but never on how many robots follow.
Generated fleets are memoised on disk (routecache): 12 robots of office_maze took 3.5-4.5 s
of A* in every process of a run; a memo hit takes ~2 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mrmap.protocol import mapserver

from .errors import RouteError
from .routecache import load_specs, store_specs

PLAN_RESOLUTION = 0.1  # [m]
MIN_CLEARANCE = 0.5  # from a route cell centre to the nearest non-free cell centre [m]
PREFERRED_CLEARANCE = 1.0  # routes keep to the middle of passages up to this [m]
COVER_RADIUS = 3.0  # a route point "covers" free cells this close [m]
ROUTE_LENGTH = 250.0  # target length of a generated route [m]
START_SEPARATION = 1.2  # between start poses [m]
GOAL_CANDIDATES = 24


@dataclass(frozen=True, eq=False)
class PlanGrid:
    """The planning grid: traversal cost per cell (inf = blocked), origin [m], resolution."""

    cost: np.ndarray
    ok: np.ndarray
    component: np.ndarray
    origin: tuple[float, float]
    res: float

    def to_cell(self, xy) -> tuple[int, int]:
        return (int(math.floor((xy[1] - self.origin[1]) / self.res)),
                int(math.floor((xy[0] - self.origin[0]) / self.res)))

    def to_xy(self, rc) -> np.ndarray:
        rc = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        return np.stack([self.origin[0] + (rc[:, 1] + 0.5) * self.res,
                         self.origin[1] + (rc[:, 0] + 0.5) * self.res], axis=1)


def plan_grid(world) -> PlanGrid:
    """The world's planning grid (cached on the world)."""
    key = ("plan", PLAN_RESOLUTION)
    if key in world._cache:
        return world._cache[key]
    from .gridtools import clearance, flood_fill  # the planner's kernels: numba on first use

    trinary, origin = world.truth_trinary(PLAN_RESOLUTION)
    clr = clearance(trinary != mapserver.FREE, PLAN_RESOLUTION)
    ok = clr >= MIN_CLEARANCE
    cost = np.where(ok, 1.0 + 4.0 * np.clip(1.0 - clr / PREFERRED_CLEARANCE, 0.0, 1.0), np.inf)
    seeds = [_cell(origin, r.start_pose) for r in world.robots]
    seeds = [s for s in seeds if _inside(ok, s) and ok[s]]
    component = flood_fill(ok, seeds) if seeds else _largest_component(ok)
    grid = PlanGrid(cost, ok, component, origin, PLAN_RESOLUTION)
    world._cache[key] = grid
    return grid


def plan_path(grid: PlanGrid, start_xy, goal_xy) -> np.ndarray:
    """Waypoints [k, 2] [m] of a collision-free path from start to goal (the goal last, the
    start not included); empty if there is none. A start or goal too close to a wall is
    moved to the nearest cell with enough clearance (within 1 m)."""
    from .gridtools import astar, simplify_path

    a = _nearest_ok(grid, grid.to_cell(start_xy))
    b = _nearest_ok(grid, grid.to_cell(goal_xy))
    if a is None or b is None:
        return np.zeros((0, 2))
    cells = astar(grid.cost, a, b)
    if len(cells) < 2:
        return np.zeros((0, 2))
    path = grid.to_xy(simplify_path(grid.ok, cells))[1:]
    path[-1] = goal_xy
    return path


def _nearest_ok(grid, rc, radius_m: float = 1.0):
    rows, cols = grid.ok.shape
    rad = int(radius_m / grid.res)
    r, c = rc
    r0, r1 = max(0, r - rad), min(rows, r + rad + 1)
    c0, c1 = max(0, c - rad), min(cols, c + rad + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    rr, cc = np.nonzero(grid.component[r0:r1, c0:c1])
    if not len(rr):
        return None
    k = int(np.argmin((rr + r0 - r) ** 2 + (cc + c0 - c) ** 2))
    return (int(rr[k] + r0), int(cc[k] + c0))


def generate_robots(world, n: int, seed: int) -> list:
    """See World.default_robots."""
    if n < 0:
        raise RouteError(f"number of robots must be >= 0, got {n}")
    given = list(world.robots[:n])
    if len(given) == n:
        return given
    memo = load_specs(world, seed, n)
    if memo is not None:
        return memo
    specs = _plan_robots(world, n, seed, given)
    store_specs(world, seed, specs)
    return specs


def _plan_robots(world, n: int, seed: int, given: list) -> list:
    from .world import RobotSpec

    grid = plan_grid(world)
    if not grid.component.any():
        raise RouteError(f"world {world.name}: no free space wide enough for a robot")
    covered = np.zeros(grid.ok.shape, dtype=bool)
    for spec in given:
        _cover(grid, covered, np.vstack([spec.start_pose[:2], spec.route.reshape(-1, 2)]))
    specs = list(given)
    for k in range(len(given), n):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, k, 0x5EED])
        start_rc = _sample_start(grid, rng, [s.start_pose for s in specs])
        route = _explore(grid, rng, start_rc, covered)
        start_xy = grid.to_xy(start_rc)[0]
        first = route[1] if len(route) > 1 else start_xy + (1.0, 0.0)
        theta = math.atan2(first[1] - start_xy[1], first[0] - start_xy[0])
        specs.append(RobotSpec(f"r{k}", (float(start_xy[0]), float(start_xy[1]), theta),
                               route[1:] if len(route) > 1 else route))
    return specs


def _sample_start(grid, rng, earlier):
    rows, cols = np.nonzero(grid.component)
    order = rng.permutation(len(rows))
    xy = grid.to_xy(np.stack([rows, cols], axis=1))
    for i in order[:5000]:
        if all(math.hypot(xy[i, 0] - p[0], xy[i, 1] - p[1]) >= START_SEPARATION for p in earlier):
            return (int(rows[i]), int(cols[i]))
    raise RouteError("no free start pose at least "
                     f"{START_SEPARATION} m away from the other robots' starts")


def _explore(grid, rng, start_rc, covered):
    # covered: what earlier robots cover (updated with this robot's route for later robots);
    # own: what this robot covers. Once the others' leftovers are done, cover the rest again.
    from .gridtools import astar, simplify_path

    here = start_rc
    cells = [np.array([start_rc])]
    own = np.zeros(covered.shape, dtype=bool)
    length = 0.0
    target = ROUTE_LENGTH / grid.res
    for _ in range(200):
        if length >= target:
            break
        rows, cols = np.nonzero(grid.component & ~covered & ~own)
        if len(rows) == 0:
            rows, cols = np.nonzero(grid.component & ~own)
        if len(rows) == 0:
            break
        pick = rng.choice(len(rows), size=min(GOAL_CANDIDATES, len(rows)), replace=False)
        d = np.hypot(rows[pick] - here[0], cols[pick] - here[1])
        goal = (int(rows[pick[np.argmin(d)]]), int(cols[pick[np.argmin(d)]]))
        path = astar(grid.cost, here, goal)
        if len(path) < 2:
            own[goal] = True  # unreachable at this resolution: never pick it again
            continue
        path = simplify_path(grid.ok, path)
        _cover(grid, own, grid.to_xy(path), dense=True)
        cells.append(path[1:])
        length += float(np.hypot(*np.diff(path, axis=0).T).sum())
        here = goal
    covered |= own
    return grid.to_xy(np.concatenate(cells, axis=0))


def _cover(grid, covered, points_xy, dense=True):
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if dense and len(pts) > 1:
        dense_pts = [pts[:1]]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            n = max(1, int(np.hypot(*(b - a)) / 0.5))
            dense_pts.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
        pts = np.concatenate(dense_pts)
    rad = int(COVER_RADIUS / grid.res)
    dr, dc = np.mgrid[-rad:rad + 1, -rad:rad + 1]
    disk = dr**2 + dc**2 <= rad**2
    rows, cols = covered.shape
    for x, y in pts:
        r, c = grid.to_cell((x, y))
        r0, r1 = max(0, r - rad), min(rows, r + rad + 1)
        c0, c1 = max(0, c - rad), min(cols, c + rad + 1)
        if r0 >= r1 or c0 >= c1:
            continue
        covered[r0:r1, c0:c1] |= disk[r0 - r + rad:r1 - r + rad, c0 - c + rad:c1 - c + rad]


def _largest_component(ok):
    from .gridtools import flood_fill

    best = np.zeros(ok.shape, dtype=bool)
    left = ok.copy()
    for _ in range(500):
        if left.sum() <= best.sum():
            break
        r, c = np.unravel_index(np.argmax(left), left.shape)
        comp = flood_fill(ok, [(r, c)])
        left &= ~comp
        if comp.sum() > best.sum():
            best = comp
    return best


def _cell(origin, pose):
    return (int(math.floor((pose[1] - origin[1]) / PLAN_RESOLUTION)),
            int(math.floor((pose[0] - origin[0]) / PLAN_RESOLUTION)))


def _inside(ok, rc):
    return 0 <= rc[0] < ok.shape[0] and 0 <= rc[1] < ok.shape[1]
