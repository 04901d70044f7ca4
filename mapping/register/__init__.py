"""RegisterScan (paper Eq. 2, first factor): write one laser scan at a known pose into every
level of a TileStore as clamped log-odds updates.

What a scan does to a level (the hector rule: each cell updated at most once per scan):
- a hit (range_min <= r < range_max) puts `logodds_occupied` on the cell
  that holds its end point;
- cells the beams saw through get `logodds_free` once, however many beams crossed them;
- a cell that is both gets only the occupied update ("occupied wins", as hector's
  updateSetOccupied undoes the free mark of the same scan);
- a no-hit beam (r >= range_max; the sensor's usable range is already in range_max, see
  mapping.config.SensorConfig) clears free space up to
  min(r, range_max, max_range_clear); an invalid beam (r < range_min, NaN) does nothing;
  the end cell of a beam is never marked free (the traversed cells are the ones before it);
- values are clamped to [logodds_min, logodds_max]; `prob` is refreshed for the changed
  cells; a tile whose values changed bumps its version once and goes into the dirty set
  (a tile the scan reached whose cells all sat at their clamp is left alone: nothing to
  publish).

How: per scan, at the finest level only, the update is rasterised into a free and an occupied
bit mask over the scan's bounding box (`raster`), the coarse levels are pooled from it
(`pooling`), and the changed cells are written tile by tile (`apply`); all scratch lives in a
ScanRaster in `store.scratch` (`scratch`), shared constants in `masks`. Why: a scan touches
~41,000 cells at level 0 but changes ~250 in a warm map, so the work goes into finding those.
The kernels turn unpredictable branches into selects (each measured: docs/results.md,
"RegisterScan kernels"); their per-cell helpers are inlined by LLVM (masks._HELPER), not by
numba's IR inlining (same machine code, minutes less compile time on a cold start: docs/
results.md), and each kernel compiles for one signature only (no literal arguments, writable
ranges). Results are bit-identical to the byte-mask version it replaced (`python -m
bench.register --compare` checks versions tile by tile).

A pose or scan the grid cannot hold is refused with a RegisterError naming it (the kernels
check their reach before any cell arithmetic; a far-off pose once segfaulted them).
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.messages import Scan

from ..config import RegisterConfig
from ..errors import MappingError
from ..grid import LevelGrid, TileStore
from ..matching import kernel_ranges
from .apply import _plan_apply
from .masks import _GROW, _I_NMISS, _MAX_CELL, _MISSING_TILES, _OUT_OF_RANGE
from .raster import _raster_batch, _raster_scan
from .scratch import DEFAULT_FILL_GAP, ScanRaster, scan_raster

__all__ = ["DEFAULT_FILL_GAP", "DEFAULT_PARAMS", "RegisterError", "ScanRaster", "register_scan",
           "register_scans", "scan_raster"]

DEFAULT_PARAMS = RegisterConfig()


class RegisterError(MappingError):
    """RegisterScan refused scan `index` of a call: the scans before it were written, it and
    the ones after it were not (and the store is consistent)."""

    def __init__(self, message: str, index: int):
        super().__init__(message)
        self.index = index


def register_scan(store: TileStore, pose, scan: Scan,
                  params: RegisterConfig = DEFAULT_PARAMS,
                  fill_gap: float | None = None) -> None:
    """Write `scan` taken at `pose` (x [m], y [m], theta [rad], map frame) into every level of
    `store` (see the module docstring for the update rule). `fill_gap` [m]: adjacent beam end
    points closer than this bound a free triangle; 0 traces every beam on its own (plain
    hector); None: `params.fill_gap` if the config has it, else DEFAULT_FILL_GAP."""
    raster = scan_raster(store)
    raster.beams(scan)
    raster.use_params(params, fill_gap)
    if len(pose) != 3:
        raise MappingError(f"register_scan: pose {pose!r} is not (x, y, theta)")
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        raise MappingError(f"register_scan: pose {pose!r} is not finite")
    ranges = kernel_ranges(scan.ranges)
    limit = _reach_limit_m(store, raster, scan)
    if not (abs(x) < limit and abs(y) < limit):
        raise _beyond_reach(x, y, limit, 0)
    try:
        _register_one(store, raster, x, y, th, ranges, float(scan.range_min),
                      float(scan.range_max))
    except Exception as e:
        raise _refused(store, e, 0) from e
    store.map_version += 1


def register_scans(store: TileStore, poses, scans, params: RegisterConfig = DEFAULT_PARAMS,
                   fill_gap: float | None = None) -> None:
    """register_scan for each (poses[k], scans[k]) in order; poses [n, 3]. Scans that share
    one beam layout go through one numba call."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(scans) != poses.shape[0]:
        raise MappingError(f"register_scans: {poses.shape[0]} poses for {len(scans)} scans")
    if not np.all(np.isfinite(poses)):
        raise MappingError("register_scans: poses contain NaN/inf")
    raster = scan_raster(store)
    raster.use_params(params, fill_gap)
    k = 0
    while k < len(scans):
        s0 = scans[k]
        # run of scans with the same layout
        e = k + 1
        while e < len(scans) and _same_layout(scans[e], s0):
            e += 1
        raster.beams(s0)
        ranges = np.ascontiguousarray(np.stack([s.ranges for s in scans[k:e]]),
                                      dtype=np.float32)
        _check_reach(store, raster, poses[k:e, :2], s0, k)
        try:
            _register_batch(store, raster, poses[k:e], ranges, float(s0.range_min),
                            float(s0.range_max))
        except RegisterError as err:  # scans k .. k + err.index - 1 were written
            store.map_version += err.index
            raise _refused(store, err, k + err.index) from err
        except Exception as err:
            raise _refused(store, err, k) from err
        store.map_version += e - k
        k = e


