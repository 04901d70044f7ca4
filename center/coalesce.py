"""Tile publication coalescing: a changed tile goes out at once unless it went out less than
`min_interval_s` ago, in which case it goes out when that interval has passed (so a tile is
published at most 1/min_interval_s times a second, and its latest state always goes out)."""

from __future__ import annotations

TileId = tuple[int, int, int]  # (level, tx, ty)


class TileCoalescer:
    def __init__(self, min_interval_s: float):
        self.min_interval_s = float(min_interval_s)
        self._last_sent: dict[TileId, float] = {}
        self._pending: set[TileId] = set()

    def mark(self, tiles) -> None:
        self._pending.update(tiles)

    def take_due(self, now: float) -> list[TileId]:
        """Pending tiles that may be published now (removed from pending, stamped as sent)."""
        due = [t for t in self._pending
               if now - self._last_sent.get(t, -1e18) >= self.min_interval_s]
        for t in due:
            self._pending.discard(t)
            self._last_sent[t] = now
        return sorted(due)

    def next_due_in(self, now: float) -> float | None:
        """Seconds until the earliest pending tile becomes due (0 if one is due), or None."""
        if not self._pending:
            return None
        earliest = min(self._last_sent.get(t, -1e18) for t in self._pending)
        return max(0.0, earliest + self.min_interval_s - now)

    @property
    def pending(self) -> int:
        return len(self._pending)
