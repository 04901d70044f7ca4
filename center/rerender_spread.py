"""A loop closure's re-rendered tiles go out a few at a time, not all in one writer pass.

The writer installs a re-render (center.loop_closure_thread.install_due) between its batches;
its tiles then all became due at once, so every agent in view of them received and installed
its share in the same few frames (8 installs a scan, each with its decode and the
write-back of its own registrations), while the center encoded and put them all: the
quarter-seconds in which 4-11 of 12 agents dropped scans fell where the corrections went out
(docs/results.md, session 10, "where the remaining drops fall"). Here they are released to
the tile coalescer at TILES_PER_S (after a first BURST), raised so that no re-render waits
longer than MOST_S in all: an agent's correction waits for one tile of the new map version
(robot_agent.corrections, at most 1 s), and the coarse levels, which its matcher starts
from, go first.

A tile a registration changes meanwhile is taken out: it goes out through the coalescer at
once, with the re-render in it (the map holds both)."""

from __future__ import annotations

TileId = tuple[int, int, int]  # (level, tx, ty)

TILES_PER_S = 160.0  # re-rendered tiles released per second
BURST = 8  # released at once when a re-render comes in
MOST_S = 0.5  # [s] the rate is raised so that every waiting tile is out within this


class RerenderSpread:
    def __init__(self, tiles_per_s: float = TILES_PER_S, burst: int = BURST,
                 most_s: float = MOST_S):
        """tiles_per_s <= 0: every tile at once (no spreading)."""
        self.tiles_per_s = float(tiles_per_s)
        self.burst = max(1, int(burst))
        self.most_s = float(most_s)
        self._waiting: dict[TileId, None] = {}  # in release order (dicts keep insertion)
        self._rate = self.tiles_per_s
        self._tokens = 0.0
        self._at: float | None = None  # when the tokens were counted [s, monotonic]
        self.spread = 0  # tiles that went through here
        self.taken_out = 0  # of them, published earlier by a registration's change

    def add(self, tiles, now: float) -> None:
        """A re-render's tiles (already in the map), to be released from `now` [s]."""
        new = sorted((t for t in tiles if t not in self._waiting), key=_coarse_first)
        if not new:
            return
        if not self._waiting:  # a fresh re-render: its first BURST go at once
            self._tokens, self._at = float(self.burst), now
        for t in new:
            self._waiting[t] = None
        self.spread += len(new)
        self._rate = max(self.tiles_per_s, len(self._waiting) / self.most_s) \
            if self.most_s > 0 else self.tiles_per_s

    def discard(self, tiles) -> None:
        """Tiles that go out anyway (a registration changed them): not released again."""
        if not self._waiting:
            return
        for t in tiles:
            if self._waiting.pop(t, 1) is None:
                self.taken_out += 1

    def take(self, now: float) -> list[TileId]:
        """The tiles due by `now` [s, monotonic] (removed from here)."""
        if not self._waiting:
            return []
        if self.tiles_per_s <= 0:
            return self.take_all()
        self._tokens = min(float(max(self.burst, len(self._waiting))),
                           self._tokens + (now - self._at) * self._rate)
        self._at = now
        n = min(int(self._tokens), len(self._waiting))
        if n <= 0:
            return []
        self._tokens -= n
        due = list(self._waiting)[:n]
        for t in due:
            del self._waiting[t]
        return due

    def take_all(self) -> list[TileId]:
        due, self._waiting = list(self._waiting), {}
        return due

    def next_due_in(self, now: float) -> float | None:
        """Seconds until the next tile may go (0: one may now), or None when none waits."""
        if not self._waiting:
            return None
        if self.tiles_per_s <= 0:
            return 0.0
        short = 1.0 - (self._tokens + (now - self._at) * self._rate)
        return max(0.0, short / self._rate)

    @property
    def pending(self) -> int:
        return len(self._waiting)


def _coarse_first(tile: TileId) -> tuple[int, int, int]:
    return (-tile[0], tile[1], tile[2])
