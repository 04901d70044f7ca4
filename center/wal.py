"""The center's write-ahead log of applied registrations (issue 6 §1-3).

Layout under `<out>/wal/`: segments `seg-<n>.bin` of `protocol.record_log` records (kind R,
an encoded Registration); checkpoints `snap-<n>.msgpack` (mapfiles.save_snapshot: the map
with every registration of segments <= n) + `snap-<n>.ledger.json` (per (robot, boot) the
highest contiguous applied seq) + `snap-<n>.last.msgpack` (per robot its last applied
Registration, encoded), made current by `CHECKPOINT` (text: n), written last and
atomically. Recovery = the checkpoint's map and ledger + a replay of every later segment;
segments <= n are deleted once their checkpoint is current.

An observer (`records`, a protocol.registration_records.RegistrationRecords: the fault
harness's `registrations_applied.jsonl`) is told of every registration applied; replayed
entries are not told again, and an entry in the log the observer lacks (a kill between the
two writes) is recorded on recovery, so each applied registration has exactly one record.

The writer calls `append` per applied registration and `sync` (one fsync per batch) before it
publishes acks, so an ack means "in the log". Segments are prepared ahead, full of zeros and
durable (center/wal_segments.py), so that sync is an `fdatasync` of blocks already on disk;
a segment that could not be prepared is appended to and fsynced as before.
"""

from __future__ import annotations

import json
import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import msgpack

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Registration
from mrmap.protocol.record_log import frame, read_records

from .errors import CenterError
from .mapfiles import load_snapshot, save_snapshot
from .wal_segments import PREPARED_BYTES, SegmentPreparer, fsync_path, is_zero_tail

log = logging.getLogger("mrmap.center")

WAL_DIR = "wal"
_KIND_REG = b"R"
# a registration the writer refused: its seq is consumed so its stream moves on; recovery must
# not re-register it
_KIND_REFUSED = b"X"
StreamKey = tuple[str, str]


class WalError(CenterError):
    """The write-ahead log cannot be read or written; names the file."""


@dataclass
class Recovered:
    """What a restarted center starts from: the checkpoint's map (None: no checkpoint), the
    ledger (stream -> highest contiguous applied seq) and the log tail to re-register."""

    store: object | None = None
    streams: dict[StreamKey, int] = field(default_factory=dict)
    tail: list[Registration] = field(default_factory=list)
    last: dict[str, bytes] = field(default_factory=dict)  # robot -> its last, encoded


class LastRegistrations:
    """Per robot the encoded Registration the center applied last: what a restarted agent
    resumes from (the queryable robot/<id>/last). Written by the writer thread, read by
    Zenoh's (one dict assignment per update: atomic under the GIL)."""

    def __init__(self, initial: dict[str, bytes] | None = None):
        self._last: dict[str, bytes] = dict(initial or {})

    def update(self, reg: Registration, payload: bytes | None = None) -> None:
        self._last[reg.robot_id] = payload if payload is not None else encode(reg)

    def restore(self, last: dict[str, bytes]) -> None:
        self._last.update(last)

    def get(self, robot_id: str) -> bytes | None:
        return self._last.get(robot_id)

    def copy(self) -> dict[str, bytes]:
        return dict(self._last)


def _read_segment(path: Path) -> list[tuple[Registration, bool]]:
    """Every intact record of a segment, with whether it was refused; a torn/corrupt tail is
    cut off (logged)."""
    regs: list[tuple[Registration, bool]] = []

    def accept(kind: bytes, payload: bytes) -> bool:
        if kind not in (_KIND_REG, _KIND_REFUSED):
            return False
        try:
            regs.append((decode(payload, expected_type=Registration), kind == _KIND_REFUSED))
        except DecodeError:
            return False
        return True

    try:
        data = path.read_bytes()
    except OSError:
        data = b""
    cut = read_records(path, accept)
    if cut and not is_zero_tail(data[len(data) - cut:]):  # a prepared segment's unused zeros
        log.warning("write-ahead log %s: cut a torn tail of %d bytes", path, cut)
    return regs


