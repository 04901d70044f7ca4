"""Registration ledgers for checking exactly-once from outside: one JSON line
`{"robot","boot","seq","t"}` per registration, appended across restarts.

The exactly-once core does not write them itself: the fault harness (`mrmap faults`, the
durable-process tests) plugs them in (`mrmap center --ledger`, `mrmap agent --ledger`) as
observers, and `deploy/netns/ledger.py` compares them. An agent's records say when a
registration was CREATED (never on a resend): `registrations_created_<robot>.jsonl`; the
center's when it was APPLIED: `registrations_applied.jsonl`. A torn last line (kill -9
mid-write) is cut on open, and `ensure` writes a record only if the file lacks it, so a kill
between the core's own write and its record leaves no hole.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from .errors import MrmapError
from .messages import Registration

APPLIED_NAME = "registrations_applied.jsonl"
RecordKey = tuple[str, str, int]  # (robot, boot, seq)


class RecordsError(MrmapError):
    """A ledger file cannot be opened or written; names the file."""


def created_path(out_dir: Path, robot_id: str) -> Path:
    """`<out>/registrations_created_<robot>.jsonl` (one file per robot: agents may share an
    out folder)."""
    return Path(out_dir) / f"registrations_created_{robot_id}.jsonl"


def applied_path(out_dir: Path) -> Path:
    return Path(out_dir) / APPLIED_NAME


class RegistrationRecords:
    """One ledger file, open for appends (see the module docstring)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.known: set[RecordKey] = set()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.exists():
                data = self.path.read_bytes()
                if data and not data.endswith(b"\n"):
                    with open(self.path, "r+b") as f:
                        f.truncate(data.rfind(b"\n") + 1)
                for line in data.splitlines():
                    try:
                        obj = json.loads(line)
                        self.known.add((str(obj["robot"]), str(obj["boot"]), int(obj["seq"])))
                    except (ValueError, KeyError, TypeError):
                        continue  # the torn last line
            self._file = open(self.path, "a")  # noqa: SIM115 - kept open for appends
        except OSError as e:
            raise RecordsError(f"registration records {self.path}: {e}") from e

    def record(self, reg: Registration, flush: bool = True) -> None:
        """Append reg's line; flushed into the OS at once (a kill -9 of this process keeps
        it) unless flush is False (the center flushes a batch at its log's sync)."""
        try:
            self._file.write(json.dumps({"robot": reg.robot_id, "boot": reg.boot_id,
                                         "seq": reg.seq, "t": time.time()}) + "\n")
            if flush:
                self._file.flush()
        except OSError as e:
            raise RecordsError(f"registration records {self.path}: write failed: {e}") from e
        self.known.add((reg.robot_id, reg.boot_id, reg.seq))

    def ensure(self, reg: Registration) -> None:
        """Record reg unless the file already has it."""
        if (reg.robot_id, reg.boot_id, reg.seq) not in self.known:
            self.record(reg)

    def flush(self) -> None:
        try:
            self._file.flush()
        except OSError as e:
            raise RecordsError(f"registration records {self.path}: write failed: {e}") from e

    def sync(self) -> None:
        """Flush and fsync the file (the center's, beside its write-ahead log's fsync)."""
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as e:
            raise RecordsError(f"registration records {self.path}: fsync failed: {e}") from e

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
