"""CARMEN laser logs (FLASER, ROBOTLASER1, ODOM; plain or gzipped) and relations files.

Follows ``shared/datasets/README.md``:

* every stamp is the ``ipc_timestamp``, the 3rd field from the end of a line;
* FLASER ``n r_1..r_n x y theta odom_x odom_y odom_theta ipc host logger``: the odometry pose
  is ``odom_*`` (``x y theta`` is the same in raw logs, a SLAM estimate in corrected ones,
  kept as ``pose``). Angles are not stored: angle_min = -pi/2 and step pi/180 for 180/181
  beams, pi/360 for 360/361 (the GMapping gfs-tools convention); in general
  ``pi / (n - n % 2)``, a 180 degree scan;
* ROBOTLASER1: start angle, angular resolution and maximum range are read from each line;
  the odometry pose is ``robot_pose_*`` and ``pose`` is ``laser_pose_*``;
* ODOM ``x y theta tv rv accel ipc host logger``;
* other message types (PARAM, NEFF, RLASER, ...) and ``#`` lines are skipped.

Ranges and the no-return value: a FLASER log does not store its maximum range; the known logs
mark "no return" with 81.83 (intel), 81.91 (mit-csail), 50.0 (aces) or 51.1-51.2 (killian),
while their largest real readings are 49.9 m at most. So a FLASER scan gets
``range_max = min(no_return, max_range)`` with ``no_return`` defaulting to
FLASER_NO_RETURN = 50.0 m: by the Scan convention, every reading ``>= range_max`` is a no-hit
beam. ``max_range`` is the usable-range cutoff (~30-40 m is typical); readings beyond it are
no-hit beams too. A ROBOTLASER1 scan gets ``range_max = min(maximum_range, max_range)``.
Readings below ``min_range`` are invalid (the Scan convention: ``r < range_min``).

Anything malformed (wrong field count, non-numbers, NaN/inf, negative ranges) raises
FormatError naming the file and the line number.
"""

from __future__ import annotations

import gzip
import math
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import FormatError
from .messages import Scan

FLASER_NO_RETURN = 50.0  # [m] at or below every known FLASER no-return value, above real data
DEFAULT_MIN_RANGE = 0.01  # [m] readings below this are invalid (0.0 is a common error value)
MAX_BEAMS = 16384


@dataclass(frozen=True)
class LaserRecord:
    """One FLASER / ROBOTLASER1 line."""

    scan: Scan  # stamp = ipc_timestamp
    odom: tuple[float, float, float]  # odometry pose at the scan (x, y, theta)
    pose: tuple[float, float, float]  # FLASER x y theta / ROBOTLASER1 laser pose
    line: int


@dataclass(frozen=True)
class OdomRecord:
    """One ODOM line."""

    stamp: float
    pose: tuple[float, float, float]
    tv: float  # [m/s]
    rv: float  # [rad/s]
    line: int


@dataclass(frozen=True)
class CarmenLog:
    """A whole log. scans in file order; scan_odom / scan_pose [n, 3] row k belongs to
    scans[k]; odom [m, 4] (t, x, y, theta) from the ODOM lines (empty if there are none).
    skipped: per reason, the file-order indices of the scans the reader dropped as corrupt
    (protocol.log_glitches; empty when read raw)."""

    path: Path
    scans: list[Scan]
    scan_odom: np.ndarray
    scan_pose: np.ndarray
    odom: np.ndarray
    skipped: dict = field(default_factory=dict)

    @property
    def scan_stamps(self) -> np.ndarray:
        return np.array([s.stamp for s in self.scans], dtype=np.float64)


def _open_text(path: Path):
    try:
        with path.open("rb") as f:
            magic = f.read(2)
    except OSError as exc:
        raise FormatError(f"{path}: cannot open: {exc}") from None
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="latin-1", newline=None)
    return path.open("rt", encoding="latin-1", newline=None)


def _numbers(tokens: list[str], path: Path, lineno: int, what: str) -> list[float]:
    try:
        values = list(map(float, tokens))
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise FormatError(f"{path}:{lineno}: {what}: {bad[:30]!r} is not a number") from None
    for v in values:
        if v - v != 0.0:  # NaN or inf
            raise FormatError(f"{path}:{lineno}: {what}: NaN or inf value")
    return values


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _count(token: str, path: Path, lineno: int, what: str, lo: int, hi: int) -> int:
    try:
        n = int(token)
    except ValueError:
        raise FormatError(f"{path}:{lineno}: {what} {token[:30]!r} is not an integer") from None
    if not lo <= n <= hi:
        raise FormatError(f"{path}:{lineno}: {what} {n} not in [{lo}, {hi}]")
    return n


