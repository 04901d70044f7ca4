"""Exactly-once accounting of a run from the JSON-lines files the agents and the center write.

The interface (agents and center write these; this module only reads them):

- every agent, under its `--out DIR`: `registrations_created.jsonl` (or
  `registrations_created_<robot>.jsonl`), one line per registration when it is CREATED
  (first send only, never for a resend):
  `{"robot": "r0", "boot": "<boot id>", "seq": 17, "t": <unix time, s>}`
- the center, under its `--out DIR`: `registrations_applied.jsonl`, one line per registration
  APPLIED to the map (RegisterScan done; written with the write-ahead log, before the ack):
  `{"robot": "r0", "boot": "<boot id>", "seq": 17, "t": <unix time, s>}`. A center that
  rebuilds its map from its log after a restart must not write the replayed entries again
  (or must mark them `"replay": true`; such lines are skipped here).

Restarted processes append to the same files. A torn last line (a kill -9 mid-write) is
ignored; any other malformed line is an error naming the file and line.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from mrmap.deploy.netns.errors import NetnsError

CREATED_GLOB = "registrations_created*.jsonl"
APPLIED_GLOB = "registrations_applied*.jsonl"

RegKey = tuple[str, str, int]  # (robot, boot, seq)


class MissingLedgerError(NetnsError):
    """The agents' or the center's registration files are not there; names what is missing."""


@dataclass(frozen=True)
class Row:
    key: RegKey
    t: float


@dataclass(frozen=True)
class Accounting:
    """created: distinct registrations created; applied: distinct ones of those applied;
    duplicated: extra applications of an already applied one; lost: created, never applied;
    unknown: applied but never created (must be 0); recovery_s: after the last heal, seconds
    until everything created before it was applied (None: no heal, or something was lost)."""

    created: int
    applied: int
    duplicated: int
    lost: int
    unknown: int
    recovery_s: float | None

    def as_dict(self) -> dict:
        return asdict(self)


def read_rows(paths: Iterable[Path]) -> list[Row]:
    rows = []
    for path in sorted(paths):
        lines = path.read_text(errors="replace").split("\n")
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
                if obj.get("replay"):
                    continue
                rows.append(Row((str(obj["robot"]), str(obj["boot"]), int(obj["seq"])),
                                float(obj["t"])))
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                if number == len(lines):
                    continue  # a last line without its newline: torn by a killed writer
                raise NetnsError(f"{path}:{number}: not a registration record ({exc}): "
                                 f"{line[:120]!r}") from None
    return rows


def find_files(out: Path) -> tuple[list[Path], list[Path]]:
    """(created files, applied files) anywhere under a run's output folder."""
    return sorted(out.rglob(CREATED_GLOB)), sorted(out.rglob(APPLIED_GLOB))


def require_files(out: Path) -> tuple[list[Path], list[Path]]:
    created, applied = find_files(out)
    missing = []
    if not created:
        missing.append(f"no agent wrote {CREATED_GLOB} under its --out (looked in {out})")
    if not applied:
        missing.append(f"the center wrote no {APPLIED_GLOB} under its --out (looked in {out})")
    if missing:
        raise MissingLedgerError(
            "cannot check exactly-once: " + "; ".join(missing)
            + ". See deploy/netns/ledger.py for the expected JSON-lines records.")
    return created, applied


def account(created: Sequence[Row], applied: Sequence[Row],
            heal_times: Sequence[float] = ()) -> Accounting:
    """Compare created and applied records (see Accounting)."""
    created_t: dict[RegKey, float] = {}
    for row in created:
        created_t.setdefault(row.key, row.t)
    counts = Counter(row.key for row in applied)
    first_applied: dict[RegKey, float] = {}
    for row in applied:
        first_applied[row.key] = min(first_applied.get(row.key, row.t), row.t)
    applied_ok = [k for k in created_t if k in counts]
    lost = [k for k in created_t if k not in counts]
    recovery = None
    if heal_times and not lost:
        heal = max(heal_times)
        before = [first_applied[k] for k, t in created_t.items() if t <= heal]
        recovery = max([0.0] + [t - heal for t in before])
    return Accounting(
        created=len(created_t),
        applied=len(applied_ok),
        duplicated=sum(counts[k] - 1 for k in applied_ok),
        lost=len(lost),
        unknown=sum(1 for k in counts if k not in created_t),
        recovery_s=recovery,
    )


def account_run(out: Path, heal_times: Sequence[float] = ()) -> Accounting:
    """Accounting of the run whose processes wrote under `out`; MissingLedgerError if the
    files are not there."""
    created, applied = require_files(out)
    return account(read_rows(created), read_rows(applied), heal_times)


def all_applied(out: Path) -> bool | None:
    """Whether every created registration so far was applied (None: no files to tell)."""
    created, applied = find_files(out)
    if not created or not applied:
        return None
    done = {r.key for r in read_rows(applied)}
    return all(r.key in done for r in read_rows(created))
