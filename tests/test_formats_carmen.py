"""CARMEN log reader: excerpts of the real logs, hand-written ROBOTLASER1 lines, malformed
lines, relations files, and the full intel log against the datasets README counts."""

import gzip
import math

import numpy as np
import pytest
from conftest import DATASETS

from mrmap.protocol.carmen import (
    FLASER_NO_RETURN,
    LaserRecord,
    OdomRecord,
    iter_carmen,
    read_carmen,
    read_relations,
)
from mrmap.protocol.errors import FormatError

INTEL = DATASETS / "intel" / "intel.recon.clf.gz"
ACES = DATASETS / "aces" / "aces.recon.clf.gz"
CSAIL = DATASETS / "mit-csail" / "mit-csail.clf.gz"
needs = pytest.mark.skipif(not INTEL.exists(), reason="shared datasets not present")


def _excerpt(src, dst, lines=50, compress=False):
    with gzip.open(src, "rt") as f:
        text = "".join(line for _, line in zip(range(lines), f, strict=False))
    if compress:
        with gzip.open(dst, "wt") as g:
            g.write(text)
    else:
        dst.write_text(text)
    return text


@needs
def test_intel_excerpt_plain_and_gzip(tmp_path):
    text = _excerpt(INTEL, tmp_path / "a.clf")
    _excerpt(INTEL, tmp_path / "a.clf.gz", compress=True)
    plain = read_carmen(tmp_path / "a.clf")
    zipped = read_carmen(tmp_path / "a.clf.gz")
    lines = [ln.split() for ln in text.splitlines() if ln and not ln.startswith("#")]
    flaser = [t for t in lines if t[0] == "FLASER"]
    odom = [t for t in lines if t[0] == "ODOM"]
    assert len(plain.scans) == len(flaser) > 10 and plain.odom.shape == (len(odom), 4)
    for a, b in zip(plain.scans, zipped.scans, strict=True):
        np.testing.assert_array_equal(a.ranges, b.ranges)
        assert a.stamp == b.stamp
    first, tokens = plain.scans[0], flaser[0]
    assert first.stamp == float(tokens[-3])
    np.testing.assert_array_equal(first.ranges, np.array(tokens[2:182], dtype=np.float32))
    assert first.ranges.dtype == np.float32 and len(first.ranges) == 180
    assert first.angle_min == -math.pi / 2 and first.angle_increment == math.pi / 180
    assert first.range_max == FLASER_NO_RETURN
    np.testing.assert_array_equal(plain.scan_odom[0], [float(v) for v in tokens[185:188]])
    assert plain.odom[0].tolist() == [float(odom[0][7])] + [float(v) for v in odom[0][1:4]]
    assert plain.scan_stamps[0] == first.stamp


@needs
def test_max_range_and_no_return(tmp_path):
    _excerpt(INTEL, tmp_path / "a.clf", lines=20)
    assert read_carmen(tmp_path / "a.clf", max_range=30.0).scans[0].range_max == 30.0
    assert read_carmen(tmp_path / "a.clf", no_return=81.83).scans[0].range_max == 81.83
    assert read_carmen(tmp_path / "a.clf", no_return=81.83, max_range=40).scans[0].range_max == 40
    with pytest.raises(FormatError, match="max_range"):
        read_carmen(tmp_path / "a.clf", max_range=-1.0)


@needs
def test_csail_361_beams_and_aces(tmp_path):
    _excerpt(CSAIL, tmp_path / "c.clf", lines=30)
    log = read_carmen(tmp_path / "c.clf")
    s = log.scans[0]
    assert len(s.ranges) == 361 and s.angle_increment == math.pi / 360
    assert math.isclose(s.angle_min + 360 * s.angle_increment, math.pi / 2)
    assert log.odom.shape == (0, 4) and log.scan_odom.shape == (len(log.scans), 3)
    # no-return readings (81.91) are at or beyond range_max: no-hit beams
    assert (s.ranges >= s.range_max).any() and (s.ranges[s.ranges < 50] < 43).all()
    _excerpt(ACES, tmp_path / "a.clf", lines=30)
    aces = read_carmen(tmp_path / "a.clf")
    assert aces.scans[0].stamp < 1000.0  # logger-relative stamps in aces


def _robotlaser(start=-2.0, res=0.01, n=5, m=2, stamp=12.5, extra=()):
    ranges = " ".join(f"{1.0 + k * 0.5:.2f}" for k in range(n))
    rems = " ".join("0.5" for _ in range(m))
    return (f"ROBOTLASER1 0 {start} {res * (n - 1)} {res} 30.0 0.01 0 {n} {ranges} {m} {rems} "
            f"1.1 2.2 0.3 1.0 2.0 0.25 0.1 0.0 0.5 0.3 1.0 {' '.join(extra)}{stamp} host 3.0\n")


def test_robotlaser1_reads_geometry_per_line(tmp_path):
    path = tmp_path / "r.clf"
    path.write_text("# comment\nPARAM x 1 host 0\n" + _robotlaser() +
                    _robotlaser(start=-1.0, res=0.02, n=4, m=0, stamp=13.0) +
                    "ODOM 1 2 0.5 0.1 0.2 0 14.0 host 4.0\n")
    recs = list(iter_carmen(path, max_range=20.0))
    assert [type(r) for r in recs] == [LaserRecord, LaserRecord, OdomRecord]
    a, b, o = recs
    assert a.line == 3 and b.line == 4 and o.line == 5
    assert (a.scan.angle_min, a.scan.angle_increment, a.scan.range_max) == (-2.0, 0.01, 20.0)
    assert (b.scan.angle_min, b.scan.angle_increment, len(b.scan.ranges)) == (-1.0, 0.02, 4)
    assert a.odom == (1.0, 2.0, 0.25) and a.pose == (1.1, 2.2, 0.3) and a.scan.stamp == 12.5
    np.testing.assert_allclose(a.scan.ranges, [1.0, 1.5, 2.0, 2.5, 3.0])
    assert o.stamp == 14.0 and o.pose == (1.0, 2.0, 0.5) and (o.tv, o.rv) == (0.1, 0.2)
    assert read_carmen(path).scans[0].range_max == 30.0


