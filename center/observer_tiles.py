"""The finest tiles again for observers (viewers, recorders) on `view/tile/0/<tx>/<ty>`, each
at most every OBSERVER_TILE_INTERVAL_S, only while one subscribes.

Why: the agents get a busy finest tile up to 20 times a second (their latency), while a
viewer shows one at most every 0.15 s; on the agents' keys every version also went to each
viewer, over the center's transmit threads and the viewer's receiving ones, CPU the agents
wait for on a busy machine. On keys of its own the center sends an observer each tile's
newest version at the observer's rate (its latest state always goes out: the coalescer), and
nothing at all while no observer subscribes (one publisher on the wildcard key, whose
matching status says whether anyone does). Coarse tiles (level >= 1) already go out at most
5 times a second: an observer of a coarse level takes `map/tile`.

The payload is the one the agents were sent (the writer's TileCache): no second encode.
Called from the writer thread only, after a batch's acks: an observer never delays one.
"""

from __future__ import annotations

from collections.abc import Callable

from mrmap.protocol import keys

from .coalesce import TileCoalescer, TileId

# [s] one observer publication of a finest tile per this at most (the coarse tiles' budget):
# the viewer's page shows a changed tile within this plus its path (target 0.5 s)
OBSERVER_TILE_INTERVAL_S = 0.2


class ObserverTiles:
    """publish(tile, payload): the observer put (center.server's link); payload_of(tile): the
    bytes last published to the agents (None: none); matching(): whether an observer
    subscribes now."""

    def __init__(self, publish: Callable[[TileId, bytes], None],
                 payload_of: Callable[[TileId], bytes | None], matching: Callable[[], bool],
                 interval_s: float = OBSERVER_TILE_INTERVAL_S):
        self._publish = publish
        self._payload_of = payload_of
        self._matching = matching
        self._coalescer = TileCoalescer(interval_s, burst=1)
        self.published = 0  # observer puts made

    def observed(self) -> bool:
        """Whether an observer subscribes now."""
        return self._matching()

    def after_agents(self, tiles: list[TileId], now: float) -> int:
        """The writer published `tiles` to the agents (now: monotonic [s]): mark their finest
        ones and put the observer tiles that are due; returns how many were put. Asked after
        the agents' puts, so that an observer whose subscription (and then its map query)
        came before them gets these versions too."""
        if not self._matching():
            return 0
        self._coalescer.mark(t for t in tiles if t[0] == 0)
        put = 0
        for tile in self._coalescer.take_due(now):
            payload = self._payload_of(tile)
            if payload is not None:
                self._publish(tile, payload)
                put += 1
        self.published += put
        return put


def zenoh_observer_tiles(session, fleet: str, payload_of) -> ObserverTiles:
    """ObserverTiles over a Zenoh session: one publisher per observer tile key (made on its
    first put, congestion control drop as the agents' tiles), and one on the level's
    wildcard for the matching status."""
    import zenoh

    watch = session.declare_publisher(keys.view_tile_wildcard_key(fleet, 0))
    publishers: dict[TileId, zenoh.Publisher] = {}

    def publish(tile: TileId, payload: bytes) -> None:
        pub = publishers.get(tile)
        if pub is None:
            pub = session.declare_publisher(keys.view_tile_key(fleet, *tile),
                                            congestion_control=zenoh.CongestionControl.DROP)
            publishers[tile] = pub
        pub.put(payload)

    return ObserverTiles(publish, payload_of, lambda: watch.matching_status.matching)