class CenterWal:
    def __init__(self, out_dir: Path, fsync: bool = True, records=None,
                 keep_segments: bool = False, prepared_bytes: int = PREPARED_BYTES):
        """records: the applied-registrations observer (None: no ledger). keep_segments: a
        checkpoint deletes no segment (the loop closer rebuilds its graph from all of them).
        prepared_bytes: zeros a segment is prepared with (0, or no fsync: appended)."""
        self.out_dir = Path(out_dir)
        self._keep_segments = keep_segments
        self.dir = self.out_dir / WAL_DIR
        self._fsync = fsync
        self._segment = 0
        self._file = None
        self._applied = records
        self._unsynced = 0
        self._fsync_pool: ThreadPoolExecutor | None = None
        self.appended = 0
        self._preparer = SegmentPreparer(prepared_bytes) if fsync and prepared_bytes > 0 \
            else None
        self._prepared = False  # the open segment was prepared: fdatasync suffices
        self._in_segment = 0  # records written into the open segment
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise WalError(f"write-ahead log {self.dir}: {e}") from e

    # -- recovery -------------------------------------------------------------------------
    def _segments(self) -> list[tuple[int, Path]]:
        found = []
        for p in self.dir.glob("seg-*.bin"):
            try:
                found.append((int(p.stem.removeprefix("seg-")), p))
            except ValueError:
                continue
        return sorted(found)

    def _checkpoint(self) -> int | None:
        path = self.dir / "CHECKPOINT"
        if not path.exists():
            return None
        try:
            return int(path.read_text().strip())
        except (OSError, ValueError) as e:
            raise WalError(f"write-ahead log checkpoint {path}: unreadable ({e})") from e

    def recover(self) -> Recovered:
        """Read the checkpoint and the later segments, reconcile the applied records, and
        open a fresh segment for appends. Call once, before `append`."""
        rec = Recovered()
        n = self._checkpoint()
        if n is not None:
            rec.store = load_snapshot(self.dir / f"snap-{n}.msgpack")
            ledger_path = self.dir / f"snap-{n}.ledger.json"
            try:
                for robot, boot, seq in json.loads(ledger_path.read_text()):
                    rec.streams[(robot, boot)] = int(seq)
            except (OSError, ValueError, TypeError) as e:
                raise WalError(f"write-ahead log ledger {ledger_path}: unreadable ({e})") \
                    from e
            last_path = self.dir / f"snap-{n}.last.msgpack"
            if last_path.exists():
                try:
                    rec.last = dict(msgpack.unpackb(last_path.read_bytes(), raw=False))
                except (OSError, ValueError, TypeError, msgpack.UnpackException) as e:
                    raise WalError(f"write-ahead log {last_path}: unreadable ({e})") from e
        last = n if n is not None else -1
        for k, path in self._segments():
            last = max(last, k)
            if n is not None and k <= n:
                continue
            for reg, refused in _read_segment(path):
                key = (reg.robot_id, reg.boot_id)
                if reg.seq <= rec.streams.get(key, -1):
                    continue  # cannot happen with one writer; never apply twice
                rec.streams[key] = reg.seq
                if refused:
                    continue  # its seq is consumed; it is not in the map
                rec.tail.append(reg)
                rec.last[reg.robot_id] = encode(reg)
        missing = []
        try:
            if self._applied is not None:
                missing = [r for r in rec.tail
                           if (r.robot_id, r.boot_id, r.seq) not in self._applied.known]
                for reg in missing:
                    self._applied.record(reg, flush=False)
                self._applied.flush()
            self._segment = last + 1
            self._open_segment()
        except OSError as e:
            raise WalError(f"write-ahead log {self.dir}: {e}") from e
        if n is not None or rec.tail:
            log.info("write-ahead log: checkpoint %s, %d registrations in the tail, %d streams "
                     "(%d applied records restored)", n, len(rec.tail), len(rec.streams),
                     len(missing))
        return rec

    def registrations(self) -> list[Registration]:
        """Every applied (not refused) registration in the kept segments, in log order, once
        each (what the loop closer rebuilds its graph from)."""
        seen: dict[StreamKey, int] = {}
        out = []
        for k, path in self._segments():
            if k > self._segment or (k == self._segment and not self._in_segment):
                continue  # prepared ahead, or the open one with nothing in it yet
            for reg, refused in _read_segment(path):
                key = (reg.robot_id, reg.boot_id)
                if reg.seq <= seen.get(key, -1):
                    continue
                seen[key] = reg.seq
                if not refused:
                    out.append(reg)
        return out

    def _segment_path(self, k: int) -> Path:
        return self.dir / f"seg-{k:08d}.bin"

    def _close_segment(self) -> None:
        """Close the open segment; a prepared one's unused zeros are cut off afterwards (a
        kept segment holds only its records)."""
        used = self._file.tell()
        self._file.close()
        if self._prepared and self._preparer is not None:
            self._preparer.trim(self._segment_path(self._segment), used)

    def _open_segment(self) -> None:
        """Open segment self._segment for records: prepared (overwritten from its start), or
        appended to; the next one is prepared meanwhile."""
        path = self._segment_path(self._segment)
        self._prepared = self._preparer is not None and self._preparer.take(path)
        self._file = open(path, "r+b" if self._prepared else "ab")  # noqa: SIM115
        self._in_segment = 0
        if self._preparer is not None:
            self._preparer.start(self._segment_path(self._segment + 1))

    # -- appending ------------------------------------------------------------------------
    def append(self, reg: Registration, refused: bool = False) -> bytes:
        """Log one applied registration (and its applied record); durable at `sync`.
        `refused`: one the writer refused; logged so that a restarted center's stream
        continues after its seq, with no applied record and never re-registered.
        Returns its encoding."""
        payload = encode(reg)
        try:
            self._file.write(frame(_KIND_REFUSED if refused else _KIND_REG, payload))
            self._file.flush()
            if self._applied is not None and not refused:
                self._applied.record(reg, flush=False)
        except OSError as e:
            raise WalError(f"write-ahead log {self.dir}: write failed: {e}") from e
        self._unsynced += 1
        self._in_segment += 1
        self.appended += 1
        return payload

    def sync(self) -> None:
        """fsync what was appended since the last call (once per batch, before the acks)."""
        if not self._unsynced:
            return
        try:
            if self._applied is not None:
                self._applied.flush()
            if self._fsync:
                # the two files concurrently: their fsyncs then share one ext4 journal
                # commit (measured under load: p50 0.9-1.4 ms vs 8.9 ms one after the other)
                applied = None
                if self._applied is not None:
                    if self._fsync_pool is None:
                        self._fsync_pool = ThreadPoolExecutor(1, thread_name_prefix="wal-fsync")
                    applied = self._fsync_pool.submit(self._applied.sync)
                # prepared: its blocks and directory entry are durable already; fdatasync
                # writes the data (and the size, should a record outgrow the zeros)
                (os.fdatasync if self._prepared else os.fsync)(self._file.fileno())
                if applied is not None:
                    applied.result()
        except OSError as e:
            raise WalError(f"write-ahead log {self.dir}: fsync failed: {e}") from e
        self._unsynced = 0

    # -- checkpoints ----------------------------------------------------------------------
    def rotate(self) -> int:
        """Close the current segment and open the next; returns the closed one's number:
        a snapshot taken now covers every segment <= it. Writer thread only."""
        self.sync()
        self._close_segment()
        closed = self._segment
        self._segment += 1
        self._open_segment()
        return closed

    def checkpoint(self, segment: int, store, streams: dict[StreamKey, int],
                   last: dict[str, bytes] | None = None) -> None:
        """Make (store, streams) the recovery point for segments <= `segment`, then delete
        them and older checkpoints. May run on a saver thread (touches no open file)."""
        snap = save_snapshot(store, self.dir / f"snap-{segment}.msgpack")
        ledger = self.dir / f"snap-{segment}.ledger.json"
        _atomic_write(ledger, json.dumps([[r, b, s] for (r, b), s in sorted(streams.items())]))
        last_path = self.dir / f"snap-{segment}.last.msgpack"
        tmp = last_path.with_name(f".{last_path.name}.tmp")
        tmp.write_bytes(msgpack.packb(last or {}, use_bin_type=True))
        fsync_path(tmp)
        os.replace(tmp, last_path)
        fsync_path(snap)
        _atomic_write(self.dir / "CHECKPOINT", f"{segment}\n")
        for k, path in self._segments():
            if k <= segment and not self._keep_segments:
                path.unlink(missing_ok=True)
        for p in self.dir.glob("snap-*"):
            if not p.name.startswith(f"snap-{segment}."):
                p.unlink(missing_ok=True)

    def close(self) -> None:
        self.sync()
        if self._fsync_pool is not None:
            self._fsync_pool.shutdown()
        if self._file is not None and not self._file.closed:
            self._close_segment()  # the records belong to whoever plugged them in
        if self._preparer is not None:
            self._preparer.close()


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
