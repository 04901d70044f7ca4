"""Tile publication coalescing: a changed tile goes out at once unless it went out less than
`min_interval_s` ago, in which case it goes out when that interval has passed (so a tile is
published at most 1/min_interval_s times a second, and its latest state always goes out).

A heap of (due time, tile) keeps `take_due` and `next_due_in` O(log n) per tile, however many
tiles wait: the writer asks after every batch of registrations."""

from __future__ import annotations

import heapq

TileId = tuple[int, int, int]  # (level, tx, ty)


class TileCoalescer:
    def __init__(self, min_interval_s: float):
        self.min_interval_s = float(min_interval_s)
        self._last_sent: dict[TileId, float] = {}
        self._pending: set[TileId] = set()
        self._heap: list[tuple[float, TileId]] = []

    def mark(self, tiles) -> None:
        for t in tiles:
            if t not in self._pending:
                self._pending.add(t)
                due = self._last_sent.get(t, -1e18) + self.min_interval_s
                heapq.heappush(self._heap, (due, t))

    def take_due(self, now: float) -> list[TileId]:
        """Pending tiles that may be published now (removed from pending, stamped as sent)."""
        due = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, t = heapq.heappop(heap)
            self._pending.discard(t)
            self._last_sent[t] = now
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
