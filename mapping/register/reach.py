"""Which tiles a registration can write, whatever they hold.

RegisterScan's update masks (the free and occupied bits of every level) depend only on the
pose, the scan and the params; the apply writes masked cells only, in the tiles the masks'
row extents overlap (`apply._plan_apply`'s candidates). So the candidates of a scan's last
call are a superset of the tiles that scan at that pose can change in any store of the same
geometry: written into a copy of another map's tile outside them, it leaves the copy as it
was. The agent's write-back (robot_agent.replica) skips such replays.
"""

from __future__ import annotations

import numpy as np

from ..grid import TileStore


class TileReach:
    """The tiles (level, tx, ty) one registration could write: `tile in reach`. Kept as the
    plan's per-level tile window and candidate flags (taking them costs two array copies; a
    set of tuples cost an agent's registration ~4x more, most never asked)."""

    __slots__ = ("_dims", "_flags")

    def __init__(self, dims: list, flags: np.ndarray):
        self._dims = dims  # per level [tx_first, ty_first, ntx, nty]
        self._flags = flags  # [level, by * ntx + kx]: a candidate

    def __contains__(self, tile) -> bool:
        lv, tx, ty = tile
        if not 0 <= lv < len(self._dims):
            return False
        txf, tyf, ntx, nty = self._dims[lv]
        kx, by = tx - txf, ty - tyf
        return 0 <= kx < ntx and 0 <= by < nty and bool(self._flags[lv, by * ntx + kx])

    def tiles(self) -> frozenset:
        """Every tile of the reach."""
        out = []
        for lv, (txf, tyf, ntx, nty) in enumerate(self._dims):
            for k in np.flatnonzero(self._flags[lv, : max(ntx * nty, 0)]).tolist():
                out.append((lv, txf + k % ntx, tyf + k // ntx))
        return frozenset(out)


_NOTHING = TileReach([], np.zeros((0, 0), dtype=bool))


def reached_tiles(store: TileStore) -> TileReach:
    """The tiles the last `register_scan` into `store` could write (its plan's candidates,
    every one existing in `store` after the call); none before any."""
    raster = store.scratch.get("register")
    if raster is None:
        return _NOTHING
    return TileReach(raster.tile_dims.tolist(), raster.tile_slots >= 0)
