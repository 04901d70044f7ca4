"""Where a registration's time goes inside the center, per stage [ms in the summary]:

* ``to_center``: the agent's capture (`Registration.sent_at`) -> the intake's callback has it
  (the agent's matching, its put, the link and Zenoh's delivery to Python);
* ``queued``: the intake -> the writer takes its batch (waits behind the writer's work);
* ``apply``: the batch taken -> RegisterScan done for the whole batch;
* ``tiles``: -> the batch's changed tiles published;
* ``sync``: -> the write-ahead log's fsync of the batch done (acks wait for it);
* ``ack``: -> the acks published.

Why: a tail in the agent's capture -> ack latency is only fixable once the stage it comes
from is known. Each registration's instants are wall-clock Unix seconds (the agents' clock on
the same host), kept for at most MAX_RECORDS registrations, so a run's first ones are all
there; `summary()` gives p50 / p99 / max per stage and the records for a benchmark to join
with the agents' own. Per batch also the writer thread's own scheduler account from taken to
acked (center/thread_sched.py: on CPU, waiting for a core; the rest of that span it was
blocked: GIL, fsync, a put), so a slow batch says whose turn it waited for.
"""

from __future__ import annotations

import threading
import time

from .thread_sched import thread_sched_ns

MAX_RECORDS = 100_000
STAGES = ("to_center", "queued", "apply", "tiles", "sync", "ack")


class StageClock:
    """Instants of each registration through the writer; called only on the writer thread
    (`record_batch`), read at shutdown (`summary`)."""

    def __init__(self, max_records: int = MAX_RECORDS):
        self._max = max_records
        self._lock = threading.Lock()
        # (robot_id, seq, sent_at, received_at, taken, applied, tiles_out, synced, acked) [s]
        self._records: list[tuple] = []
        # per record: the writer's [on-CPU, run-queue wait] ms from taken to acked
        self._sched: list[list[float]] = []
        self._sched_at_taken: tuple[int, int] | None = None
        self._saves: list[list[float]] = []  # [started, written] [s, Unix] of periodic saves
        self._installs: list[list[float]] = []  # [started, done] [s, Unix] of re-render installs

    def batch_taken(self) -> float:
        """The writer took a batch: its instant [s, Unix], and its scheduler account now."""
        self._sched_at_taken = thread_sched_ns()
        return time.time()

    def record_batch(self, batch, taken: float, applied: float, tiles_out: float,
                     synced: float, acked: float) -> None:
        """One writer batch (QueuedRegistration items) and the writer's instants [s, Unix];
        called on the writer thread right after its acks (the account's end)."""
        before, after = self._sched_at_taken, thread_sched_ns()
        self._sched_at_taken = None
        sched = [round((b - a) / 1e6, 3) for a, b in zip(before, after, strict=True)] \
            if before is not None and after is not None else []
        with self._lock:
            room = self._max - len(self._records)
            for item in batch[:max(0, room)]:
                reg = item.registration
                self._records.append((reg.robot_id, reg.seq, reg.sent_at, item.received_at,
                                      taken, applied, tiles_out, synced, acked))
                self._sched.append(sched)

    def record_save(self, started: float, written: float) -> None:
        """A periodic map save (copied on the writer, written by the saver) [s, Unix]."""
        with self._lock:
            if len(self._saves) < self._max:
                self._saves.append([started, written])

    def record_install(self, started: float, done: float) -> None:
        """The writer installed re-rendered tiles (center.loop_closure_thread) [s, Unix]."""
        with self._lock:
            if len(self._installs) < self._max:
                self._installs.append([started, done])

    def summary(self) -> dict:
        """{"stages_ms": {stage: {"p50", "p99", "max", "n"}}, "records": [...]} (records'
        instants in Unix seconds, fields named in "fields")."""
        with self._lock:
            records = list(self._records)
            sched = list(self._sched)
            saves = list(self._saves)
            installs = list(self._installs)
        durations: dict[str, list[float]] = {s: [] for s in STAGES}
        for _rid, _seq, sent, received, taken, applied, tiles, synced, acked in records:
            steps = (received - sent if sent > 0 else None, taken - received,
                     applied - taken, tiles - applied, synced - tiles, acked - synced)
            for stage, seconds in zip(STAGES, steps, strict=True):
                if seconds is not None:
                    durations[stage].append(seconds)
        return {"stages_ms": {s: _percentiles_ms(v) for s, v in durations.items() if v},
                "fields": ["robot_id", "seq", "sent_at", "received_at", "taken", "applied",
                           "tiles_out", "synced", "acked"],
                "records": [list(r) for r in records],
                # per record: the writer's [on-CPU, run-queue wait] ms of its batch ([]:
                # not kept by this kernel)
                "writer_sched_fields": ["on_cpu_ms", "runq_ms"], "writer_sched": sched,
                "saves": saves, "installs": installs}


def _percentiles_ms(values: list[float]) -> dict:
    v = sorted(values)
    return {"p50": round(1e3 * v[len(v) // 2], 3),
            "p99": round(1e3 * v[min(len(v) - 1, int(0.99 * len(v)))], 3),
            "max": round(1e3 * v[-1], 3), "n": len(v)}
