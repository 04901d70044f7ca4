"""Re-render the tiles a pose-graph optimization moved, from the kept scans at their new poses.

A scan's footprint is the bounding box of its sensor and its beams (hits at their range,
no-hit beams cleared to max_range_clear), taken through its pose. The affected tiles are the
finest-level tiles under the footprints of the moved scans at their old and at their new
poses (the old ones must be erased, the new ones drawn), and on each coarser level the tiles
above them. Every kept scan whose footprint meets an affected coarsest tile is registered, in
node order, into a fresh TileStore, and the affected tiles of every level are copied from it
into the map (a tile the fresh store lacks becomes unknown again). RegisterScan writes
whole scans; rendering into a fresh store and copying only the affected tiles keeps the
other tiles exactly as they are. Each copied tile's version is bumped (`mark_touched`), so it
goes out as a changed tile like any other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrmap.protocol.messages import Scan

from .config import RegisterConfig
from .grid import TileStore
from .register import register_scans


def scan_box(scan: Scan, usable_range: float, max_range_clear: float) -> np.ndarray:
    """The scan's footprint in its own frame: (xmin, ymin, xmax, ymax) [m], sensor included."""
    r = np.asarray(scan.ranges, dtype=np.float64)
    hit = np.isfinite(r) & (r >= scan.range_min) & (r < min(scan.range_max, usable_range))
    reach = np.where(hit, r, max_range_clear)
    reach = np.where(np.isfinite(reach), reach, max_range_clear)
    a = scan.angle_min + scan.angle_increment * np.arange(len(r))
    xs = np.concatenate([[0.0], reach * np.cos(a)])
    ys = np.concatenate([[0.0], reach * np.sin(a)])
    return np.array([xs.min(), ys.min(), xs.max(), ys.max()])


def world_boxes(local_boxes: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Local boxes [n, 4] through poses [n, 3] -> world boxes [n, 4] (the box of the
    rotated box's corners: conservative)."""
    b = np.asarray(local_boxes, dtype=np.float64).reshape(-1, 4)
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    cx = np.stack([b[:, 0], b[:, 2], b[:, 2], b[:, 0]], axis=1)
    cy = np.stack([b[:, 1], b[:, 1], b[:, 3], b[:, 3]], axis=1)
    c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    wx = p[:, 0:1] + c * cx - s * cy
    wy = p[:, 1:2] + s * cx + c * cy
    return np.stack([wx.min(1), wy.min(1), wx.max(1), wy.max(1)], axis=1)


def _tile_spans(boxes: np.ndarray, extent: float):
    """Per box [n, 4] (m), the first and last tile column and row it meets, tiles `extent`
    [m] wide: (tx0, ty0, tx1, ty1) int arrays [n]."""
    b = np.floor(np.asarray(boxes, dtype=np.float64).reshape(-1, 4) / extent).astype(np.int64)
    return b[:, 0], b[:, 1], b[:, 2], b[:, 3]


def box_tiles(boxes: np.ndarray, extent: float) -> set:
    """The (tx, ty) of every tile `extent` [m] wide that one of the boxes [n, 4] (m) meets."""
    out: set = set()
    for x0, y0, x1, y1 in zip(*(a.tolist() for a in _tile_spans(boxes, extent)),
                                  strict=True):
        out.update((tx, ty) for tx in range(x0, x1 + 1) for ty in range(y0, y1 + 1))
    return out


@dataclass(frozen=True)
class RenderBatch:
    """Re-rendered tiles: (level, tx, ty) -> log-odds [tile, tile] (None: the tile becomes
    unknown), and the ids of the kept scans drawn into them. Built off the map (it only
    reads the kept scans), installed by the map's one writer (`install`)."""

    tiles: dict
    drawn: np.ndarray


def rerender(store: TileStore, scans: list[Scan], local_boxes: np.ndarray, poses: np.ndarray,
             moved: np.ndarray, old_poses: np.ndarray, params: RegisterConfig) -> int:
    """Re-render the tiles under the moved scans (ids `moved` into scans/poses, their
    previous poses old_poses [k, 3]); poses [n, 3] are every kept scan's current poses.
    Returns the number of tiles (all levels) rewritten."""
    return install(store, render_moved(store.geometry, scans, local_boxes, poses, moved,
                                       old_poses, params))


def render_moved(geometry, scans: list[Scan], local_boxes: np.ndarray, poses: np.ndarray,
                 moved: np.ndarray, old_poses: np.ndarray, params: RegisterConfig
                 ) -> RenderBatch:
    """The RenderBatch of `rerender` (see the module docstring), for a map of `geometry`."""
    moved = np.asarray(moved, dtype=np.int64)
    if moved.size == 0:
        return RenderBatch({}, np.zeros(0, dtype=np.int64))
    g = geometry
    boxes = world_boxes(local_boxes, poses)
    touched = np.concatenate([boxes[moved], world_boxes(local_boxes[moved], old_poses)])
    fine = box_tiles(touched, g.tile_extent(0))
    top = g.levels - 1
    coarse = {(tx >> top, ty >> top) for tx, ty in fine}
    bx0, by0, bx1, by1 = _tile_spans(boxes, g.tile_extent(top))
    meets = np.zeros(len(boxes), dtype=bool)
    for tx, ty in coarse:
        meets |= (bx0 <= tx) & (tx <= bx1) & (by0 <= ty) & (ty <= by1)
    ids = np.flatnonzero(meets)
    fresh = TileStore(g)
    if ids.size:
        # every tile the drawn footprints reach made first: RegisterScan otherwise stops at
        # each scan that reaches a new tile to have Python create it
        for lv in range(g.levels):
            t = np.array(sorted(box_tiles(boxes[ids], g.tile_extent(lv))), dtype=np.int64)
            fresh.level(lv).ensure(t[:, 0], t[:, 1])
        register_scans(fresh, poses[ids], [scans[k] for k in ids], params)
    tiles = {}
    for lv in range(g.levels):
        grid = fresh.level(lv)
        for tx, ty in {(tx >> lv, ty >> lv) for tx, ty in fine}:
            s = grid.slot(tx, ty)
            # a made tile no scan changed (version 0) is one the fresh render never reached
            written = s >= 0 and grid.versions[s] != 0
            tiles[(lv, tx, ty)] = grid.logodds[s].copy() if written else None
    return RenderBatch(tiles, ids)


def install(store: TileStore, batch: RenderBatch) -> int:
    """Write a RenderBatch into the map (the writer's step): each tile replaced (zeros for
    None, where the map has the tile), its version bumped. Returns the tiles written."""
    slots: dict[int, list[int]] = {}
    for (lv, tx, ty), data in batch.tiles.items():
        grid = store.level(lv)
        d = grid.slot(tx, ty)
        if data is None and d < 0:
            continue
        if d < 0:
            d = grid.ensure_one(tx, ty)
        grid.logodds[d] = 0.0 if data is None else data
        slots.setdefault(lv, []).append(d)
    for lv, ss in slots.items():
        store.mark_touched(lv, ss)
    return sum(len(ss) for ss in slots.values())