def _ranges(tokens: list[str], path: Path, lineno: int, what: str) -> np.ndarray:
    """The range readings [m] as float32, checked (numbers, finite, >= 0). numpy parses the
    strings itself: ~30 % faster than float() per token plus a Python NaN loop."""
    try:
        ranges = np.array(tokens, dtype=np.float64)
    except ValueError:
        _numbers(tokens, path, lineno, what)  # names the bad token
        raise FormatError(f"{path}:{lineno}: {what}: not numbers") from None
    ranges = ranges.astype(np.float32)
    if ranges.size:
        if not np.isfinite(ranges).all():
            raise FormatError(f"{path}:{lineno}: {what}: NaN or inf value")
        if ranges.min() < 0.0:
            raise FormatError(f"{path}:{lineno}: negative range reading")
    return ranges


def flaser_angles(beams: int) -> tuple[float, float]:
    """(angle_min, angle_increment) [rad] of a FLASER scan of that many beams."""
    return -math.pi / 2.0, math.pi / (beams - beams % 2)


def _flaser(tokens, path, lineno, range_cap, min_range) -> LaserRecord:
    n = _count(tokens[1], path, lineno, "FLASER num_readings", 2, MAX_BEAMS)
    if len(tokens) != n + 11:
        raise FormatError(f"{path}:{lineno}: FLASER with {n} readings needs {n + 11} fields, "
                          f"has {len(tokens)}")
    ranges = _ranges(tokens[2:2 + n], path, lineno, "FLASER ranges")
    x, y, th, ox, oy, oth = _numbers(tokens[2 + n:8 + n], path, lineno, "FLASER pose")
    (stamp,) = _numbers([tokens[-3]], path, lineno, "FLASER ipc_timestamp")
    angle_min, inc = flaser_angles(n)
    scan = Scan(stamp, angle_min, inc, min_range, range_cap, ranges)
    return LaserRecord(scan, (ox, oy, oth), (x, y, th), lineno)


def _robotlaser(tokens, path, lineno, max_range, min_range) -> LaserRecord:
    # ROBOTLASER1 type start fov res maxrange accuracy remission_mode n r.. m rem.. 6 poses
    # tv rv fsafe ssafe turn_axis ipc host logger
    if len(tokens) < 9:
        raise FormatError(f"{path}:{lineno}: ROBOTLASER1 line too short ({len(tokens)} fields)")
    start, _fov, res, sensor_max, _acc = _numbers(tokens[2:7], path, lineno,
                                                  "ROBOTLASER1 header")
    n = _count(tokens[8], path, lineno, "ROBOTLASER1 num_readings", 1, MAX_BEAMS)
    if len(tokens) < n + 10:
        raise FormatError(f"{path}:{lineno}: ROBOTLASER1 line too short for {n} readings")
    m = _count(tokens[9 + n], path, lineno, "ROBOTLASER1 num_remissions", 0, MAX_BEAMS)
    if len(tokens) != n + m + 24:
        raise FormatError(f"{path}:{lineno}: ROBOTLASER1 with {n} readings and {m} remissions "
                          f"needs {n + m + 24} fields, has {len(tokens)}")
    if not res > 0.0 or (n - 1) * res > 2.0 * math.pi + 1e-6:
        raise FormatError(f"{path}:{lineno}: ROBOTLASER1 angular_resolution {res} invalid for "
                          f"{n} readings")
    if not sensor_max > min_range:
        raise FormatError(f"{path}:{lineno}: ROBOTLASER1 maximum_range {sensor_max} invalid")
    ranges = _ranges(tokens[9:9 + n], path, lineno, "ROBOTLASER1 ranges")
    poses = _numbers(tokens[10 + n + m:16 + n + m], path, lineno, "ROBOTLASER1 poses")
    (stamp,) = _numbers([tokens[-3]], path, lineno, "ROBOTLASER1 ipc_timestamp")
    cap = sensor_max if max_range is None else min(sensor_max, max_range)
    scan = Scan(stamp, start, res, min_range, cap, ranges)
    return LaserRecord(scan, tuple(poses[3:6]), tuple(poses[0:3]), lineno)