FL = "FLASER 3 1.0 2.0 3.0 0 0 0 0.1 0.2 0.3 5.5 host 1.0"
MALFORMED = [
    ("FLASER 3 1.0 2.0 0 0 0 0.1 0.2 0.3 5.5 host 1.0", "needs 14 fields"),
    ("FLASER 3 1.0 2.0 3.0 4.0 0 0 0 0.1 0.2 0.3 5.5 host 1.0", "needs 14 fields"),
    ("FLASER x 1.0 2.0 3.0 0 0 0 0.1 0.2 0.3 5.5 host 1.0", "not an integer"),
    ("FLASER 3 1.0 abc 3.0 0 0 0 0.1 0.2 0.3 5.5 host 1.0", "'abc' is not a number"),
    ("FLASER 3 1.0 nan 3.0 0 0 0 0.1 0.2 0.3 5.5 host 1.0", "NaN"),
    ("FLASER 3 1.0 2.0 3.0 0 0 0 0.1 inf 0.3 5.5 host 1.0", "NaN"),
    ("FLASER 3 1.0 -2.0 3.0 0 0 0 0.1 0.2 0.3 5.5 host 1.0", "negative"),
    ("FLASER 3 1.0 2.0 3.0 0 0 0 0.1 0.2 0.3 nan host 1.0", "ipc_timestamp"),
    ("FLASER 0 0 0 0 0 0 0 5.5 host 1.0", "num_readings"),
    ("FLASER 99999 1.0", "num_readings"),
    ("ODOM 1 2 3 0 0 0 5.5 host", "ODOM needs 10 fields"),
    ("ODOM 1 2 3 0 0 0 5.5 host 1.0 extra", "ODOM needs 10 fields"),
    ("ODOM 1 two 3 0 0 0 5.5 host 1.0", "not a number"),
    ("ODOM 1 2 NaN 0 0 0 5.5 host 1.0", "NaN"),
    ("ODOM 1 2 3 0 0 0 -inf host 1.0", "NaN"),
    (_robotlaser().strip() + " 7", "needs 31 fields"),
    (_robotlaser(res=0.0).strip(), "angular_resolution"),
    (_robotlaser(res=3.0).strip(), "angular_resolution"),
    ("ROBOTLASER1 0 -2 1 0.01", "too short"),
    ("ROBOTLASER1 0 -2 1 0.01 30 0.01 0 x 1 2", "not an integer"),
]


@pytest.mark.parametrize("line, match", MALFORMED)
def test_malformed_lines_name_file_and_line(tmp_path, line, match):
    path = tmp_path / "bad.clf"
    path.write_text(f"# header\n{FL}\n{line}\n{FL}\n")
    with pytest.raises(FormatError, match=match) as info:
        read_carmen(path)
    assert "bad.clf:3" in str(info.value)


def test_streaming_yields_good_lines_before_the_bad_one(tmp_path):
    path = tmp_path / "s.clf"
    path.write_text(f"{FL}\nODOM 1 2 3 0 0 0 5.5 host 1.0\nFLASER broken\n")
    it = iter_carmen(path)
    assert isinstance(next(it), LaserRecord) and isinstance(next(it), OdomRecord)
    with pytest.raises(FormatError, match="s.clf:3"):
        next(it)


def test_truncated_gzip_and_missing_file(tmp_path):
    data = gzip.compress((FL + "\n").encode() * 2000)
    (tmp_path / "t.clf.gz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="t.clf.gz"):
        read_carmen(tmp_path / "t.clf.gz")
    with pytest.raises(FormatError, match="nope.clf"):
        read_carmen(tmp_path / "nope.clf")


def test_relations(tmp_path):
    path = tmp_path / "x.relations"
    path.write_text("10.5 11.0 0.3 -0.1 0 0 0 0.2\n\n12 10 1 2 0 0 0 -3.0\n")
    np.testing.assert_array_equal(read_relations(path),
                                  [[10.5, 11.0, 0.3, -0.1, 0.2], [12, 10, 1, 2, -3.0]])
    path.write_text("10.5 11.0 0.3 -0.1 0 0 0.2\n")
    with pytest.raises(FormatError, match="x.relations:1"):
        read_relations(path)
    path.write_text("1 2 3 4 5 6 7 8\n1 2 3 nan 5 6 7 8\n")
    with pytest.raises(FormatError, match="x.relations:2"):
        read_relations(path)


@pytest.fixture(scope="module")
def intel_log():
    if not INTEL.exists():
        pytest.skip("shared datasets not present")
    return read_carmen(INTEL)


def test_full_intel_log_counts(intel_log):
    assert len(intel_log.scans) == 13631 and intel_log.odom.shape == (26915, 4)
    assert intel_log.scan_odom.shape == (13631, 3)
    assert all(len(s.ranges) == 180 for s in intel_log.scans[::500])
    stamps = intel_log.scan_stamps
    assert np.all(np.diff(stamps) >= 0)
    # every relation stamp is a scan ipc stamp (datasets README)
    rel = read_relations(DATASETS / "intel" / "intel.relations")
    assert rel.shape == (2984, 5)
    assert np.isin(rel[:, :2], stamps).all()
    ranges = np.concatenate([s.ranges for s in intel_log.scans[::50]])
    assert ranges.max() == pytest.approx(81.83) and ranges[ranges < 50].max() < 26.5
