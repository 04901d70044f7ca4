"""A random stream's standard normals drawn a block at a time and handed out in order.

numpy's Generator draws the values of `standard_normal(n)` one after another from its bit
generator, so taking n values from a block drawn earlier gives the same values as calling
`standard_normal(n)` then (tests/test_sim_normal_stream.py checks it): the stream must have
no other consumer. Why: an agent's simulated body drew its lidar's and its odometry's noise
with one numpy call each per frame, and in a paced fleet every frame starts with cold
caches, where each distinct numpy call path costs several times its warm figure (measured:
docs/results.md, session 15).
"""

from __future__ import annotations

import numpy as np


class NormalStream:
    def __init__(self, rng: np.random.Generator, block: int):
        """rng: the stream (nothing else may draw from it); block: values drawn per numpy
        call (at least the largest take)."""
        if block < 1:
            raise ValueError(f"NormalStream: block must be >= 1, got {block}")
        self._rng = rng
        self._block_size = int(block)
        self._block = np.empty(0)
        self._floats: list[float] = []  # the block as Python floats (floats() only)
        self._next = 0  # the block's first value not handed out yet

    def array(self, n: int) -> np.ndarray:
        """The stream's next n values [n] float64 (read them before the next call: a view
        into the block when they lie in it)."""
        end = self._next + n
        if end <= self._block.shape[0]:
            out = self._block[self._next:end]
            self._next = end
            return out
        rest = self._block[self._next:]
        self._refill(n - rest.shape[0])
        head = self._block[:n - rest.shape[0]]
        self._next = head.shape[0]
        return np.concatenate([rest, head])

    def floats(self, n: int) -> list[float]:
        """The stream's next n values as Python floats."""
        end = self._next + n
        if end <= self._block.shape[0]:
            if not self._floats:
                self._floats = self._block.tolist()
            out = self._floats[self._next:end]
            self._next = end
            return out
        rest = self._block[self._next:].tolist()
        self._refill(n - len(rest))
        self._floats = self._block.tolist()
        self._next = n - len(rest)
        return rest + self._floats[:self._next]

    def _refill(self, at_least: int) -> None:
        self._block = self._rng.standard_normal(max(self._block_size, at_least))
        self._floats = []
        self._next = 0
