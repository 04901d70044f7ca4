"""Exactly-once bookkeeping of registrations: which (robot, boot, seq) were accepted into the
queue, which were applied to the map, and the ack to send per (robot, boot).

Seqs of one (robot, boot) are accepted strictly in order from 0: a seq already accepted is a
duplicate (refused, but re-acked so a sender that lost the ack catches up); a seq beyond the
next expected one is a gap (refused; the agent resends from its oldest unacked seq).

This is the one place issue 6's write-ahead log plugs in: `applied()` is called by the writer
after RegisterScan and before the ack is published, so making it durable (log + fsync before
returning) makes the ack mean "durably registered".
"""

from __future__ import annotations

import threading
from enum import Enum

StreamKey = tuple[str, str]  # (robot_id, boot_id)


class Verdict(Enum):
    ACCEPT = "accept"
    DUPLICATE = "duplicate"
    GAP = "seq_gap"


class RegistrationLedger:
    """Thread-safe: `admit` runs on Zenoh's callback thread, the rest on the writer thread."""

    def __init__(self):
        self._lock = threading.Lock()
        self._next_accept: dict[StreamKey, int] = {}
        self._applied: dict[StreamKey, int] = {}  # highest contiguous applied seq, -1 if none
        self._ack_requests: set[StreamKey] = set()
        self.skipped = 0  # seqs given up by their senders (floor_seq), never applied

    def restore(self, streams: dict[StreamKey, int]) -> None:
        """A restarted center's state (write-ahead log): per stream the highest contiguous
        applied seq; those streams continue after it (and are re-acked)."""
        with self._lock:
            for key, seq in streams.items():
                self._applied[key] = max(self._applied.get(key, -1), seq)
                self._next_accept[key] = max(self._next_accept.get(key, 0), seq + 1)
                self._ack_requests.add(key)

    def streams(self) -> dict[StreamKey, int]:
        """Per stream the highest applied seq (what a checkpoint records)."""
        with self._lock:
            return dict(self._applied)

    def admit(self, robot_id: str, boot_id: str, seq: int, floor_seq: int = 0) -> Verdict:
        """Decide whether a received registration may enter the queue (and reserve it).
        floor_seq: the sender holds nothing below it (its full outbox dropped those), so the
        stream skips forward to it rather than wait for them."""
        key = (robot_id, boot_id)
        with self._lock:
            expected = self._next_accept.get(key, 0)
            if expected < floor_seq == seq:
                self.skipped += floor_seq - expected
                expected = floor_seq
            if seq == expected:
                self._next_accept[key] = expected + 1
                return Verdict.ACCEPT
            # tell the sender where we are, whether it replays or jumped ahead
            self._ack_requests.add(key)
            return Verdict.DUPLICATE if seq < expected else Verdict.GAP

    def applied(self, robot_id: str, boot_id: str, seq: int) -> None:
        """The writer registered this seq into the map (FIFO order: it is the next one)."""
        key = (robot_id, boot_id)
        with self._lock:
            self._applied[key] = max(self._applied.get(key, -1), seq)
            self._ack_requests.add(key)

    def pop_acks(self) -> list[tuple[str, str, int]]:
        """(robot, boot, highest contiguous applied seq) for every stream that needs an ack."""
        with self._lock:
            keys, self._ack_requests = self._ack_requests, set()
            return [(r, b, self._applied[(r, b)]) for r, b in sorted(keys)
                    if (r, b) in self._applied]

    def next_seq(self, robot_id: str, boot_id: str) -> int:
        """The seq this stream accepts next."""
        with self._lock:
            return self._next_accept.get((robot_id, boot_id), 0)

    def applied_seq(self, robot_id: str, boot_id: str) -> int:
        with self._lock:
            return self._applied.get((robot_id, boot_id), -1)
