"""The CRC-framed record file shared by the center's WAL and the agent's outbox: records come
back in order; a torn, corrupt or refused record ends the file and is cut off."""

from mrmap.protocol.record_log import HEADER, frame, read_records


def _read(path, refuse=None):
    got = []

    def accept(kind, payload):
        if payload == refuse:
            return False
        got.append((kind, payload))
        return True
    return got, read_records(path, accept)


def test_records_come_back_in_order(tmp_path):
    path = tmp_path / "log.bin"
    path.write_bytes(frame(b"R", b"one") + frame(b"A", b"") + frame(b"R", b"three"))
    got, cut = _read(path)
    assert got == [(b"R", b"one"), (b"A", b""), (b"R", b"three")]
    assert cut == 0


def test_a_torn_tail_is_cut_and_appends_continue_after_the_last_good_record(tmp_path):
    path = tmp_path / "log.bin"
    good = frame(b"R", b"one")
    path.write_bytes(good + frame(b"R", b"two")[:-1])  # killed mid-write
    got, cut = _read(path)
    assert got == [(b"R", b"one")]
    assert cut == HEADER.size + len(b"two") - 1
    assert path.read_bytes() == good
    with open(path, "ab") as f:
        f.write(frame(b"R", b"two"))
    assert _read(path)[0] == [(b"R", b"one"), (b"R", b"two")]


def test_a_corrupt_or_refused_record_ends_the_file(tmp_path):
    path = tmp_path / "log.bin"
    flipped = bytearray(frame(b"R", b"two"))
    flipped[-1] ^= 0x01
    path.write_bytes(frame(b"R", b"one") + bytes(flipped) + frame(b"R", b"three"))
    assert _read(path)[0] == [(b"R", b"one")]
    path.write_bytes(frame(b"R", b"one") + frame(b"R", b"bad") + frame(b"R", b"three"))
    got, cut = _read(path, refuse=b"bad")
    assert got == [(b"R", b"one")] and cut > 0
    assert _read(tmp_path / "missing.bin") == ([], 0)
