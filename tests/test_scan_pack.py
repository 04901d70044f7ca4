"""A recording's compact raw scans: ranges back to within half a step (0.5 mm up to 65 m,
coarser beyond), every other field exact, smaller than float32 once compressed, and a
damaged message refused as a DecodeError."""

import numpy as np
import pytest
import zstandard

from mrmap.deploy.viewer.scan_pack import MIN_STEP_M, pack_scan, unpack_scan
from mrmap.protocol.codec import encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Scan


def _scan(ranges, mount=(0.1, 0.0, 0.05)) -> Scan:
    return Scan(12.5, -1.5, 3.0 / (len(ranges) - 1), 0.1, 30.0,
                np.asarray(ranges, np.float32), mount)


@pytest.mark.parametrize("top", [8.0, 30.0, 120.0])
def test_ranges_come_back_within_half_a_step_and_the_rest_exactly(top):
    rng = np.random.default_rng(0)
    scan = _scan(rng.uniform(0.0, top, 541))
    back = unpack_scan(pack_scan(encode(scan)))
    step = max(MIN_STEP_M, top / 65534)
    assert np.abs(back.ranges - scan.ranges).max() <= step / 2 + 1e-5 * top
    assert back.ranges.dtype == np.float32 and len(back.ranges) == 541
    assert (back.stamp, back.angle_min, back.angle_increment, back.range_min,
            back.range_max, back.mount) == (scan.stamp, scan.angle_min, scan.angle_increment,
                                            scan.range_min, scan.range_max, scan.mount)


def test_smooth_ranges_compress_far_better_than_float32():
    angles = np.linspace(-1.5, 1.5, 541)
    scans = [_scan(2.0 + np.abs(np.sin(angles * 3 + k * 0.01)) * 5 +
                   np.random.default_rng(k).normal(0, 0.01, 541)) for k in range(200)]
    plain = zstandard.ZstdCompressor().compress(b"".join(encode(s) for s in scans))
    packed = zstandard.ZstdCompressor().compress(b"".join(pack_scan(encode(s))
                                                         for s in scans))
    assert len(packed) < 0.6 * len(plain)


def test_no_scan_is_no_packed_scan_and_damage_is_refused():
    assert pack_scan(b"garbage") is None
    good = pack_scan(encode(_scan(np.full(181, 2.0))))
    for bad in (b"", b"\x93\x01\x02\x03", good[:-5], pack_scan(encode(_scan([1.0, -0.0])))
                .replace(b"ScanMillimetres", b"ScanCentimetres")):
        with pytest.raises(DecodeError):
            unpack_scan(bad)
