"""The agent's local replica of the shared map: a TileStore fed by the initial map query and
the tile subscription. The subscription's samples wait in a Zenoh channel (Rust side: Zenoh's
threads never take the GIL for them) until the matching thread drains it between scans
(`apply_pending`): the newest sample of each tile is decoded and installed, older ones are
skipped. Query replies go through `on_tile_sample` (decode + enqueue).

Measured with 12 agents at 40 Hz on the shared 2-core machine (~300-400 tiles/s reach every
agent, ~10 per scan): with per-tile Python callbacks the tiles cost each agent ~0.84 ms CPU
per scan (callbacks 39 us/tile + apply_pending 0.46 ms) and apply_pending 4.9 ms of wall time
per scan (max 1.9 s, GIL contention with matching); drained from the channel, 0.67 ms CPU
(decode + install) per scan, 3.8 ms wall (max 0.8 s) under the same kind of load."""

from __future__ import annotations

import logging
import queue
import time

from mapping.errors import MappingError
from mapping.grid import TileStore
from mapping.register import register_scan
from protocol.codec import decode
from protocol.errors import DecodeError, KeyExprError
from protocol.keys import KeyKind, parse_key
from protocol.messages import Tile

log = logging.getLogger("mrmap.agent")


# a coarse tile (level >= 1) from the channel is installed at most this often [s]: each covers
# 4x / 16x the area of a finest one, so nearly every registration changes it and the center
# republishes it at its full rate; matching only starts from coarse levels (Hector refines on
# level 0), so a coarse tile up to this much older costs nothing and saves ~half the installs
COARSE_TILE_PERIOD_S = 0.2


class MapReplica:
    def __init__(self, store: TileStore, channel=None,
                 coarse_period_s: float = COARSE_TILE_PERIOD_S):
        """channel: a Zenoh subscriber on the tile keys with a channel handler (`try_recv`),
        or None (tiles only through on_tile_sample). coarse_period_s: see
        COARSE_TILE_PERIOD_S (0: install every tile at once)."""
        self.store = store
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._channel = channel
        self._coarse_period_s = float(coarse_period_s)
        self._held: dict = {}  # key -> newest channel sample of a coarse tile not yet due
        self._due: dict[str, float] = {}  # key -> monotonic time its next install may be
        # per tile, the newest version the center sent: what "newer" means for a received
        # tile (the store's own versions also move with local registrations, see register)
        self._center_versions: dict[tuple[int, int, int], int] = {}
        self.received = 0
        self.refused = 0
        self.superseded = 0  # channel samples skipped: a newer one of the tile came with them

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

    def drain_channel(self) -> None:
        """Move the channel's samples to the inbox, decoding only each tile's newest (one
        publisher, the center, so the last sample of a key is its newest version)."""
        if self._channel is None:
            return
        latest = self._held
        while (sample := self._channel.try_recv()) is not None:
            key = str(sample.key_expr)
            self.superseded += key in latest
            latest[key] = sample
        self._held = {}
        now = time.monotonic()
        for key, sample in latest.items():
            if self._coarse_period_s > 0 and _coarse(key):
                if now < self._due.get(key, 0.0):
                    self._held[key] = sample  # installed once due (or superseded before)
                    continue
                self._due[key] = now + self._coarse_period_s
            self.on_tile_sample(key, sample.payload.to_bytes())

    def apply_pending(self) -> int:
        """Install every queued tile that is newer than ours; returns how many were new."""
        self.drain_channel()
        applied = 0
        while True:
            try:
                tile = self._inbox.get_nowait()
            except queue.Empty:
                return applied
            self.received += 1
            try:
                applied += self._install(tile)
            except (MappingError, IndexError) as e:
                self.refused += 1
                log.warning("refused tile (%d, %d, %d): %s", tile.level, tile.tx, tile.ty, e)

    def _install(self, tile: Tile) -> bool:
        """Install a tile newer than the center's last one: it replaces whatever the local
        registrations wrote there (the center's tile holds them once it has applied them).
        The store's version still only grows, so caches keyed on it see the change."""
        key = (tile.level, tile.tx, tile.ty)
        if tile.version <= self._center_versions.get(key, -1):
            return False
        grid = self.store.levels[tile.level]
        slot = grid.slot(tile.tx, tile.ty)
        local = int(grid.versions[slot]) if slot >= 0 else -1
        self.store.put_tile(tile.level, tile.tx, tile.ty, tile.data, max(tile.version, local + 1))
        self._center_versions[key] = tile.version
        return True

    def register(self, pose, scan, params) -> None:
        """Write this robot's own registration into the replica at once (RegisterScan, as
        the center will): the robot keeps localizing against its newest scans before the
        center's tiles come back, and through a partition, when they do not come at all
        (measured: a robot partitioned for 60 s drifted off the map 4 s in without it)."""
        register_scan(self.store, pose, scan, params)

    @property
    def held(self) -> int:
        """Coarse tiles received but not installed yet (see COARSE_TILE_PERIOD_S)."""
        return len(self._held)

    def summary(self) -> dict:
        """Tile count and the sum of tile versions received from the center (what "the
        whole map" is compared by)."""
        return {"tiles": len(self._center_versions),
                "version_sum": int(sum(self._center_versions.values()))}


def _coarse(key: str) -> bool:
    """A tile key (`.../map/tile/<level>/<tx>/<ty>`) of level >= 1."""
    level = key.rsplit("/", 3)[-3] if key.count("/") >= 3 else ""
    return level.isdigit() and level != "0"
