"""World <-> (level, tile, cell) conversion: the one owner of the grid's axis convention.

Axes: x right, y up, metres, origin of the grid at world (0, 0). Level l has cells of
``resolution * 2**l`` metres. Cell (i, j) of a level covers
``[i*c, (i+1)*c) x [j*c, (j+1)*c)`` with ``c`` its cell size; its centre is at
``((i+0.5)*c, (j+0.5)*c)``. Cell indices are unbounded signed integers. Tile (tx, ty) of a
level holds cells ``i in [tx*T, (tx+1)*T)``, ``j in [ty*T, (ty+1)*T)`` with T = tile_size;
inside a tile, arrays are indexed ``[j - ty*T, i - tx*T]`` (row = y, column = x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ProtocolError


@dataclass(frozen=True)
class TileGeometry:
    resolution: float = 0.05  # finest cell size [m]
    levels: int = 3
    tile_size: int = 64  # cells per tile side, at every level

    def __post_init__(self):
        if not (isinstance(self.resolution, float | int) and math.isfinite(self.resolution)
                and 1e-4 <= self.resolution <= 10.0):
            raise ProtocolError(f"geometry: resolution {self.resolution!r} not in [1e-4, 10] m")
        if not (isinstance(self.levels, int) and 1 <= self.levels <= 8):
            raise ProtocolError(f"geometry: levels {self.levels!r} not in [1, 8]")
        if not (isinstance(self.tile_size, int) and 8 <= self.tile_size <= 1024):
            raise ProtocolError(f"geometry: tile_size {self.tile_size!r} not in [8, 1024]")

    def cell_size(self, level: int) -> float:
        """Cell side of a level [m]."""
        self._check_level(level)
        return self.resolution * (1 << level)

    def tile_extent(self, level: int) -> float:
        """Tile side of a level [m]."""
        return self.cell_size(level) * self.tile_size

    def world_to_cell(self, level: int, x, y):
        """World point(s) [m] -> integer cell index (i, j) at a level (floor)."""
        c = self.cell_size(level)
        return (np.floor(np.asarray(x, dtype=np.float64) / c).astype(np.int64),
                np.floor(np.asarray(y, dtype=np.float64) / c).astype(np.int64))

    def cell_center(self, level: int, i, j):
        """Cell index -> world coordinates of its centre [m]."""
        c = self.cell_size(level)
        ci = (np.asarray(i, dtype=np.float64) + 0.5) * c
        cj = (np.asarray(j, dtype=np.float64) + 0.5) * c
        return ci, cj

    def cell_to_tile(self, i, j):
        """Cell index -> (tx, ty, ci, cj): the tile and the column/row inside it."""
        t = self.tile_size
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        tx, ci = np.divmod(i, t)
        ty, cj = np.divmod(j, t)
        return tx, ty, ci, cj

    def world_to_tile(self, level: int, x, y):
        """World point(s) -> (tx, ty) of the tile that contains them at a level."""
        i, j = self.world_to_cell(level, x, y)
        tx, ty, _, _ = self.cell_to_tile(i, j)
        return tx, ty

    def tile_origin(self, level: int, tx: int, ty: int) -> tuple[float, float]:
        """World coordinates [m] of a tile's lower-left corner."""
        e = self.tile_extent(level)
        return tx * e, ty * e

    def tiles_within(self, x: float, y: float, radius_m: float,
                     margin_tiles: int = 0) -> list[tuple[int, int, int]]:
        """Every (level, tx, ty), on every level, whose square comes within radius_m [m] of
        the point (x, y) [m], and the tiles within margin_tiles (tile steps, diagonals too)
        of those; sorted."""
        out: set[tuple[int, int, int]] = set()
        m = int(margin_tiles)
        for lv in range(self.levels):
            e = self.tile_extent(lv)
            x0, x1 = math.floor((x - radius_m) / e), math.floor((x + radius_m) / e)
            y0, y1 = math.floor((y - radius_m) / e), math.floor((y + radius_m) / e)
            for tx in range(x0, x1 + 1):
                dx = max(tx * e - x, 0.0, x - (tx + 1) * e)
                for ty in range(y0, y1 + 1):
                    dy = max(ty * e - y, 0.0, y - (ty + 1) * e)
                    if dx * dx + dy * dy <= radius_m * radius_m:
                        out.update((lv, tx + i, ty + j) for i in range(-m, m + 1)
                                   for j in range(-m, m + 1))
        return sorted(out)

    def contains(self, level: int, tx: int, ty: int, x: float, y: float) -> bool:
        """Whether world point (x, y) lies in tile (tx, ty) of a level."""
        ttx, tty = self.world_to_tile(level, x, y)
        return int(ttx) == tx and int(tty) == ty

    def _check_level(self, level: int) -> None:
        if not (0 <= level < self.levels):
            raise ProtocolError(f"geometry: level {level!r} not in [0, {self.levels})")
