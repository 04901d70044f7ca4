"""The center's write-ahead log of applied registrations (issue 6 §1-3).

Layout under `<out>/wal/`: segments `seg-<n>.bin` of records `<u32 length><u32 crc32>
<encoded Registration>`; checkpoints `snap-<n>.msgpack` (mapfiles.save_snapshot: the map
with every registration of segments <= n) + `snap-<n>.ledger.json` (per (robot, boot) the
highest contiguous applied seq) + `snap-<n>.last.msgpack` (per robot its last applied
Registration, encoded), made current by `CHECKPOINT` (text: n), written last and
atomically. Recovery = the checkpoint's map and ledger + a replay of every later segment;
segments <= n are deleted once their checkpoint is current.

Beside it, `<out>/registrations_applied.jsonl`: one line `{"robot","boot","seq","t"}` per
registration applied (the fault runner's record; deploy/netns/ledger.py). Replayed entries are
not written again; an entry in the log without its line (a kill between the two writes) gets
its line on recovery, so each applied registration has exactly one.

The writer calls `append` per applied registration and `sync` (one fsync per batch) before it
publishes acks, so an ack means "in the log".
"""

from __future__ import annotations

import json
import logging
import os
import struct
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import msgpack

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Registration

from .errors import CenterError
from .mapfiles import load_snapshot, save_snapshot

log = logging.getLogger("mrmap.center")

APPLIED_NAME = "registrations_applied.jsonl"
WAL_DIR = "wal"
_HEADER = struct.Struct("<II")
_MAX_RECORD = 64 << 20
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


def _frame(payload: bytes) -> bytes:
    return _HEADER.pack(len(payload), zlib.crc32(payload)) + payload


def _read_segment(path: Path) -> list[Registration]:
    """Every intact record of a segment; a torn/corrupt tail is cut off (logged)."""
    data = path.read_bytes()
    regs, pos = [], 0
    while pos + _HEADER.size <= len(data):
        length, crc = _HEADER.unpack_from(data, pos)
        end = pos + _HEADER.size + length
        if length > _MAX_RECORD or end > len(data):
            break
        payload = data[pos + _HEADER.size:end]
        if zlib.crc32(payload) != crc:
            break
        try:
            regs.append(decode(payload, expected_type=Registration))
        except DecodeError:
            break
        pos = end
    if pos < len(data):
        log.warning("write-ahead log %s: cut a torn tail of %d bytes at offset %d", path,
                    len(data) - pos, pos)
        with open(path, "r+b") as f:
            f.truncate(pos)
    return regs


class CenterWal:
    def __init__(self, out_dir: Path, fsync: bool = True):
        self.out_dir = Path(out_dir)
        self.dir = self.out_dir / WAL_DIR
        self._fsync = fsync
        self._segment = 0
        self._file = None
        self._applied = None
        self._unsynced = 0
        self._fsync_pool: ThreadPoolExecutor | None = None
        self.appended = 0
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
            for reg in _read_segment(path):
                key = (reg.robot_id, reg.boot_id)
                if reg.seq <= rec.streams.get(key, -1):
                    continue  # cannot happen with one writer; never apply twice
                rec.streams[key] = reg.seq
                rec.tail.append(reg)
                rec.last[reg.robot_id] = encode(reg)
        applied_path = self.out_dir / APPLIED_NAME
        try:
            recorded = _recorded_keys(applied_path)
            self._applied = open(applied_path, "a")  # noqa: SIM115 - kept open for appends
            missing = [r for r in rec.tail if (r.robot_id, r.boot_id, r.seq) not in recorded]
            for reg in missing:
                self._write_applied(reg)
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

    def _open_segment(self) -> None:
        self._file = open(self.dir / f"seg-{self._segment:08d}.bin", "ab")  # noqa: SIM115

    # -- appending ------------------------------------------------------------------------
    def append(self, reg: Registration) -> bytes:
        """Log one applied registration (and its applied record); durable at `sync`.
        Returns its encoding."""
        payload = encode(reg)
        try:
            self._file.write(_frame(payload))
            self._file.flush()
            self._write_applied(reg)
        except OSError as e:
            raise WalError(f"write-ahead log {self.dir}: write failed: {e}") from e
        self._unsynced += 1
        self.appended += 1
        return payload

    def _write_applied(self, reg: Registration) -> None:
        self._applied.write(json.dumps({"robot": reg.robot_id, "boot": reg.boot_id,
                                        "seq": reg.seq, "t": time.time()}) + "\n")

    def sync(self) -> None:
        """fsync what was appended since the last call (once per batch, before the acks)."""
        if not self._unsynced:
            return
        try:
            self._applied.flush()
            if self._fsync:
                # the two files concurrently: their fsyncs then share one ext4 journal
                # commit (measured under load: p50 0.9-1.4 ms vs 8.9 ms one after the other)
                if self._fsync_pool is None:
                    self._fsync_pool = ThreadPoolExecutor(1, thread_name_prefix="wal-fsync")
                applied = self._fsync_pool.submit(os.fsync, self._applied.fileno())
                os.fsync(self._file.fileno())
                applied.result()
        except OSError as e:
            raise WalError(f"write-ahead log {self.dir}: fsync failed: {e}") from e
        self._unsynced = 0

    # -- checkpoints ----------------------------------------------------------------------
    def rotate(self) -> int:
        """Close the current segment and open the next; returns the closed one's number:
        a snapshot taken now covers every segment <= it. Writer thread only."""
        self.sync()
        self._file.close()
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
        _fsync_path(tmp)
        os.replace(tmp, last_path)
        _fsync_path(snap)
        _atomic_write(self.dir / "CHECKPOINT", f"{segment}\n")
        for k, path in self._segments():
            if k <= segment:
                path.unlink(missing_ok=True)
        for p in self.dir.glob("snap-*"):
            if not p.name.startswith(f"snap-{segment}."):
                p.unlink(missing_ok=True)

    def close(self) -> None:
        self.sync()
        if self._fsync_pool is not None:
            self._fsync_pool.shutdown()
        for f in (self._file, self._applied):
            if f is not None and not f.closed:
                f.close()


def _recorded_keys(path: Path) -> set[tuple[str, str, int]]:
    found = set()
    if not path.exists():
        return found
    for line in path.read_text(errors="replace").splitlines():
        try:
            obj = json.loads(line)
            found.add((str(obj["robot"]), str(obj["boot"]), int(obj["seq"])))
        except (ValueError, KeyError, TypeError):
            continue  # a torn last line
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        # a torn last line (killed mid-write): cut it; its entry is in the log, and gets a
        # whole line again from the recovery
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)
    return found


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
