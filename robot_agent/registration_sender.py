"""The agent's side of exactly-once registration: the outbox, the acks, the resends and the
latency they measure.

Rules: every registration is put in the outbox before it is sent and stays there until the
center acknowledges it (durably); an unacknowledged one is resent after `ack_timeout_s`, and
every pending one at once when the center's liveliness token comes back (go-back-N, oldest
first, because the center accepts a stream's seqs strictly in order). A registration created
while the center is away is only held (the resend on its return sends it in order): put at
once, it would reach a restarted center before the older resends and be refused as a gap.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

import zenoh

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Ack, Registration

from .outbox_store import DurableOutbox, outbox_path

log = logging.getLogger("mrmap.agent")
MAX_TIMELINE = 100_000  # registrations whose instants the summary keeps


class RegistrationLink:
    """The registration publisher (reliable, congestion control block) and the ack
    subscriber, both re-declared by `renew` before a timed-out resend: a declared publisher
    or subscriber can keep stale routes after a partition (see
    docs/decisions/0001-renew-registration-link.md); declared anew, it asks its router
    afresh."""

    def __init__(self, session: zenoh.Session, register_key: str, ack_key: str, on_ack):
        self._session = session
        self._register_key = register_key
        self._ack_key = ack_key
        self._on_ack = on_ack
        self._pub, self._sub = self._declare()
        self.renewed = 0

    def _declare(self):
        pub = self._session.declare_publisher(
            self._register_key, reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK)
        return pub, self._session.declare_subscriber(self._ack_key, self._on_ack)

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)

    def renew(self) -> None:
        old = (self._pub, self._sub)
        self._pub, self._sub = self._declare()  # the new ones first: no gap for acks
        for entity in old:
            entity.undeclare()
        self.renewed += 1

    def undeclare(self) -> None:
        self._pub.undeclare()
        self._sub.undeclare()


class AckInbox:
    """Ack callback: decode + enqueue; the matching thread drains it (or waits on it)."""

    def __init__(self, robot_id: str):
        self._robot_id = robot_id
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.center_back = threading.Event()  # set when the center's token (re)appears
        # False from the center's token leaving until it (or an ack) is back: a registration
        # put then would reach a restarted center before the resend of the older ones, and
        # be refused as a gap (the new center's subscriber can be up before its token)
        self.center_present = True

    def on_center_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.center_back.set()
        self.center_present = sample.kind == zenoh.SampleKind.PUT

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            ack = decode(sample.payload.to_bytes(), expected_type=Ack)
        except DecodeError as e:
            log.warning("refused ack: %s", e)
            return
        if ack.robot_id == self._robot_id:
            self.center_present = True  # whatever its token's routes say
            self.queue.put((ack, time.time()))


def open_outbox(robot_id: str, boot_id: str, state_dir, out_dir, max_pending: int,
                records=None) -> DurableOutbox:
    """The outbox: durable when there is a state folder (`state_dir`, else
    `<out_dir>/state`), else in memory. records (the created-registrations observer, or
    None) is given the earlier boots' pending registrations, in case a kill lost their
    record."""
    if state_dir is None and out_dir is not None:
        state_dir = out_dir / "state"
    if state_dir is None:
        outbox = DurableOutbox(None, boot_id, max_pending)
    else:
        outbox = DurableOutbox(outbox_path(state_dir, robot_id), boot_id, max_pending)
    if records is not None:
        for reg in outbox.pending():
            records.ensure(reg)
    return outbox


class RegistrationSender:
    """Sends this boot's registrations and keeps them until acknowledged (module docstring).

    `on_applied(seq, map_version)` is called for each of this boot's acks (the replica
    learns which of its own registrations the center's tiles now hold); `records` (an
    observer with `record(reg)`, e.g. protocol.registration_records.RegistrationRecords,
    or None) is told of each registration created. Counts: created,
    acked (this boot's), held_for_center; latency_ms is capture -> ack, ack_rtt_ms is
    put -> ack [ms], both of first sends only (a resend's would measure the timeout)."""

    def __init__(self, link: RegistrationLink, acks: AckInbox, outbox: DurableOutbox,
                 records, boot_id: str, ack_timeout_s: float,
                 on_applied):
        self._link = link
        self._acks = acks
        self.outbox = outbox
        self._records = records
        self._boot_id = boot_id
        self._ack_timeout_s = ack_timeout_s
        self._on_applied = on_applied
        self._sent_at: dict[int, tuple[float, float]] = {}  # seq -> (capture, put) Unix times
        self.created_count = 0
        self.acked = 0
        self.held_for_center = 0
        self.latency_ms: list[float] = []
        self.ack_rtt_ms: list[float] = []
        self.capture_to_put_ms: list[float] = []  # capture -> this registration's put [ms]
        # [seq, capture, put, ack arrival] Unix [s] of first sends, for joining with the
        # center's stage_clock records (at most MAX_TIMELINE)
        self.timeline: list[list] = []

    def __len__(self) -> int:
        """Registrations not yet acknowledged (this boot's and earlier boots')."""
        return len(self.outbox)

    def send(self, robot_id: str, stamp: float, pose, odom_pose, scan,
             captured_at: float, frame: int = 0, match_cov: tuple = (),
             match_score: float = -1.0) -> Registration:
        """A new registration: into the outbox (and told to the records), then put unless
        the center is away. frame: the map frame pose is in (Registration.frame); match_cov,
        match_score: the match's quality (Registration's fields of those names)."""
        reg = Registration(robot_id, self._boot_id, self.outbox.next_seq, stamp, pose,
                           odom_pose, scan, sent_at=captured_at, frame=frame,
                           match_cov=match_cov, match_score=match_score)
        reg = self.outbox.add(reg, time.monotonic()) or reg
        if self._records is not None:
            self._records.record(reg)
        payload = encode(reg)
        put_at = time.time()
        self._sent_at[reg.seq] = (captured_at, put_at)
        self.capture_to_put_ms.append((put_at - captured_at) * 1e3)
        self.created_count += 1
        if self._acks.center_present and not self._acks.center_back.is_set():
            self._link.put(payload)
        else:
            self.held_for_center += 1
        self.outbox.sync_if_due()
        return reg

    def handle_acks(self, block_s: float = 0.0) -> None:
        """Take every queued ack (waiting up to block_s for the first)."""
        if block_s <= 0 and self._acks.queue.empty():
            return  # the usual frame: no ack, and no Empty raised and caught for it
        try:
            ack, at = self._acks.queue.get(timeout=block_s) if block_s > 0 else \
                self._acks.queue.get_nowait()
        except queue.Empty:
            return
        while True:
            if ack.boot_id == self._boot_id:
                self._on_applied(ack.seq, ack.map_version)
            done = self.outbox.on_ack(ack.boot_id, ack.seq) if ack.durable else ()
            for reg in done:
                if reg.boot_id != self._boot_id:
                    continue  # an earlier boot's, resent
                self.acked += 1
                t = self._sent_at.pop(reg.seq, None)
                if t is not None:
                    self.latency_ms.append((at - t[0]) * 1e3)
                    self.ack_rtt_ms.append((at - t[1]) * 1e3)
                    if len(self.timeline) < MAX_TIMELINE:
                        self.timeline.append([reg.seq, t[0], t[1], at])
            try:
                ack, at = self._acks.queue.get_nowait()
            except queue.Empty:
                return

    def resend_due(self) -> None:
        """Resend what timed out, or everything pending when the center came back."""
        now = time.monotonic()
        regs = self.outbox.due_for_resend(now, self._ack_timeout_s)
        if self._acks.center_back.is_set():
            self._acks.center_back.clear()  # the center (re)appeared: resend without waiting
            regs = self.outbox.resend_all(now)
        if regs and not self._acks.queue.qsize():
            self._link.renew()  # unanswered: its routes may be stale (RegistrationLink)
        for reg in regs:
            if reg.boot_id == self._boot_id:
                self._sent_at.pop(reg.seq, None)
            self._link.put(encode(reg))

    def service(self, block_s: float = 0.0) -> None:
        """Acks in, then resends out."""
        self.handle_acks(block_s)
        self.resend_due()

    def wait_below(self, max_unacked: int, stop: threading.Event) -> None:
        """Flow control: serve acks and resends until fewer than max_unacked are pending."""
        while len(self.outbox) >= max_unacked and not stop.is_set():
            self.service(0.05)

    def drain(self, timeout_s: float, stop: threading.Event) -> None:
        """At the end: wait up to timeout_s for the last acks."""
        deadline = time.monotonic() + timeout_s
        while len(self.outbox) and time.monotonic() < deadline and not stop.is_set():
            self.service(0.05)

    def close(self) -> None:
        self.outbox.close()  # the records belong to whoever plugged them in
