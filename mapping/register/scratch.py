"""ScanRaster: RegisterScan's reusable scratch for one store geometry (masks, extents,
crossings, tile plan, clamp bits, cached beam directions), kept in `store.scratch` so that no
call allocates. Not thread-safe: one per writer."""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.messages import Scan

from ..config import RegisterConfig
from ..errors import MappingError
from ..grid import LevelGrid, TileStore
from .masks import (
    _B_COS,
    _B_INV_CHORD,
    _B_SIN,
    _EMPTY,
    _I_COUNT,
    _I_H,
    _I_NEED_CROSS,
    _I_NEED_MASK,
    _I_TOUCHED,
    _I_W,
    _INFO_SIZE,
    _MAX_MASK_CELLS,
)

DEFAULT_FILL_GAP = 0.1  # [m] adjacent beam end points closer than this bound a free triangle


class ScanRaster:
    """Reusable scratch of RegisterScan for one store geometry: the per-level update masks,
    their row extents, polygon vertices and crossings, per-tile plan, and the cached beam
    directions of the last scan layout. Not thread-safe: one per writer."""

    def __init__(self, n_levels: int, tile_size: int, mask_cells: int = 1 << 16,
                 rows: int = 512, crossings: int = 8192, tiles: int = 256):
        self.n_levels = n_levels
        self.tile_size = tile_size
        self.info = np.zeros(_INFO_SIZE, dtype=np.int64)
        self._beams_key = None
        self.beam = np.zeros((7, 0))  # rows _B_*: per beam of the layout, then per scan
        self._params_key = None
        self._params_arg = self._fill_gap_arg = None  # the arguments of the last use_params
        self.params = np.zeros(7)
        self.reach_params = (0.0, 0.0)
        self.missing = np.zeros((64, 3), dtype=np.int64)
        # prob refreshes queued by the apply: flat index, new log-odds, new prob
        self.prob_queue = np.zeros((3, 2048), dtype=np.float64)
        self._alloc(mask_cells, rows, crossings, tiles)
        self.layout_key = None
        self.level_arrays = None
        self.closed = False
        self._scan_args = None
        # per level, per slot: the clamp bits of every 64-cell segment of every tile row
        # ([slot, row, segment, 0]: cells at logodds_min, [..., 1]: at logodds_max), valid
        # while state_versions[slot] == the tile's version
        self.states: list[np.ndarray] = []
        self.state_versions: list[np.ndarray] = []

    def _alloc(self, mask_cells: int, rows: int, crossings: int, tiles: int) -> None:
        L = self.n_levels
        self.mask_cells = mask_cells
        # level l masks are (h >> l) x (w >> l) bits of the fine bbox, one row of words per
        # mask row (plus a spare word): a free and an occupied bit per cell; one array per
        # kind, a row per level, all of the level-0 size (fewer kernel arguments: ~35 ns of
        # dispatch each)
        words = mask_cells // 64 + 2 * rows + 16
        self.free_bits = np.zeros((L, words), dtype=np.uint64)
        self.occ_bits = np.zeros((L, words), dtype=np.uint64)
        # rows 0, 1: a row's folded words (_pool_fold); rows 0..3: the apply's word list
        self.pool_tmp = np.zeros((4, words), dtype=np.uint64)
        # [row, 0] first written column, [row, 1] last (empty: first > last)
        self.extents = np.stack([_empty_extents(max(rows, 4)) for _ in range(L)])
        self.row_start = np.zeros(rows + 2, dtype=np.int64)  # crossings per row (CSR)
        self.cross_x = np.zeros(crossings, dtype=np.float64)
        self.cross_dir = np.zeros(crossings, dtype=np.int8)
        self.cross_tmp_x = np.zeros(crossings, dtype=np.float64)  # in edge order
        self.cross_tmp_row = np.zeros(crossings, dtype=np.int64)  # 2 * row + (1 if upward)
        self.tile_slots = np.zeros((L, tiles), dtype=np.int64)
        self.tile_changed = np.zeros((L, tiles), dtype=np.uint8)
        self.tile_dims = np.zeros((L, 4), dtype=np.int64)  # tx_first, ty_first, ntx, nty
        self._scan_args = None

    def scan_args(self) -> tuple:
        """The scratch arrays in the order of _raster_scan's parameters."""
        if self._scan_args is None:
            self._scan_args = (self.beam, self.row_start, self.cross_x, self.cross_dir,
                               self.cross_tmp_x, self.cross_tmp_row) + self.plan_args()
        return self._scan_args

    def plan_args(self) -> tuple:
        """The scratch arrays in the order of _plan_apply's first parameters."""
        return (self.free_bits, self.occ_bits, self.extents, self.tile_slots,
                self.tile_changed, self.tile_dims, self.missing, self.prob_queue, self.info,
                self.pool_tmp)

    def grow(self) -> None:
        """Enlarge the buffers the last kernel call found too small (info[_I_NEED_*])."""
        need_mask = int(self.info[_I_NEED_MASK])
        need_cross = int(self.info[_I_NEED_CROSS])
        h = int(self.info[_I_H])
        if need_mask > _MAX_MASK_CELLS:
            raise MappingError(f"register: a scan spanning {need_mask} cells is more than "
                               f"{_MAX_MASK_CELLS} (ranges too long for the resolution)")
        mask_cells = max(self.mask_cells, 2 * need_mask)
        rows = max(self.row_start.size - 2, 2 * h)
        cross = max(self.cross_x.size, 2 * need_cross)
        t = self.tile_size
        tiles = max(self.tile_slots.shape[1],
                    4 * ((int(self.info[_I_W]) // t + 2) * (h // t + 2)))
        self._alloc(mask_cells, rows, cross, tiles)

    def count_cells(self, on: bool = True) -> None:
        """Have the kernels count the cells each scan changes (statistics; costs a little)."""
        self.info[_I_COUNT] = int(on)

    def cells_changed(self) -> np.ndarray:
        """Cells changed by the last scan, per level (only while count_cells is on)."""
        return self.info[_I_TOUCHED:_I_TOUCHED + self.n_levels].copy()

    def beams(self, scan: Scan) -> None:
        """Cache cos/sin of the beam angles (sensor frame) for this scan layout."""
        n = int(scan.ranges.shape[0])
        last = self._beams_key
        if last is not None and n == last[0] and scan.angle_min == last[1] \
                and scan.angle_increment == last[2]:
            return
        key = (n, float(scan.angle_min), float(scan.angle_increment))
        if key != self._beams_key:
            a = key[1] + key[2] * np.arange(n, dtype=np.float64)
            # per scan: end points [cells], beam lengths [cells], reach of the triangle of
            # pair (k, k+1) [cells]
            self.beam = np.zeros((7, n))
            cos_a, sin_a = np.cos(a), np.sin(a)
            self.beam[_B_COS], self.beam[_B_SIN] = cos_a, sin_a
            # 1 / |d_k+1 - d_k| (unit beam directions): range per unit of gap between rays
            chord = np.hypot(np.roll(cos_a, -1) - cos_a, np.roll(sin_a, -1) - sin_a)
            self.beam[_B_INV_CHORD] = np.where(chord > 1e-12,
                                               1.0 / np.maximum(chord, 1e-12), 0.0)
            self._beams_key = key
            self._scan_args = None
            self.closed = n * abs(key[2]) >= 2.0 * math.pi - 0.5 * abs(key[2])

    def clamp_states(self, levels: list[LevelGrid]) -> tuple[tuple, tuple]:
        """The per-level clamp bits, grown to the levels' slot capacity (contents kept)."""
        t = self.tile_size
        segments = (t + 63) // 64
        for lv, g in enumerate(levels):
            cap = g.logodds.shape[0]
            if lv == len(self.states):
                self.states.append(np.zeros((0, t, segments, 2), dtype=np.uint64))
                self.state_versions.append(np.zeros(0, dtype=np.int64))
            old, old_ver = self.states[lv], self.state_versions[lv]
            if old.shape[0] < cap:
                st = np.zeros((cap, t, segments, 2), dtype=np.uint64)
                ver = np.full(cap, -1, dtype=np.int64)  # -1: not computed yet
                st[: old.shape[0]] = old
                ver[: old.shape[0]] = old_ver
                self.states[lv], self.state_versions[lv] = st, ver
        return tuple(self.states), tuple(self.state_versions)

    def use_params(self, params: RegisterConfig, fill_gap: float | None) -> None:
        """set_params(params, fill_gap resolved as register_scan documents), skipped when
        called with the very objects of the last call (the per-scan fast path)."""
        if params is self._params_arg and fill_gap is self._fill_gap_arg:
            return
        self.set_params(params, _fill_gap(params, fill_gap))
        self._params_arg, self._fill_gap_arg = params, fill_gap

    def set_params(self, params: RegisterConfig, fill_gap: float) -> None:
        key = (params, fill_gap)
        if key != self._params_key:
            if not params.logodds_min <= 0.0 <= params.logodds_max:
                raise MappingError("register: need logodds_min <= 0 <= logodds_max, got "
                                   f"[{params.logodds_min}, {params.logodds_max}]")
            self.params = np.array([params.logodds_free, params.logodds_occupied,
                                    params.logodds_min, params.logodds_max,
                                    params.max_range_clear, params.usable_range, fill_gap],
                                   dtype=np.float64)
            self._params_key = key
            # (usable_range, max_range_clear) [m] as floats: RegisterScan's reach check
            self.reach_params = (float(params.usable_range), float(params.max_range_clear))
            for ver in self.state_versions:  # clamp bits are relative to the clamps
                ver[:] = -1


def _empty_extents(rows: int) -> np.ndarray:
    e = np.empty((rows, 2), dtype=np.int64)
    e[:, 0] = _EMPTY
    e[:, 1] = -1
    return e


def scan_raster(store: TileStore) -> ScanRaster:
    """The store's RegisterScan scratch (created on first use)."""
    r = store.scratch.get("register")
    if r is None:
        g = store.geometry
        r = store.scratch["register"] = ScanRaster(g.levels, g.tile_size)
    return r


def _fill_gap(params: RegisterConfig, fill_gap: float | None) -> float:
    if fill_gap is None:
        fill_gap = getattr(params, "fill_gap", DEFAULT_FILL_GAP)
    fill_gap = float(fill_gap)
    if not (math.isfinite(fill_gap) and fill_gap >= 0.0):
        raise MappingError(f"register: fill_gap {fill_gap!r} must be a finite value >= 0 [m]")
    return fill_gap