def _odom(tokens, path, lineno) -> OdomRecord:
    if len(tokens) != 10:
        raise FormatError(f"{path}:{lineno}: ODOM needs 10 fields, has {len(tokens)}")
    x, y, th, tv, rv, _accel = _numbers(tokens[1:7], path, lineno, "ODOM fields")
    (stamp,) = _numbers([tokens[7]], path, lineno, "ODOM ipc_timestamp")
    return OdomRecord(stamp, (x, y, th), tv, rv, lineno)


def _check_ranges_args(max_range, no_return, min_range, path):
    for name, v in (("max_range", max_range), ("no_return", no_return)):
        if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise FormatError(f"{path}: {name} must be a positive number, got {v!r}")
    if not (isinstance(min_range, int | float) and 0.0 <= min_range < 1.0):
        raise FormatError(f"{path}: min_range must be in [0, 1) m, got {min_range!r}")


def iter_carmen(path: str | Path, *, max_range: float | None = None,
                no_return: float | None = None, min_range: float = DEFAULT_MIN_RANGE,
                ) -> Iterator[LaserRecord | OdomRecord]:
    """Stream the records of a CARMEN log in file order (plain or gzip, by magic bytes).

    max_range: usable-range cutoff [m] (None: the sensor's / no-return value).
    no_return: FLASER no-return value [m] (None: FLASER_NO_RETURN).
    min_range: readings below it are invalid [m].
    """
    path = Path(path)
    _check_ranges_args(max_range, no_return, min_range, path)
    flaser_cap = FLASER_NO_RETURN if no_return is None else float(no_return)
    if max_range is not None:
        flaser_cap = min(flaser_cap, float(max_range))
    if flaser_cap <= min_range:
        raise FormatError(f"{path}: range cap {flaser_cap} must exceed min_range {min_range}")
    lineno = 0
    try:
        with _open_text(path) as f:
            for lineno, line in enumerate(f, 1):
                tokens = line.split()
                if not tokens or tokens[0].startswith("#"):
                    continue
                kind = tokens[0]
                if kind == "FLASER":
                    yield _flaser(tokens, path, lineno, flaser_cap, min_range)
                elif kind == "ODOM":
                    yield _odom(tokens, path, lineno)
                elif kind == "ROBOTLASER1":
                    yield _robotlaser(tokens, path, lineno, max_range, min_range)
    except (EOFError, OSError, zlib.error) as exc:
        raise FormatError(f"{path}:{lineno + 1}: cannot read log: {exc}") from None


def read_carmen(path: str | Path, *, max_range: float | None = None,
                no_return: float | None = None, min_range: float = DEFAULT_MIN_RANGE
                ) -> CarmenLog:
    """Read a whole CARMEN log (see `iter_carmen` for the arguments)."""
    scans: list[Scan] = []
    scan_odom: list[tuple] = []
    scan_pose: list[tuple] = []
    odom: list[tuple] = []
    for rec in iter_carmen(path, max_range=max_range, no_return=no_return, min_range=min_range):
        if isinstance(rec, LaserRecord):
            scans.append(rec.scan)
            scan_odom.append(rec.odom)
            scan_pose.append(rec.pose)
        else:
            odom.append((rec.stamp, *rec.pose))
    return CarmenLog(path=Path(path), scans=scans,
                     scan_odom=np.array(scan_odom, dtype=np.float64).reshape(-1, 3),
                     scan_pose=np.array(scan_pose, dtype=np.float64).reshape(-1, 3),
                     odom=np.array(odom, dtype=np.float64).reshape(-1, 4))


def read_relations(path: str | Path) -> np.ndarray:
    """Kümmerle relations file ``t_i t_j dx dy dz droll dpitch dyaw`` -> [k, 5] array of
    (t_i, t_j, dx, dy, dyaw); (dx, dy, dyaw) is x_i^-1 (+) x_j in the frame at t_i."""
    path = Path(path)
    rows = []
    try:
        with _open_text(path) as f:
            for lineno, line in enumerate(f, 1):
                tokens = line.split()
                if not tokens or tokens[0].startswith("#"):
                    continue
                if len(tokens) != 8:
                    raise FormatError(f"{path}:{lineno}: relation needs 8 fields "
                                      f"'t_i t_j dx dy dz droll dpitch dyaw', has {len(tokens)}")
                v = _numbers(tokens, path, lineno, "relation")
                rows.append((v[0], v[1], v[2], v[3], v[7]))
    except (EOFError, OSError, zlib.error) as exc:
        raise FormatError(f"{path}: cannot read relations: {exc}") from None
    return np.array(rows, dtype=np.float64).reshape(-1, 5)