def _reach_limit_m(store: TileStore, raster: ScanRaster, scan: Scan) -> float:
    """|x|, |y| [m] a sensor must stay below so that no beam of `scan` reaches _MAX_CELL (the
    kernel's own test, in metres, see _raster_scan)."""
    usable, clear = raster.reach_params
    rmax = float(scan.range_max)
    c0 = store.geometry.resolution
    return (_MAX_CELL - max(min(usable, rmax), min(clear, rmax)) / c0 - 2.0) * c0


def _beyond_reach(x: float, y: float, limit: float, index: int) -> RegisterError:
    return RegisterError(f"register: pose ({x:.6g}, {y:.6g}) m is beyond the grid's reach "
                         f"(|x|, |y| < {limit:.3g} m)", index)


def _check_reach(store: TileStore, raster: ScanRaster, xy: np.ndarray, scan: Scan,
                 first: int) -> None:
    """RegisterError for the first sensor position in `xy` [m] whose scan could reach beyond
    _MAX_CELL (the kernel refuses those too: this names it before anything is written)."""
    limit = _reach_limit_m(store, raster, scan)
    if np.abs(xy).max() < limit:  # False for NaN too (NaN is refused earlier)
        return
    far = np.flatnonzero(~(np.abs(xy) < limit).all(axis=1))
    x, y = (float(v) for v in xy[far[0]])
    raise _beyond_reach(x, y, limit, first + int(far[0]))


def _refused(store: TileStore, error: Exception, index: int) -> RegisterError:
    """The RegisterError for a failure while writing scan `index`. The scratch is dropped:
    it may hold the failed scan's masks, which the next scan must not inherit."""
    store.scratch.pop("register", None)
    if isinstance(error, RegisterError):
        return RegisterError(str(error), index)
    return RegisterError(f"register: scan {index} refused ({type(error).__name__}: "
                         f"{str(error)[:200]})", index)


def _same_layout(a: Scan, b: Scan) -> bool:
    return (a.ranges.shape == b.ranges.shape and a.angle_min == b.angle_min
            and a.angle_increment == b.angle_increment and a.range_min == b.range_min
            and a.range_max == b.range_max)


