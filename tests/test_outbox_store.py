"""The agent's durable outbox (issue 6 §1): survives a "crash" (reopen without acks), keeps
order, resends the earlier boot's pending ones, is bounded with drop-oldest counted, cuts a
torn tail, compacts; and the created-records file."""

import json
import time

import numpy as np
import pytest

from mrmap.protocol.messages import Registration, Scan
from mrmap.protocol.registration_records import RegistrationRecords
from mrmap.robot_agent.outbox_store import (
    DurableOutbox,
    OutboxStoreError,
    outbox_path,
)


def _reg(boot, seq, robot="r0"):
    scan = Scan(0.0, -1.0, 0.1, 0.1, 30.0, np.full(21, 2.0 + seq, dtype=np.float32))
    return Registration(robot, boot, seq, float(seq), (seq * 0.1, 0.0, 0.0), (0.0, 0.0, 0.0),
                        scan)


def _fill(box, n, now=0.0):
    return [box.add(_reg(box.boot_id, box.next_seq), now) for _ in range(n)]


def test_pending_survive_a_crash_in_order_and_are_due_at_once(tmp_path):
    path = outbox_path(tmp_path, "r0")
    box = DurableOutbox(path, "bootA")
    _fill(box, 10)
    assert [r.seq for r in box.on_ack("bootA", 3)] == [0, 1, 2, 3]
    # "crash": no close, no fsync; a new boot opens the same file
    again = DurableOutbox(path, "bootB")
    assert again.reloaded == 6
    assert [(r.boot_id, r.seq) for r in again.pending()] == [("bootA", s) for s in range(4, 10)]
    np.testing.assert_array_equal(again.pending()[0].scan.ranges, _reg("bootA", 4).scan.ranges)
    # the earlier boot's are due for resend at once, under their original (boot, seq)
    assert [r.seq for r in again.due_for_resend(0.0, 5.0)] == list(range(4, 10))
    assert again.next_seq == 0
    _fill(again, 2, now=1.0)
    assert [r.seq for r in again.on_ack("bootA", 9)] == list(range(4, 10))
    assert [(r.boot_id, r.seq) for r in again.pending()] == [("bootB", 0), ("bootB", 1)]
    again.close()
    third = DurableOutbox(path, "bootC")
    assert [(r.boot_id, r.seq) for r in third.pending()] == [("bootB", 0), ("bootB", 1)]
    third.close()


def test_full_outbox_drops_the_oldest_counts_it_and_sets_the_floor(tmp_path):
    path = outbox_path(tmp_path, "r0")
    box = DurableOutbox(path, "bootA", max_pending=5)
    sent = _fill(box, 8)
    assert box.dropped == 3
    assert [r.seq for r in box.pending()] == [3, 4, 5, 6, 7]  # the newest kept
    assert sent[-1].floor_seq == 3
    assert all(r.floor_seq == 3 for r in box.resend_all(0.0))  # what is resent says so too
    reopened = DurableOutbox(path, "bootB", max_pending=5)
    assert [r.seq for r in reopened.pending()] == [3, 4, 5, 6, 7]
    assert all(r.floor_seq == 3 for r in reopened.resend_all(0.0))
    reopened.close()
    box.close()


def test_torn_tail_is_cut_and_compaction_keeps_only_pending(tmp_path):
    path = outbox_path(tmp_path, "r0")
    box = DurableOutbox(path, "bootA", compact_min=4)
    _fill(box, 6)
    box.on_ack("bootA", 1)
    size_before = path.stat().st_size
    box.on_ack("bootA", 4)  # 5 acked >= max(compact_min 4, 1 pending): compacted
    assert path.stat().st_size < size_before / 3  # only seq 5 is left in the file
    _fill(box, 1)
    box.on_ack("bootA", 5)
    box.close()
    with open(path, "ab") as f:
        f.write(b"\x50\x00\x00\x00garbage")  # a torn record
    again = DurableOutbox(path, "bootB")
    assert [r.seq for r in again.pending()] == [6]
    again.close()


def test_add_refuses_a_foreign_seq(tmp_path):
    box = DurableOutbox(outbox_path(tmp_path, "r0"), "bootA")
    with pytest.raises(OutboxStoreError, match="expected boot bootA seq 0"):
        box.add(_reg("bootA", 3), 0.0)
    box.close()


def test_created_records_append_and_fill_in_a_lost_line(tmp_path):
    path = tmp_path / "registrations_created.jsonl"
    rec = RegistrationRecords(path)
    rec.record(_reg("bootA", 0))
    rec.close()
    with open(path, "a") as f:
        f.write('{"robot": "r0", "bo')  # torn by a kill
    rec = RegistrationRecords(path)
    rec.ensure(_reg("bootA", 0))  # already there
    rec.ensure(_reg("bootA", 1))  # lost: written now
    rec.close()
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert [(r["boot"], r["seq"]) for r in rows] == [("bootA", 0), ("bootA", 1)]


def test_fsync_runs_beside_the_writer_and_close_leaves_nothing_unsynced(tmp_path, monkeypatch):
    """The batched fsync happens on the outbox's own thread (the matching thread must not
    wait for a disk), and close() fsyncs whatever is left."""
    import os as _os
    import threading as _threading

    synced_on = []
    real_fsync = _os.fsync

    def fsync(fd):
        synced_on.append(_threading.current_thread().name)
        real_fsync(fd)

    monkeypatch.setattr("mrmap.robot_agent.outbox_store.os.fsync", fsync)
    box = DurableOutbox(tmp_path / "o.bin", "boot", fsync_interval_s=0.0, fsync_every=1)
    box.add(_reg("boot", 0), 0.0)
    box.sync_if_due()
    deadline = time.monotonic() + 5
    while not synced_on and time.monotonic() < deadline:
        time.sleep(0.01)
    assert synced_on and synced_on[0].startswith("outbox-fsync"), synced_on
    box.add(_reg("boot", 1), 0.0)
    box.close()
    assert box.unsynced == 0
