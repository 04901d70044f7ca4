"""The finest tiles again for observers (viewers, recorders) on `view/tiles/0`: every
level-0 tile changed in an OBSERVER_TILE_INTERVAL_S period, at its newest version, in ONE
message (a TileBatch), only while an observer subscribes.

Why: on the agents' keys a busy finest tile comes up to 5 times a second (center.coalesce's
budget, in bursts of 3 after a quiet spell) while a viewer shows one at most every 0.15 s,
and every version there went to each viewer too, over the center's transmit threads and the
viewer's receiving ones, CPU the agents wait for on a busy machine. On a key of its own the
center sends an observer each changed tile's newest version once a period, and nothing at
all while no observer subscribes (the publisher's matching status says whether anyone
does). One put a period, not one a tile:
each put costs the writer ~8 us and wakes the center's transmit and the viewer's receiving
threads (~430 tile puts a second at 12 robots against ~5 batches). Coarse tiles (level >= 1)
already go out at most 5 times a second: an observer of a coarse level takes `map/tile`.

The tiles' bytes are the ones the agents were sent (the writer's TileCache), joined into the
batch (codec.encode_tile_batch): no second encode. Called from the writer thread only, after
a batch's acks: an observer never delays one.
"""

from __future__ import annotations

from collections.abc import Callable

from mrmap.protocol import keys
from mrmap.protocol.codec import MAX_BATCH_TILES, encode_tile_batch

from .coalesce import TileId

# [s] one observer batch per this at most (the coarse tiles' budget): the viewer's page
# shows a changed tile within this plus its path (target 0.5 s)
OBSERVER_TILE_INTERVAL_S = 0.2


class ObserverTiles:
    """publish(payloads): one observer put of these tiles' bytes (center.server's link);
    payload_of(tile): the bytes last published to the agents (None: none); matching():
    whether an observer subscribes now. A period's tiles go out in puts of at most
    max_batch_tiles (a viewer's decoder refuses a TileBatch of more than MAX_BATCH_TILES)."""

    def __init__(self, publish: Callable[[list[bytes]], None],
                 payload_of: Callable[[TileId], bytes | None], matching: Callable[[], bool],
                 interval_s: float = OBSERVER_TILE_INTERVAL_S,
                 max_batch_tiles: int = MAX_BATCH_TILES):
        if not 1 <= max_batch_tiles <= MAX_BATCH_TILES:
            raise ValueError(f"max_batch_tiles {max_batch_tiles}: expected 1..{MAX_BATCH_TILES}")
        self._max_batch_tiles = max_batch_tiles
        self._publish = publish
        self._payload_of = payload_of
        self._matching = matching
        self._interval_s = interval_s
        self._changed: dict[TileId, None] = {}  # finest tiles changed since the last batch
        self._next_batch_at = float("-inf")  # monotonic [s]
        self.published = 0  # tiles put to observers
        self.batches = 0  # observer puts made

    def observed(self) -> bool:
        """Whether an observer subscribes now."""
        return self._matching()

    def after_agents(self, tiles: list[TileId], now: float) -> int:
        """The writer published `tiles` to the agents (now: monotonic [s]): note their finest
        ones and, once a period has passed since the last batch, put every tile noted since
        in one batch; returns how many tiles were put. Asked after the agents' puts, so that
        an observer whose subscription (and then its map query) came before them gets these
        versions too. A tile changed after a quiet period goes out at once; tiles noted
        within a period wait for the first call after it (the writer calls every loop, at
        least every 0.05 s, with or without tiles)."""
        if not self._matching():
            self._changed.clear()  # a new observer queries the map: nothing kept for it
            return 0
        for tile in tiles:
            if tile[0] == 0:
                self._changed[tile] = None
        if not self._changed or now < self._next_batch_at:
            return 0
        payloads = [p for p in map(self._payload_of, self._changed) if p is not None]
        self._changed.clear()
        if not payloads:
            return 0
        step = self._max_batch_tiles
        for k in range(0, len(payloads), step):
            self._publish(payloads[k:k + step])
            self.batches += 1
        self._next_batch_at = now + self._interval_s
        self.published += len(payloads)
        return len(payloads)


def zenoh_observer_tiles(session, fleet: str, payload_of) -> ObserverTiles:
    """ObserverTiles over a Zenoh session: one publisher on `view/tiles/0` (congestion
    control drop, as the agents' tiles), whose matching status says whether an observer
    subscribes."""
    import zenoh

    publisher = session.declare_publisher(keys.view_tiles_key(fleet, 0),
                                          congestion_control=zenoh.CongestionControl.DROP)

    def publish(payloads: list[bytes]) -> None:
        publisher.put(encode_tile_batch(0, payloads))

    return ObserverTiles(publish, payload_of, lambda: publisher.matching_status.matching)