def _level_arrays(raster: ScanRaster, levels: list[LevelGrid]):
    """The store's arrays as kernel arguments, cached until a level reallocates."""
    key = [g.layout for g in levels]
    if key != raster.layout_key:
        raster.level_arrays = (
            tuple(g.index for g in levels),
            np.array([(g.tx0, g.ty0) for g in levels], dtype=np.int64).reshape(-1, 2),
            tuple(g.logodds for g in levels), tuple(g.prob for g in levels),
            tuple(g.versions for g in levels), tuple(g.dirty for g in levels),
            *raster.clamp_states(levels))
        raster.layout_key = key
    return raster.level_arrays


def _register_one(store, raster, x, y, th, ranges, range_min, range_max) -> None:
    c0 = store.geometry.resolution
    while True:
        status = _raster_scan(x, y, th, ranges, range_min, range_max, c0, raster.closed,
                              raster.params, *raster.scan_args(),
                              *_level_arrays(raster, store.levels))
        if status != _GROW:
            break
        raster.grow()
    if status == _OUT_OF_RANGE:
        raise MappingError(f"register: pose ({x:.6g}, {y:.6g}) m is beyond the grid's reach")
    while status == _MISSING_TILES:
        _allocate_missing(store, raster)
        status = _plan_apply(*raster.plan_args(), raster.params,
                             *_level_arrays(raster, store.levels))


def _register_batch(store, raster, poses, ranges, range_min, range_max) -> int:
    """Write the scans in turn; returns how many were written (all, unless it raises: then
    the scans before the failing one, which the caller learns through `_refused`)."""
    c0 = store.geometry.resolution
    k = 0
    try:
        while k < poses.shape[0]:
            k, status = _raster_batch(poses, ranges, k, range_min, range_max, c0,
                                      raster.closed, raster.params, *raster.scan_args(),
                                      *_level_arrays(raster, store.levels))
            if status == _GROW:
                raster.grow()
                continue  # scan k again: nothing of it was written
            if status == _OUT_OF_RANGE:
                raise MappingError(f"register: pose ({poses[k, 0]:.6g}, {poses[k, 1]:.6g}) m "
                                   "is beyond the grid's reach")
            while status == _MISSING_TILES:
                _allocate_missing(store, raster)
                status = _plan_apply(*raster.plan_args(), raster.params,
                                     *_level_arrays(raster, store.levels))
            k += 1
    except Exception as e:
        raise RegisterError(str(e), k) from e
    return k


def _allocate_missing(store: TileStore, raster: ScanRaster) -> None:
    m = raster.missing[: int(raster.info[_I_NMISS])]
    if int(raster.info[_I_NMISS]) > raster.missing.shape[0]:
        # more than the buffer holds: grow it and create nothing yet, so the next plan pass
        # reports every missing tile and the index check below sees them all at once (a
        # refused scan must leave the store as it was)
        raster.missing = np.zeros((2 * int(raster.info[_I_NMISS]), 3), dtype=np.int64)
        raster._scan_args = None
        return
    # a scan misses a few tiles at a time: grouped in plain Python (numpy's masks and
    # reductions cost more than the loop on arrays this small)
    txs: list[list[int]] = [[] for _ in range(store.geometry.levels)]
    tys: list[list[int]] = [[] for _ in range(store.geometry.levels)]
    for lv, tx, ty in m.tolist():  # in the kernel's order: each level's first-seen order
        txs[lv].append(tx)
        tys[lv].append(ty)
    for lv in range(store.geometry.levels):  # every level's index growth checked first
        if txs[lv]:
            store.levels[lv].index_shape_for(min(txs[lv]), min(tys[lv]), max(txs[lv]),
                                             max(tys[lv]))
    for lv in range(store.geometry.levels):
        if txs[lv]:
            store.levels[lv].ensure_few(txs[lv], tys[lv])
