"""Registrations sent but not yet acknowledged by the center (in memory; issue 6 makes it a
durable append-only file). Go-back-N: the center accepts a stream's seqs strictly in order,
so a resend is every unacknowledged registration, oldest first."""

from __future__ import annotations

from collections import OrderedDict

from protocol.messages import Registration


class Outbox:
    def __init__(self, boot_id: str):
        self.boot_id = boot_id
        self.next_seq = 0
        self.acked_seq = -1
        self._unacked: OrderedDict[int, Registration] = OrderedDict()
        self._sent_at: dict[int, float] = {}
        self.resent = 0

    def add(self, registration: Registration, now: float) -> None:
        """Keep a registration (its seq must be next_seq) as sent at `now` [s, monotonic]."""
        assert registration.seq == self.next_seq, "seqs are assigned by the outbox owner"
        self._unacked[registration.seq] = registration
        self._sent_at[registration.seq] = now
        self.next_seq += 1

    def on_ack(self, boot_id: str, seq: int) -> list[Registration]:
        """Drop everything up to seq; returns the registrations newly acknowledged."""
        if boot_id != self.boot_id or seq <= self.acked_seq:
            return []
        done = []
        while self._unacked and next(iter(self._unacked)) <= seq:
            s, reg = self._unacked.popitem(last=False)
            self._sent_at.pop(s, None)
            done.append(reg)
        self.acked_seq = max(self.acked_seq, seq)
        return done

    def due_for_resend(self, now: float, timeout_s: float) -> list[Registration]:
        """All unacknowledged registrations, oldest first, if the oldest waited > timeout_s
        (they are stamped as sent again at `now`); else nothing."""
        if not self._unacked:
            return []
        oldest = next(iter(self._unacked))
        if now - self._sent_at[oldest] < timeout_s:
            return []
        for s in self._unacked:
            self._sent_at[s] = now
        self.resent += len(self._unacked)
        return list(self._unacked.values())

    def __len__(self) -> int:
        return len(self._unacked)
