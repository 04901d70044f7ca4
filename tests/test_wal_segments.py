"""center/wal_segments.py through the center's WAL: segments prepared full of zeros are
overwritten in place (their size stays), their zero tail is no torn record, a record beyond
the zeros is still logged, a real torn record after them is still cut, a closed segment is
cut to its records and an unused prepared segment is removed at close."""

import logging

import numpy as np

from mrmap.center.wal import CenterWal
from mrmap.center.wal_segments import is_zero_tail, prepare_segment
from mrmap.protocol.messages import Registration, Scan


def _reg(seq):
    scan = Scan(0.0, -1.5, 3.0 / 90, 0.1, 30.0, np.full(91, 2.0, dtype=np.float32))
    return Registration("r0", "bootA", seq, float(seq), (0.05 * seq, 0.0, 0.0),
                        (0.0, 0.0, 0.0), scan)


def _log(wal, seqs):
    for s in seqs:
        wal.append(_reg(s))
    wal.sync()


def test_a_prepared_segment_is_overwritten_in_place_and_recovers_silently(tmp_path, caplog):
    size = 64 << 10
    wal = CenterWal(tmp_path, prepared_bytes=size)
    wal.recover()
    _log(wal, range(5))
    segs = sorted((tmp_path / "wal").glob("seg-*.bin"))
    assert [p.stat().st_size for p in segs] == [size, size]  # the open one + the next, ready
    wal._file.close()  # a kill: no close(), the next segment stays behind
    caplog.set_level(logging.WARNING, logger="mrmap.center")
    rec = CenterWal(tmp_path, prepared_bytes=size).recover()
    assert [r.seq for r in rec.tail] == list(range(5))
    assert rec.streams == {("r0", "bootA"): 4}
    assert "torn" not in caplog.text  # zeros after the last record are not a torn tail


def test_records_beyond_the_zeros_and_a_torn_tail(tmp_path, caplog):
    wal = CenterWal(tmp_path, prepared_bytes=256)  # smaller than one record
    wal.recover()
    _log(wal, range(3))
    path = wal._segment_path(wal._segment)
    wal._file.close()
    with open(path, "ab") as f:
        f.write(b"\x99\x00\x00\x00torn")  # a kill mid-way through a record
    caplog.set_level(logging.WARNING, logger="mrmap.center")
    rec = CenterWal(tmp_path, prepared_bytes=256).recover()
    assert [r.seq for r in rec.tail] == [0, 1, 2]
    assert "torn tail" in caplog.text


def test_close_removes_the_unused_prepared_segment_and_a_restart_continues(tmp_path):
    wal = CenterWal(tmp_path, prepared_bytes=4096)
    wal.recover()
    _log(wal, range(2))
    wal.rotate()
    _log(wal, range(2, 4))
    wal.close()
    names = sorted(p.name for p in (tmp_path / "wal").glob("seg-*.bin"))
    assert names == ["seg-00000000.bin", "seg-00000001.bin"]  # seg 2 (prepared) removed
    sizes = [(tmp_path / "wal" / n).stat().st_size for n in names]
    assert all(0 < s < 4096 for s in sizes)  # closed segments keep their records, not zeros
    wal2 = CenterWal(tmp_path, prepared_bytes=4096)
    rec = wal2.recover()
    assert [r.seq for r in rec.tail] == [0, 1, 2, 3]
    _log(wal2, [4])
    assert [r.seq for r in wal2.registrations()] == [0, 1, 2, 3, 4]
    wal2.close()


def test_prepare_segment_refuses_an_existing_file_and_zero_tails(tmp_path):
    path = tmp_path / "seg.bin"
    prepare_segment(path, 3000)
    assert path.read_bytes() == bytes(3000)
    try:
        prepare_segment(path, 10)
    except FileExistsError:
        pass
    else:
        raise AssertionError("an existing segment was prepared over")
    assert is_zero_tail(bytes(7)) and is_zero_tail(b"")
    assert not is_zero_tail(b"\0\0x\0")
