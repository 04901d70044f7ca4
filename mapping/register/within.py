"""RegisterScan written into given tiles only: `register_scan_within` leaves those tiles
exactly as `register_scan` would (the same cells, the same values) and writes no cell outside
the bounding box of their fine cells. Why: the agent's write-back (robot_agent.replica)
re-registers its own scans into the one or few tiles it just installed; the whole scan's
raster was most of its cost (raster_within's docstring says why the result is the same)."""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.messages import Scan

from ..config import RegisterConfig
from ..errors import MappingError
from ..grid import TileStore
from ..matching import kernel_ranges
from . import (
    DEFAULT_PARAMS,
    _allocate_missing,
    _beyond_reach,
    _level_arrays,
    _reach_limit_m,
    _refused,
)
from .apply import _plan_apply
from .masks import _GROW, _MISSING_TILES, _OUT_OF_RANGE
from .raster_within import _raster_scan_within
from .scratch import scan_raster


def tiles_window(geometry, tiles) -> np.ndarray:
    """The bounding box of the fine cells of `tiles` ((level, tx, ty), any levels) as int64
    [column lo, column hi, row lo, row hi], inclusive."""
    t = geometry.tile_size
    lo_x = lo_y = math.inf
    hi_x = hi_y = -math.inf
    for level, tx, ty in tiles:
        span = t << int(level)
        lo_x, hi_x = min(lo_x, tx * span), max(hi_x, (tx + 1) * span - 1)
        lo_y, hi_y = min(lo_y, ty * span), max(hi_y, (ty + 1) * span - 1)
    if lo_x == math.inf:
        raise MappingError("register_scan_within: no tiles given")
    return np.array([lo_x, hi_x, lo_y, hi_y], dtype=np.int64)


def register_scan_within(store: TileStore, pose, scan: Scan, tiles,
                         params: RegisterConfig = DEFAULT_PARAMS) -> None:
    """register_scan(store, pose, scan, params) for the cells of `tiles` ((level, tx, ty))
    and of the other tiles inside their fine cells' bounding box only; pose (x [m], y [m],
    theta [rad], map frame). Refuses what register_scan refuses."""
    raster = scan_raster(store)
    raster.beams(scan)
    raster.use_params(params, None)
    if len(pose) != 3:
        raise MappingError(f"register_scan_within: pose {pose!r} is not (x, y, theta)")
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        raise MappingError(f"register_scan_within: pose {pose!r} is not finite")
    window = tiles_window(store.geometry, tiles)
    ranges = kernel_ranges(scan.ranges)
    limit = _reach_limit_m(store, raster, scan)
    if not (abs(x) < limit and abs(y) < limit):
        raise _beyond_reach(x, y, limit, 0)
    c0 = store.geometry.resolution
    try:
        while True:
            status = _raster_scan_within(x, y, th, ranges, float(scan.range_min),
                                         float(scan.range_max), c0, raster.closed,
                                         raster.params, window, *raster.scan_args(),
                                         *_level_arrays(raster, store.levels))
            if status != _GROW:
                break
            raster.grow()
        if status == _OUT_OF_RANGE:
            raise MappingError(f"register: pose ({x:.6g}, {y:.6g}) m is beyond the grid's "
                               "reach")
        while status == _MISSING_TILES:
            _allocate_missing(store, raster)
            status = _plan_apply(*raster.plan_args(), raster.params,
                                 *_level_arrays(raster, store.levels))
    except Exception as e:
        raise _refused(store, e, 0) from e
    store.map_version += 1
