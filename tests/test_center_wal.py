"""The center's write-ahead log (issue 6 §2-3) without Zenoh: registrations applied by the
writer are logged before their acks; a "crashed" center (files left open, no final save)
recovers the same map and ledger from checkpoint + log tail, writes no applied record twice,
and fills in a record a kill lost."""

import json
import queue

import numpy as np

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.center.intake import QueuedRegistration
from mrmap.center.ledger import RegistrationLedger, Verdict
from mrmap.center.server import _recover
from mrmap.center.stats import CenterCounters
from mrmap.center.wal import CenterWal
from mrmap.center.writer import MapWriter, TileCache
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Registration, Scan
from mrmap.protocol.registration_records import APPLIED_NAME, RegistrationRecords, applied_path

CONFIG = CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),))


class _Link:
    def __init__(self):
        self.acks = []

    def publish_tile(self, tile, payload):
        pass

    def publish_ack(self, robot_id, payload):
        self.acks.append(payload)

    def publish_stats(self, payload):
        pass

    def publish_meta(self, payload):
        pass


def _reg(seq, boot="bootA"):
    scan = Scan(0.0, -1.5, 3.0 / 90, 0.1, 30.0, np.full(91, 2.0 + 0.01 * seq, dtype=np.float32))
    return Registration("r0", boot, seq, float(seq), (0.05 * seq, 0.0, 0.01 * seq),
                        (0.0, 0.0, 0.0), scan)


def _store():
    g = CONFIG.grid
    return TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))


def _writer(tmp_path, store, ledger, wal):
    return MapWriter(store, RegisterConfig(), queue.Queue(), ledger, CenterCounters(), _Link(),
                     TileCache(), 20.0, 1.0, tmp_path, 0.0, wal=wal)


def _apply(writer, ledger, regs):
    for reg in regs:
        assert ledger.admit(reg.robot_id, reg.boot_id, reg.seq) is Verdict.ACCEPT
    writer._apply([QueuedRegistration(r, 0.0) for r in regs])
    writer._publish_acks()


def _dense(store):
    return store.dense(0)[0]


def _applied_keys(tmp_path):
    rows = [json.loads(x) for x in (tmp_path / APPLIED_NAME).read_text().splitlines()]
    return [(r["robot"], r["boot"], r["seq"]) for r in rows]


def _wal(tmp_path):
    """A WAL with the fault harness's applied-records observer plugged in."""
    return CenterWal(tmp_path, records=RegistrationRecords(applied_path(tmp_path)))


def _restart(tmp_path):
    ledger = RegistrationLedger()
    wal = _wal(tmp_path)
    store = _recover(wal, _store(), ledger, CONFIG)
    return store, ledger, wal


def test_replay_restores_map_and_ledger_without_duplicate_records(tmp_path):
    ledger, wal = RegistrationLedger(), _wal(tmp_path)
    wal.recover()
    store = _store()
    writer = _writer(tmp_path, store, ledger, wal)
    _apply(writer, ledger, [_reg(s) for s in range(6)])
    writer.save()  # checkpoint: segments up to here are folded into the snapshot
    _apply(writer, ledger, [_reg(s) for s in range(6, 10)])  # the log tail
    expected = _dense(store)
    assert not list((tmp_path / "wal").glob("seg-00000000.bin"))  # truncated by the checkpoint
    # "kill -9": nothing closed, no final save
    store2, ledger2, wal2 = _restart(tmp_path)
    np.testing.assert_allclose(_dense(store2), expected, atol=1e-5)
    assert ledger2.applied_seq("r0", "bootA") == 9
    assert ledger2.pop_acks() == [("r0", "bootA", 9)]  # re-acked at once
    assert ledger2.admit("r0", "bootA", 7) is Verdict.DUPLICATE  # a resend is deduped
    assert ledger2.admit("r0", "bootA", 10) is Verdict.ACCEPT  # not a seq_gap
    assert _applied_keys(tmp_path) == [("r0", "bootA", s) for s in range(10)]
    # carries on, and a second restart still has all of it
    writer2 = _writer(tmp_path, store2, ledger2, wal2)
    writer2._apply([QueuedRegistration(_reg(10), 0.0)])
    writer2._publish_acks()
    store3, ledger3, _ = _restart(tmp_path)
    assert ledger3.applied_seq("r0", "bootA") == 10
    np.testing.assert_allclose(_dense(store3), _dense(store2), atol=1e-5)
    assert _applied_keys(tmp_path) == [("r0", "bootA", s) for s in range(11)]


def test_a_record_lost_to_a_kill_is_written_on_recovery_and_a_torn_log_is_cut(tmp_path):
    ledger, wal = RegistrationLedger(), _wal(tmp_path)
    wal.recover()
    writer = _writer(tmp_path, _store(), ledger, wal)
    _apply(writer, ledger, [_reg(s) for s in range(3)])
    # the kill came after seq 2's log entry but mid-way through its record line
    path = tmp_path / APPLIED_NAME
    text = path.read_text()
    path.write_text(text[: text.rindex('{"robot"') + 10])
    with open(next((tmp_path / "wal").glob("seg-*.bin")), "ab") as f:
        f.write(b"\x99\x00\x00\x00torn")
    _, ledger2, _ = _restart(tmp_path)
    assert ledger2.applied_seq("r0", "bootA") == 2
    assert sorted(_applied_keys(tmp_path)) == [("r0", "bootA", s) for s in range(3)]


def test_floor_seq_lets_the_stream_skip_what_the_sender_dropped():
    led = RegistrationLedger()
    assert led.admit("r0", "b", 0) is Verdict.ACCEPT
    assert led.admit("r0", "b", 5) is Verdict.GAP
    assert led.admit("r0", "b", 5, floor_seq=4) is Verdict.GAP  # 4 must come first
    assert led.admit("r0", "b", 4, floor_seq=4) is Verdict.ACCEPT
    assert led.skipped == 3
    assert led.admit("r0", "b", 5, floor_seq=4) is Verdict.ACCEPT


def test_without_an_observer_no_records_are_written(tmp_path):
    ledger, wal = RegistrationLedger(), CenterWal(tmp_path)
    wal.recover()
    writer = _writer(tmp_path, _store(), ledger, wal)
    _apply(writer, ledger, [_reg(s) for s in range(3)])
    assert ledger.applied_seq("r0", "bootA") == 2
    assert not (tmp_path / APPLIED_NAME).exists()
    wal.close()
