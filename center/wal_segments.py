"""Write-ahead log segments written full of zeros ahead of use, so that the per-batch sync is
an `fdatasync` of blocks the file system already holds.

Rule: a prepared segment is created, filled with PREPARED_BYTES zero bytes, and made durable
(the file, then its directory) on a helper thread before its first record; records then
overwrite those zeros from the start. Why: an fsync of an appended file must commit the
file system's journal (its size and blocks changed), and on a shared ext4 disk that commit
waits for every other writer's data in the transaction; an overwrite changes no metadata
that fdatasync must write, so it needs only the data and the device's flush (measured in
docs/results.md, `bench.wal_sync`). fdatasync still writes the
size if a segment outgrows its zeros, so a record beyond them is as durable, only slower.

A segment's zero tail is not a torn record: the reader stops at it (record_log's framing never
takes zeros for a record: the CRC of a zero header does not match) and says nothing.
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

PREPARED_BYTES = 2 << 20  # a segment lives one save period; beyond its zeros it grows
_CHUNK = 1 << 20


def prepare_segment(path: Path, size: int = PREPARED_BYTES) -> None:
    """Create `path` (it must not exist) holding `size` zero bytes, durable with its entry
    in the directory."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        zeros = bytes(min(size, _CHUNK))
        left = size
        while left > 0:
            left -= os.write(fd, zeros[:left])
        os.fsync(fd)
    finally:
        os.close(fd)
    fsync_path(path.parent)


def fsync_path(path: Path) -> None:
    """fsync a file or a folder (a folder's fsync makes the names made in it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def is_zero_tail(data: bytes) -> bool:
    """True when `data` (a segment's bytes after its last intact record) are all zero."""
    return not data.strip(b"\0")


class SegmentPreparer:
    """Prepares the next segment on a helper thread while the current one is written."""

    def __init__(self, size: int = PREPARED_BYTES):
        self.size = size
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="wal-prepare")
        self._pending: dict[Path, Future] = {}

    def start(self, path: Path) -> None:
        """Begin preparing `path` (a segment number not yet used)."""
        if path not in self._pending:
            self._pending[path] = self._pool.submit(prepare_segment, path, self.size)

    def take(self, path: Path) -> bool:
        """Wait until `path` is prepared (preparing it now if it was not started); False if
        it could not be (it exists already, or the disk refused): append to it instead."""
        future = self._pending.pop(path, None)
        try:
            if future is None:
                prepare_segment(path, self.size)
            else:
                future.result()
        except OSError:
            return False
        return True

    def trim(self, path: Path, used: int) -> None:
        """Cut a closed segment's unused zeros (on the helper thread: the records before
        `used` are durable already, and a crash before the cut only leaves zeros to skip)."""
        self._pool.submit(_truncate, path, used)

    def close(self) -> None:
        """Stop, and delete the segments prepared but never taken (they hold no record)."""
        self._pool.shutdown(wait=True)
        for path, future in self._pending.items():
            if future.exception() is None:
                path.unlink(missing_ok=True)
        self._pending.clear()


def _truncate(path: Path, used: int) -> None:
    try:
        os.truncate(path, used)
    except OSError:
        pass  # its zeros stay: read as the end of its records
