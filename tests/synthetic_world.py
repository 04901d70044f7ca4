"""A synthetic room for matcher tests and benchmarks: wall segments painted straight into a
TileStore (no RegisterScan), and scans simulated by ray casting the same segments."""

from __future__ import annotations

import math

import numpy as np

from mrmap.mapping.grid import TileStore
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Scan

# An asymmetric room spanning negative and positive coordinates (so tiles with negative
# indices are exercised), with interior walls and a few pillars: (x0, y0, x1, y1) [m].
# Shifted by half a finest cell so the axis-aligned walls run through cell centres: hector's
# map value sits at cell centres, so a wall on a cell border would pull the match by half a
# cell (a property of the map, not of the matcher, which these tests are about).
WALL_OFFSET = 0.025
ROOM_SEGMENTS = WALL_OFFSET + np.array([
    (-4.0, -3.0, 6.0, -3.0), (6.0, -3.0, 6.0, 5.0), (6.0, 5.0, -4.0, 5.0), (-4.0, 5.0, -4.0, -3.0),
    (-1.5, -3.0, -1.5, 0.5), (2.0, 1.7, 6.0, 1.7), (-4.0, 2.3, -2.2, 2.3), (3.1, -1.2, 3.1, -0.1),
    (0.4, 3.3, 1.6, 3.3), (1.6, 3.3, 1.6, 4.1),
    # pillars
    (0.5, -1.0, 0.8, -1.0), (0.8, -1.0, 0.8, -0.7), (0.8, -0.7, 0.5, -0.7), (0.5, -0.7, 0.5, -1.0),
    (4.3, 3.2, 4.6, 3.5), (4.6, 3.5, 4.3, 3.8), (4.3, 3.8, 4.0, 3.5), (4.0, 3.5, 4.3, 3.2),
], dtype=np.float64)

OCCUPIED_LOGODDS = 4.0
FREE_LOGODDS = -2.0


def paint_store(segments: np.ndarray = ROOM_SEGMENTS,
                geometry: TileGeometry | None = None) -> TileStore:
    """A TileStore whose every level has the cells containing a wall occupied and every other
    cell of the segments' bounding box free (log-odds written directly, prob refreshed)."""
    store = TileStore(geometry or TileGeometry())
    g = store.geometry
    x0, y0 = segments[:, [0, 2]].min(), segments[:, [1, 3]].min()
    x1, y1 = segments[:, [0, 2]].max(), segments[:, [1, 3]].max()
    for lv in range(g.levels):
        c = g.cell_size(lv)
        i0, j0 = (int(v) for v in g.world_to_cell(lv, x0, y0))
        i1, j1 = (int(v) for v in g.world_to_cell(lv, x1, y1))
        dense = np.full((j1 - j0 + 1, i1 - i0 + 1), FREE_LOGODDS, dtype=np.float32)
        for sx0, sy0, sx1, sy1 in segments:
            n = max(2, int(math.hypot(sx1 - sx0, sy1 - sy0) / (c * 0.1)) + 1)
            px = np.linspace(sx0, sx1, n)
            py = np.linspace(sy0, sy1, n)
            ci, cj = g.world_to_cell(lv, px, py)
            dense[np.clip(cj - j0, 0, dense.shape[0] - 1),
                  np.clip(ci - i0, 0, dense.shape[1] - 1)] = OCCUPIED_LOGODDS
        _write_dense(store, lv, i0, j0, dense)
    return store


def _write_dense(store: TileStore, lv: int, i0: int, j0: int, dense: np.ndarray) -> None:
    g = store.geometry
    grid = store.level(lv)
    jj, ii = np.mgrid[j0:j0 + dense.shape[0], i0:i0 + dense.shape[1]]
    tx, ty, ci, cj = g.cell_to_tile(ii.ravel(), jj.ravel())
    slots = grid.ensure(tx, ty)
    grid.logodds[slots, cj, ci] = dense.ravel()
    store.mark_touched(lv, np.unique(slots))


def raycast(pose, segments: np.ndarray = ROOM_SEGMENTS, n_beams: int = 541,
            fov: float = math.radians(270.0), range_max: float = 30.0, range_min: float = 0.05,
            noise: float = 0.0, rng: np.random.Generator | None = None,
            stamp: float = 0.0) -> Scan:
    """Simulated scan from pose (x, y, theta): beam k at angle -fov/2 + k*fov/(n-1) (robot
    frame), range to the nearest segment (range_max for no hit), optional Gaussian noise."""
    x, y, t = pose
    angle_min = -fov / 2
    inc = fov / (n_beams - 1)
    ang = t + angle_min + inc * np.arange(n_beams)
    dx, dy = np.cos(ang)[:, None], np.sin(ang)[:, None]
    sx0, sy0 = segments[:, 0][None], segments[:, 1][None]
    ex, ey = (segments[:, 2] - segments[:, 0])[None], (segments[:, 3] - segments[:, 1])[None]
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        qx, qy = sx0 - x, sy0 - y
        r = (qx * ey - qy * ex) / den
        u = (qx * dy - qy * dx) / den
        valid = (np.abs(den) > 1e-12) & (r > 1e-9) & (u >= 0.0) & (u <= 1.0)
    r = np.where(valid, r, np.inf).min(axis=1)
    if noise > 0.0:
        rng = rng or np.random.default_rng(0)
        r = r + rng.normal(0.0, noise, r.shape)
    r = np.where(np.isfinite(r) & (r < range_max), r, range_max)
    return Scan(stamp=stamp, angle_min=angle_min, angle_increment=inc, range_min=range_min,
                range_max=range_max, ranges=r.astype(np.float32))


# poses inside ROOM_SEGMENTS that the matcher tests start from
TRUTHS = [(0.3, 0.2, 0.4), (-2.2, -1.4, -2.0), (3.9, 3.0, 2.9)]


def pose_error(pose, truth) -> tuple[float, float]:
    """(translation error [m], absolute heading error [deg]) of a pose against the truth."""
    dxy = math.hypot(pose[0] - truth[0], pose[1] - truth[1])
    dth = abs((pose[2] - truth[2] + math.pi) % (2 * math.pi) - math.pi)
    return dxy, math.degrees(dth)
