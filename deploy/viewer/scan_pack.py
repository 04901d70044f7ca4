"""A recording's raw scans in a compact form: ranges as unsigned 16-bit multiples of a step
(1 mm while every range is below 65.5 m, coarser for longer ones), stored as two byte
planes (all low bytes, then all high bytes), so that zstd finds the slowly changing high
bytes: float32 ranges compress to ~89 % of their size, these to ~28 % of the float32 bytes
(a 6-robot office_maze recording). The error is at most half a step (0.5 mm), far below
the map's 5 cm cells and a lidar's own noise.

Wire form (msgpack, schema SCAN_PACK_SCHEMA in the MCAP file): {"v": 1, "t":
"ScanMillimetres", "stamp", "angle_min", "angle_increment", "range_min", "range_max",
"mount": [x, y, yaw], "step_m", "n", "planes": 2n bytes}; `unpack_scan` gives the
protocol's Scan back, validated by the codec.
"""

from __future__ import annotations

import msgpack
import numpy as np

from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Scan

SCAN_PACK_SCHEMA = "mrmap.ScanMillimetres"
SCAN_PACK_TYPE = "ScanMillimetres"
MIN_STEP_M = 0.001
MAX_UNITS = 65534  # the largest range in steps


def pack_ranges(ranges: np.ndarray) -> tuple[float, bytes]:
    """ranges [m] -> (step [m], byte planes): each range rounded to a multiple of the step,
    the smallest of MIN_STEP_M and max(ranges) / MAX_UNITS."""
    r = np.asarray(ranges, dtype=np.float64)
    step = max(MIN_STEP_M, float(r.max(initial=0.0)) / MAX_UNITS)
    units = np.minimum(np.rint(r / step), MAX_UNITS).astype("<u2")
    return step, units.view(np.uint8).reshape(-1, 2).T.tobytes()


def unpack_ranges(step: float, planes: bytes, n: int) -> np.ndarray:
    """The inverse of pack_ranges: float32 ranges [m]."""
    units = np.frombuffer(planes, np.uint8).reshape(2, n).T.copy().view("<u2").ravel()
    return (units * step).astype(np.float32)


def pack_scan(payload: bytes) -> bytes | None:
    """A raw scan's msgpack bytes (protocol.codec Scan) -> the compact form; None when the
    payload is no valid Scan (the replay would skip it too)."""
    try:
        scan = decode(payload, expected_type=Scan)
    except DecodeError:
        return None
    return pack_scan_message(scan)


def pack_scan_message(scan: Scan) -> bytes:
    """A decoded (valid) Scan -> the compact form."""
    step, planes = pack_ranges(scan.ranges)
    return msgpack.packb({"v": 1, "t": SCAN_PACK_TYPE, "stamp": scan.stamp,
                          "angle_min": scan.angle_min, "angle_increment": scan.angle_increment,
                          "range_min": scan.range_min, "range_max": scan.range_max,
                          "mount": list(scan.mount), "step_m": step,
                          "n": len(scan.ranges), "planes": planes}, use_bin_type=True)


def unpack_scan(data: bytes) -> Scan:
    """The compact form -> a protocol Scan (DecodeError when it is not one)."""
    try:
        d = msgpack.unpackb(data, raw=False)
        if not isinstance(d, dict) or d.get("t") != SCAN_PACK_TYPE or d.get("v") != 1:
            raise DecodeError(f"not a {SCAN_PACK_TYPE} message")
        n, step = int(d["n"]), float(d["step_m"])
        if not (n >= 1 and np.isfinite(step) and step > 0 and len(d["planes"]) == 2 * n):
            raise DecodeError(f"{SCAN_PACK_TYPE}: bad n, step_m or planes")
        ranges = unpack_ranges(step, d["planes"], n)
        scan = Scan(float(d["stamp"]), float(d["angle_min"]), float(d["angle_increment"]),
                    float(d["range_min"]), float(d["range_max"]), ranges,
                    tuple(float(v) for v in d["mount"]))
    except DecodeError:
        raise
    except (ValueError, TypeError, KeyError, msgpack.UnpackException) as e:
        raise DecodeError(f"{SCAN_PACK_TYPE}: {type(e).__name__}: {e}") from None
    return decode(encode(scan), expected_type=Scan)  # the codec's own checks
