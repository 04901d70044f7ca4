"""The shown map level as one RGBA image for Foxglove's Grid, kept between publications
and redrawn only where tiles changed (occupied black, free white, never observed
transparent)."""

from __future__ import annotations

import numpy as np

from .state import UNKNOWN, ViewState

# an image that must grow grows by this many tiles more on each side that grew: a map
# being explored grows often, and each growth copies the whole image (the published Grid
# is cropped to the tiles drawn: the margin costs no bytes)
MAP_GROW_MARGIN_TILES = 4


def tile_rgba(occupancy: np.ndarray) -> np.ndarray:
    """Occupancy bytes (T x T, state.occupancy_bytes) -> RGBA (T x T x 4): occupied black,
    free white, never observed transparent."""
    rgba = np.empty(occupancy.shape + (4,), dtype=np.uint8)
    gray = (255 - (occupancy.astype(np.uint16) * 255 + 127) // 254).astype(np.uint8)
    rgba[..., 0] = rgba[..., 1] = rgba[..., 2] = gray
    rgba[..., 3] = np.where(occupancy == UNKNOWN, 0, 255)
    return rgba


class MapImage:
    """The shown level as one RGBA image kept between publications: `update` redraws only
    the tiles changed since its last call (a 12-robot map is ~150 tiles, a second brings a
    few dozen), and grows the image when a tile lands outside it; `drawn` is the part the
    drawn tiles cover."""

    def __init__(self):
        self.rgba: np.ndarray | None = None  # rows x cols x 4, row = cell y
        self.tile0 = (0, 0)  # the tile at the image's lower left corner
        self.tile_cells = 0  # cells per tile side
        self.tiles_lo: tuple[int, int] | None = None  # the drawn tiles' bounds (inclusive)
        self.tiles_hi: tuple[int, int] | None = None
        self._after = 0  # state change number drawn up to

    def update(self, state: ViewState) -> bool:
        """Draw the tiles changed since the last update; returns whether any was."""
        tiles = state.tiles_since(self._after)
        if not tiles:
            return False
        t = self.tile_cells = tiles[0].occupancy.shape[0]
        self._fit(tiles, t)
        tx0, ty0 = self.tile0
        for v in tiles:
            r, c = (v.ty - ty0) * t, (v.tx - tx0) * t
            self.rgba[r:r + t, c:c + t] = tile_rgba(v.occupancy)
            self._after = max(self._after, v.changed)
        lo_x, lo_y = min(v.tx for v in tiles), min(v.ty for v in tiles)
        hi_x, hi_y = max(v.tx for v in tiles), max(v.ty for v in tiles)
        if self.tiles_lo is not None:
            lo_x, lo_y = min(lo_x, self.tiles_lo[0]), min(lo_y, self.tiles_lo[1])
            hi_x, hi_y = max(hi_x, self.tiles_hi[0]), max(hi_y, self.tiles_hi[1])
        self.tiles_lo, self.tiles_hi = (lo_x, lo_y), (hi_x, hi_y)
        return True

    def drawn(self) -> tuple[np.ndarray, tuple[int, int]] | None:
        """The image cropped to the drawn tiles (a view) and its lower left tile; None: no
        tile yet."""
        if self.rgba is None:
            return None
        t, (ox, oy) = self.tile_cells, self.tile0
        (lo_x, lo_y), (hi_x, hi_y) = self.tiles_lo, self.tiles_hi
        crop = self.rgba[(lo_y - oy) * t:(hi_y - oy + 1) * t, (lo_x - ox) * t:(hi_x - ox + 1) * t]
        return crop, (lo_x, lo_y)

    def _fit(self, tiles, t: int) -> None:
        """Grow the image (copying what it holds) to cover `tiles` too."""
        lo_x, lo_y = min(v.tx for v in tiles), min(v.ty for v in tiles)
        hi_x, hi_y = max(v.tx for v in tiles), max(v.ty for v in tiles)
        if self.rgba is not None:
            (ox, oy), (rows, cols) = self.tile0, self.rgba.shape[:2]
            if (lo_x >= ox and lo_y >= oy and hi_x < ox + cols // t
                    and hi_y < oy + rows // t):
                return
            m = MAP_GROW_MARGIN_TILES
            old_hi_x, old_hi_y = ox + cols // t - 1, oy + rows // t - 1
            lo_x, lo_y = (ox if lo_x >= ox else lo_x - m), (oy if lo_y >= oy else lo_y - m)
            hi_x = old_hi_x if hi_x <= old_hi_x else hi_x + m
            hi_y = old_hi_y if hi_y <= old_hi_y else hi_y + m
        grown = np.zeros(((hi_y - lo_y + 1) * t, (hi_x - lo_x + 1) * t, 4), dtype=np.uint8)
        if self.rgba is not None:  # zeros: transparent, as a never observed cell
            (ox, oy), (rows, cols) = self.tile0, self.rgba.shape[:2]
            r, c = (oy - lo_y) * t, (ox - lo_x) * t
            grown[r:r + rows, c:c + cols] = self.rgba
        self.rgba, self.tile0 = grown, (lo_x, lo_y)


def map_rgba(state: ViewState, image: MapImage | None = None
             ) -> tuple[np.ndarray, tuple[float, float], float] | None:
    """The shown level's tiles as one RGBA image (rows x cols x 4, row = cell y), its lower
    left corner in the map [m] and its cell size [m]; None: no tile yet. image: the kept
    image to update (None: drawn from scratch)."""
    image = MapImage() if image is None else image
    image.update(state)
    drawn = image.drawn()
    if drawn is None:
        return None
    rgba, (tx0, ty0) = drawn
    cell = state.geometry().cell_size(state.level)
    side = cell * image.tile_cells
    return rgba, (tx0 * side, ty0 * side), cell
