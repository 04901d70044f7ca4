"""The agent's local replica of the shared map: a TileStore fed by the initial map query and
the tile subscription. Zenoh callbacks only decode and enqueue (`on_tile_sample`); the
matching thread installs queued tiles between scans (`apply_pending`)."""

from __future__ import annotations

import logging
import queue

from mapping.errors import MappingError
from mapping.grid import TileStore
from protocol.codec import decode
from protocol.errors import DecodeError, KeyExprError
from protocol.keys import KeyKind, parse_key
from protocol.messages import Tile

log = logging.getLogger("mrmap.agent")


class MapReplica:
    def __init__(self, store: TileStore):
        self.store = store
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.received = 0
        self.refused = 0

    def on_tile_sample(self, key: str, payload: bytes) -> None:
        """Zenoh thread: decode a tile sample and queue it (anything else is ignored)."""
        try:
            if parse_key(key).kind is not KeyKind.TILE:
                return
            tile = decode(payload, expected_type=Tile)
        except (DecodeError, KeyExprError) as e:
            self.refused += 1
            log.warning("refused tile on %s: %s", key, e)
            return
        self._inbox.put(tile)

    def apply_pending(self) -> int:
        """Install every queued tile that is newer than ours; returns how many were new."""
        applied = 0
        while True:
            try:
                tile = self._inbox.get_nowait()
            except queue.Empty:
                return applied
            self.received += 1
            try:
                applied += self.store.put_tile(tile.level, tile.tx, tile.ty, tile.data,
                                               tile.version)
            except (MappingError, IndexError) as e:
                self.refused += 1
                log.warning("refused tile (%d, %d, %d): %s", tile.level, tile.tx, tile.ty, e)

    def summary(self) -> dict:
        """Tile count and the sum of tile versions (what "the whole map" is compared by)."""
        tiles = self.store.all_tiles()
        versions = sum(self.store.tile(*t)[1] for t in tiles)
        return {"tiles": len(tiles), "version_sum": int(versions)}
