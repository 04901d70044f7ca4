"""Tile publication coalescing: a changed tile goes out at once unless its rate budget is
spent, in which case it goes out as soon as the budget allows (its latest state always goes
out). The budget is a token bucket per tile (GCRA: one "theoretical arrival time" per tile):
on average at most 1/min_interval_s publications a second, with up to `burst` back to back,
so over any window of T seconds at most burst - 1 + T/min_interval_s.

The finest budget is its fastest reader's period (center.config.CenterConfig
tile_max_rate_hz, 5 a second): an agent takes a tile from its channel at most every 0.5 s and
an observer gets one batch every 0.2 s, so every sample beyond that cost the center's transmit
threads and each subscribed agent's receiving one and was dropped unread
(docs/decisions/0012-tile-rate-for-readers.md).

Why a burst: a tile that changes after a quiet spell goes out at once, up to `burst` times
back to back; under sustained change the bucket is empty and the limit is the plain rate.

Coarse tiles (level >= 1) have their own, slower budget: each covers 4x / 16x the area of a
finest one, so nearly every registration of every robot changes it, and every agent
received each one at the full rate only to install it at 5 Hz (matching starts from the
coarse levels and Hector refines on level 0; see robot_agent.replica).

A heap of (due time, tile) keeps `take_due` and `next_due_in` O(log n) per tile, however many
tiles wait: the writer asks after every batch of registrations."""

from __future__ import annotations

import heapq

TileId = tuple[int, int, int]  # (level, tx, ty)

DEFAULT_BURST = 3  # publications of one tile that may go out back to back


class TileCoalescer:
    def __init__(self, min_interval_s: float, burst: int = DEFAULT_BURST,
                 coarse_interval_s: float | None = None):
        """min_interval_s: a finest-level tile's budget [s per publication];
        coarse_interval_s: a coarse (level >= 1) tile's (None: the same)."""
        self.min_interval_s = float(min_interval_s)
        self.coarse_interval_s = self.min_interval_s if coarse_interval_s is None \
            else float(coarse_interval_s)
        self.burst = max(1, int(burst))
        # per tile: when its bucket is full again ("theoretical arrival time") [s]
        self._full_at: dict[TileId, float] = {}
        self._pending: set[TileId] = set()
        self._heap: list[tuple[float, TileId]] = []

    def interval_s(self, tile: TileId) -> float:
        """The tile's budget [s per publication]."""
        return self.coarse_interval_s if tile[0] >= 1 else self.min_interval_s

    def mark(self, tiles) -> None:
        for t in tiles:
            if t not in self._pending:
                self._pending.add(t)
                due = self._full_at.get(t, -1e18) - (self.burst - 1) * self.interval_s(t)
                heapq.heappush(self._heap, (due, t))

    def take_due(self, now: float) -> list[TileId]:
        """Pending tiles that may be published now (removed from pending, charged a
        publication)."""
        due = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, t = heapq.heappop(heap)
            self._pending.discard(t)
            self._full_at[t] = max(self._full_at.get(t, -1e18), now) + self.interval_s(t)
            due.append(t)
        return sorted(due)

    def next_due_in(self, now: float) -> float | None:
        """Seconds until the earliest pending tile becomes due (0 if one is due), or None."""
        if not self._heap:
            return None
        return max(0.0, self._heap[0][0] - now)

    @property
    def pending(self) -> int:
        return len(self._pending)
