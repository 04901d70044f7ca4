"""The wire protocol's test vectors (tests/data/vectors/, msgpack bytes beside their JSON
reading) and docs/protocol.md: the codec reads every valid vector to its fields, writes the
fields back to the same bytes, refuses every bad one; the committed files are what
`python -m mrmap.protocol.docgen` generates from protocol/ (so neither can drift from the code)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import msgpack
import numpy as np
import pytest

from mrmap.protocol import codec, docgen, keys
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Scan

VECTORS = Path(__file__).parent / "data" / "vectors"
NAMES = sorted(p.stem for p in VECTORS.glob("*.json"))


def test_there_are_vectors_of_every_message_type():
    types = {json.loads((VECTORS / f"{n}.json").read_text())["type"] for n in NAMES}
    assert types == set(codec.MESSAGE_TYPES)
    assert any(n.startswith("bad_") for n in NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_vector(name):
    reading = json.loads((VECTORS / f"{name}.json").read_text())
    payload = (VECTORS / f"{name}.msgpack").read_bytes()
    cls = codec.MESSAGE_TYPES[reading["type"]]
    if "error" in reading:
        with pytest.raises(DecodeError, match=reading["error"]):
            codec.decode(payload, expected_type=cls)
        return
    msg = codec.decode(payload, expected_type=cls)
    assert docgen.to_reading(msg) == reading["fields"]
    if reading.get("read_only"):  # an older version's bytes: written today in the current one
        assert docgen.to_reading(codec.decode(codec.encode(msg))) == reading["fields"]
    else:
        assert codec.encode(docgen.from_reading(cls, reading["fields"])) == payload
    parsed, _ = codec.decode_for_key(reading["key"], payload)
    assert codec.KIND_TYPES[parsed.kind] is cls


def _same_tile(a, b) -> bool:
    return (dataclasses.replace(a, data=None) == dataclasses.replace(b, data=None)
            and np.array_equal(a.data, b.data))


def test_the_tile_is_written_compressed_and_its_older_raw_form_still_reads():
    new = (VECTORS / "tile.msgpack").read_bytes()
    old = (VECTORS / "tile_v1.msgpack").read_bytes()
    assert msgpack.unpackb(new)["v"] == 2 and msgpack.unpackb(new)["data"]["codec"] == "lz4"
    assert msgpack.unpackb(old)["v"] == 1 and "codec" not in msgpack.unpackb(old)["data"]
    assert len(new) < len(old)
    a, b = codec.decode(new), codec.decode(old)
    assert _same_tile(a, b) and a.data.dtype == np.float32 and a.data.shape == (8, 8)
    assert codec.encode(b, compress_tiles=False) == old  # the previous protocol's bytes


def test_a_scan_without_mount_is_a_laser_at_the_base_and_its_bytes_are_unchanged():
    reading = json.loads((VECTORS / "scan.json").read_text())
    scan = codec.decode((VECTORS / "scan.msgpack").read_bytes())
    assert scan.mount == (0.0, 0.0, 0.0)
    assert b"mount" not in (VECTORS / "scan.msgpack").read_bytes()
    mounted = codec.decode((VECTORS / "scan_mounted.msgpack").read_bytes())
    assert mounted.mount == (0.25, -0.125, 0.5)
    assert dataclasses.replace(mounted, mount=(0.0, 0.0, 0.0)).angle_min == \
        reading["fields"]["angle_min"]


def test_generated_files_are_up_to_date():
    assert docgen.main(["--check"]) == 0, "run python -m mrmap.protocol.docgen"
    assert (docgen.DOC_PATH).read_text() == docgen.render()


def test_every_field_and_key_is_documented():
    for cls in codec.MESSAGE_TYPES.values():
        for f in dataclasses.fields(cls):
            assert (cls, f.name) in docgen.FIELD_DOCS, f"{cls.__name__}.{f.name} undocumented"
    assert set(docgen.KEY_DOCS) == set(keys.KeyKind)


def test_a_mounted_laser_is_mapped_in_its_own_frame():
    from mrmap.robot_agent.sources import Frame, sensor_frame

    scan = Scan(1.0, 0.0, 0.1, 0.1, 10.0, np.ones(3, dtype=np.float32), (0.5, 0.0, 0.0))
    f = sensor_frame(Frame(1.0, scan, (1.0, 2.0, np.pi / 2), None, 0.0))
    assert f.scan.mount == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(f.odom_pose, (1.0, 2.5, np.pi / 2), atol=1e-12)
    same = Frame(1.0, dataclasses.replace(scan, mount=(0.0, 0.0, 0.0)), (1.0, 2.0, 0.0), None,
                 0.0)
    assert sensor_frame(same) is same
