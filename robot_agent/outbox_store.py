"""A durable outbox (issue 6 §1): every registration is kept in an append-only file until the
center acknowledges it, so a restarted agent resends the previous boot's unacknowledged
registrations under their original (boot, seq).

File `<state_dir>/outbox_<robot>.bin`: `protocol.record_log` records; kinds: R (an encoded
Registration), A (msgpack [boot, seq]: acked up to seq), D (msgpack [boot, seq]: dropped by
a full outbox). A torn or corrupt tail (kill -9 mid-write) is cut off on reopen. Writes are
flushed at once (a kill -9 keeps them) and fsynced in batches (every `fsync_interval_s` or
`fsync_every` records) by a background thread: an fsync on a busy disk can take tens of ms,
longer than a scan period, and the matching thread must not wait for it (power-loss
durability stays batched, as before). Once the acknowledged registrations in the file
outnumber the pending ones (and exceed `compact_min`), the file is rewritten with the
pending ones only (temporary file + rename).

Bounded: beyond `max_pending` the OLDEST pending registration is dropped (newest kept),
counted in `dropped` and logged. The sender then tells the center, via
Registration.floor_seq, that the stream may skip past what was dropped.

Go-back-N: the center accepts a stream's seqs strictly in order, so a resend is every pending
registration, oldest first. With `path=None` the same outbox is kept in memory only (a library
run with no state folder): bounded and go-back-N alike, but a restart forgets it.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import OrderedDict
from dataclasses import replace
from pathlib import Path

import msgpack

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Registration
from mrmap.protocol.record_log import frame, read_records

from .errors import AgentError

log = logging.getLogger("mrmap.agent")

_KIND_REG, _KIND_ACK, _KIND_DROP = b"R", b"A", b"D"
StreamSeq = tuple[str, int]  # (boot_id, seq)


class OutboxStoreError(AgentError):
    """The outbox file cannot be opened or written; names the file."""


def outbox_path(state_dir: Path, robot_id: str) -> Path:
    return Path(state_dir) / f"outbox_{robot_id}.bin"


class DurableOutbox:
    def __init__(self, path: Path | None, boot_id: str, max_pending: int = 20_000,
                 fsync_interval_s: float = 0.05, fsync_every: int = 64,
                 compact_min: int = 1000):
        if max_pending < 1:
            raise OutboxStoreError(f"outbox {path}: max_pending must be >= 1")
        self.path = Path(path) if path is not None else None
        self.boot_id = boot_id
        self.max_pending = max_pending
        self._fsync_interval_s = fsync_interval_s
        self._fsync_every = fsync_every
        self._compact_min = compact_min
        self.next_seq = 0
        self.acked_seq = -1  # of this boot
        self.resent = 0
        self.dropped = 0
        # per boot (oldest boot first) its pending registrations in seq order
        self._streams: dict[str, OrderedDict[int, Registration]] = {}
        self._count = 0
        self._sent_at: dict[StreamSeq, float] = {}
        self._floor: dict[str, int] = {}  # per boot: lowest seq still held after a drop
        self._done_records = 0  # acked/dropped records still in the file
        # records written / fsynced so far: each counter has one writer (the owner thread,
        # the syncer thread), so neither needs a lock
        self._written = 0
        self._synced = 0
        self._last_sync = time.monotonic()
        self._file_lock = threading.Lock()  # the syncer vs close / compaction of the file
        self._sync_wanted = threading.Event()
        self._syncer: threading.Thread | None = None
        self._sync_error: OSError | None = None
        self._file = None
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._load()
                self._file = open(self.path, "ab")  # noqa: SIM115 - kept open for appends
            except OSError as e:
                raise OutboxStoreError(f"outbox {self.path}: {e}") from e
        # what a previous boot left unacknowledged: resent at once (sent_at 0 = long due)
        self.reloaded = self._count
        for key in self._keys():
            self._sent_at[key] = float("-inf")
        if self.reloaded:
            log.info("outbox %s: %d unacknowledged registrations of earlier boots reloaded",
                     self.path, self.reloaded)

    # -- loading --------------------------------------------------------------------------
    def _load(self) -> None:
        cut = read_records(self.path, self._replay)
        if cut:
            log.warning("outbox %s: cut a torn or corrupt tail of %d bytes", self.path, cut)

    def _replay(self, kind: bytes, payload: bytes) -> bool:
        try:
            if kind == _KIND_REG:
                reg = decode(payload, expected_type=Registration)
                self._put(reg)
                return True
            boot, seq = msgpack.unpackb(payload, raw=False)
        except (DecodeError, ValueError, TypeError, msgpack.UnpackException):
            return False
        if kind == _KIND_ACK:
            self._done_records += len(self._drop_through(str(boot), int(seq)))
            return True
        elif kind == _KIND_DROP:
            self._pop(str(boot), int(seq))
            self._floor[str(boot)] = max(self._floor.get(str(boot), 0), int(seq) + 1)
        else:
            return False
        self._done_records += 1
        return True

    # -- writing --------------------------------------------------------------------------
    def _append(self, kind: bytes, payload: bytes, sync: bool = True) -> None:
        if self._file is None:
            return  # memory only
        if self._sync_error is not None:
            raise OutboxStoreError(f"outbox {self.path}: fsync failed: {self._sync_error}")
        try:
            self._file.write(frame(kind, payload))
            self._file.flush()  # in the OS: survives a kill -9 of this process
            self._written += 1
            if sync:
                self.sync_if_due()
        except OSError as e:
            raise OutboxStoreError(f"outbox {self.path}: write failed: {e}") from e

    @property
    def unsynced(self) -> int:
        """Records written but not yet fsynced."""
        return self._written - self._synced

    def sync_if_due(self, now: float | None = None) -> None:
        """Have the background thread fsync when `fsync_every` records or `fsync_interval_s`
        are pending (power loss); never waits for it."""
        unsynced = self.unsynced
        if not unsynced or self._file is None:
            return
        now = time.monotonic() if now is None else now
        if unsynced >= self._fsync_every or now - self._last_sync >= self._fsync_interval_s:
            self._last_sync = now
            if self._syncer is None:
                self._syncer = threading.Thread(target=self._sync_loop, daemon=True,
                                                name=f"outbox-fsync-{self.boot_id[:8]}")
                self._syncer.start()
            self._sync_wanted.set()

    def _sync_loop(self) -> None:
        while True:
            self._sync_wanted.wait()
            self._sync_wanted.clear()
            with self._file_lock:
                if self._file is None or self._file.closed:
                    return
                try:
                    self._fsync_locked()
                except OSError as e:
                    self._sync_error = e  # raised by the next write
                    log.error("outbox %s: fsync failed: %s", self.path, e)
                    return

    def _fsync_locked(self) -> None:
        written = self._written  # what is flushed to the OS by now
        if written > self._synced:
            os.fsync(self._file.fileno())
            self._synced = written

    def sync(self) -> None:
        """fsync now, in this thread (shutdown, tests)."""
        if self._file is not None:
            with self._file_lock:
                if not self._file.closed:
                    self._fsync_locked()
        self._last_sync = time.monotonic()

    def close(self) -> None:
        if self._file is not None and not self._file.closed:
            self.sync()
            with self._file_lock:
                self._file.close()
            self._sync_wanted.set()  # the syncer sees the closed file and ends

    # -- the Outbox interface -------------------------------------------------------------
    def add(self, registration: Registration, now: float) -> Registration:
        """Keep a registration of this boot (its seq must be next_seq) as sent at `now`
        [s, monotonic]; returns it as it must be sent (with floor_seq after drops)."""
        if registration.boot_id != self.boot_id or registration.seq != self.next_seq:
            raise OutboxStoreError(f"outbox {self.path}: expected boot {self.boot_id} seq "
                                   f"{self.next_seq}, got {registration.boot_id} "
                                   f"{registration.seq}")
        while self._count >= self.max_pending:
            self._drop_oldest()
        floor = self._floor.get(self.boot_id, 0)
        if registration.floor_seq != floor:
            registration = replace(registration, floor_seq=floor)
        key = (self.boot_id, registration.seq)
        # flushed to the OS (a kill -9 keeps it) before it is sent; its fsync (power loss)
        # waits for the next sync_if_due, after the send, so it is not on the latency path
        self._append(_KIND_REG, encode(registration), sync=False)
        self._put(registration)
        self._sent_at[key] = now
        self.next_seq += 1
        if self._done_records >= max(self._compact_min, self._count):
            self.compact()  # a long partition: the drop records must not grow the file
        return registration

    def _drop_oldest(self) -> None:
        boot, seq = self._oldest()
        self._pop(boot, seq)
        self._sent_at.pop((boot, seq), None)
        self._append(_KIND_DROP, msgpack.packb([boot, seq]))
        self._done_records += 1
        self._floor[boot] = max(self._floor.get(boot, 0), seq + 1)
        self.dropped += 1
        if self.dropped == 1 or self.dropped % 1000 == 0:
            log.warning("outbox %s full (%d pending): dropped the oldest registration "
                        "(boot %s seq %d); %d dropped so far", self.path, self.max_pending,
                        boot, seq, self.dropped)
        # the stream's remaining ones carry the floor when (re)sent: add, resend_all

    def _drop_through(self, boot_id: str, seq: int) -> list[Registration]:
        stream = self._streams.get(boot_id)
        done = []
        while stream and next(iter(stream)) <= seq:
            s, reg = stream.popitem(last=False)
            self._sent_at.pop((boot_id, s), None)
            done.append(reg)
        self._count -= len(done)
        if stream is not None and not stream:
            del self._streams[boot_id]
        return done

    def on_ack(self, boot_id: str, seq: int) -> list[Registration]:
        """Drop (boot_id's) everything up to seq; returns the registrations newly acked."""
        if boot_id == self.boot_id:
            if seq <= self.acked_seq:
                return []
            self.acked_seq = seq
        done = self._drop_through(boot_id, seq)
        if not done:
            return []
        self._append(_KIND_ACK, msgpack.packb([boot_id, seq]))
        self._done_records += len(done)  # registrations in the file no longer needed
        if self._done_records >= max(self._compact_min, self._count):
            self.compact()
        return done

    def due_for_resend(self, now: float, timeout_s: float) -> list[Registration]:
        """Every pending registration, oldest first, if the oldest waited > timeout_s (they
        are stamped as sent again at `now`); else nothing."""
        self.sync_if_due()
        if not self._count:
            return []
        oldest = self._oldest()
        if now - self._sent_at[oldest] < timeout_s:
            return []
        return self.resend_all(now)

    def resend_all(self, now: float) -> list[Registration]:
        """Every pending registration, oldest first (after a reconnect), stamped as sent."""
        for boot, stream in self._streams.items():
            floor = self._floor.get(boot, 0)
            for seq, reg in stream.items():
                self._sent_at[(boot, seq)] = now
                if reg.floor_seq < floor:
                    stream[seq] = replace(reg, floor_seq=floor)
        self.resent += self._count
        return self.pending()

    def pending(self) -> list[Registration]:
        """Every pending registration, oldest first."""
        return [reg for stream in self._streams.values() for reg in stream.values()]

    def _keys(self) -> list[StreamSeq]:
        return [(boot, seq) for boot, stream in self._streams.items() for seq in stream]

    def _oldest(self) -> StreamSeq:
        boot, stream = next(iter(self._streams.items()))
        return boot, next(iter(stream))

    def _put(self, reg: Registration) -> None:
        stream = self._streams.setdefault(reg.boot_id, OrderedDict())
        if reg.seq not in stream:
            self._count += 1
        stream[reg.seq] = reg

    def _pop(self, boot: str, seq: int) -> None:
        stream = self._streams.get(boot)
        if stream is not None and stream.pop(seq, None) is not None:
            self._count -= 1
            if not stream:
                del self._streams[boot]

    def compact(self) -> None:
        """Rewrite the file with the pending registrations only (and the drop floors)."""
        if self._file is None:
            self._done_records = 0
            return
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        try:
            with open(tmp, "wb") as f:
                for boot, floor in self._floor.items():
                    body = msgpack.packb([boot, floor - 1])
                    f.write(frame(_KIND_DROP, body))
                for reg in self.pending():
                    body = encode(reg)
                    f.write(frame(_KIND_REG, body))
                f.flush()
                os.fsync(f.fileno())
            with self._file_lock:
                self._file.close()
                os.replace(tmp, self.path)
                self._file = open(self.path, "ab")  # noqa: SIM115
                self._synced = self._written  # the rewritten file is fsynced
        except OSError as e:
            raise OutboxStoreError(f"outbox {self.path}: compaction failed: {e}") from e
        self._done_records = 0

    def __len__(self) -> int:
        return self._count
