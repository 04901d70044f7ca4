"""TUM trajectory files: ``timestamp tx ty tz qx qy qz qw`` per line, '#' comments.

mrmap's poses are planar: writing puts z = 0 and the quaternion of a rotation by theta about
+z (qx = qy = 0, qz = sin(theta/2), qw = cos(theta/2)); reading projects any pose onto the
plane (yaw of the quaternion, z dropped). Numbers are written with Python's shortest
round-trip repr, so write -> read gives back the same floats (theta up to 2 pi wrapping).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .errors import FormatError


def yaw_to_quaternion(theta) -> np.ndarray:
    """Yaw [rad] (scalar or [n]) -> quaternion(s) (qx, qy, qz, qw), shape [..., 4]."""
    half = 0.5 * np.asarray(theta, dtype=np.float64)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def quaternion_to_yaw(q) -> np.ndarray:
    """Quaternion(s) (qx, qy, qz, qw) [..., 4] -> yaw [rad] in (-pi, pi] (ZYX convention)."""
    q = np.asarray(q, dtype=np.float64)
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def write_tum(path: str | Path, stamps, poses, header: str | None = None) -> Path:
    """Write stamps [n] (s) and planar poses [n, 3] (x [m], y [m], theta [rad]) as TUM.

    header: optional text written as '# ' comment lines first. Returns the path.
    """
    stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] != stamps.shape[0]:
        raise FormatError(f"{path}: need stamps [n] and poses [n, 3], got {stamps.shape} and "
                          f"{poses.shape}")
    if not (np.isfinite(stamps).all() and np.isfinite(poses).all()):
        raise FormatError(f"{path}: stamps and poses must be finite")
    quats = yaw_to_quaternion(poses[:, 2])
    lines = []
    if header:
        lines.extend(f"# {h}" for h in header.splitlines())
    for t, (x, y, _), q in zip(stamps.tolist(), poses.tolist(), quats.tolist(), strict=True):
        lines.append(_line(t, x, y, q))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def _line(t: float, x: float, y: float, q) -> str:
    qx, qy, qz, qw = q
    return f"{t!r} {x!r} {y!r} 0.0 {qx!r} {qy!r} {qz!r} {qw!r}"


class TumAppender:
    """A TUM file written pose by pose as a run goes (write_tum's format): the lines are
    handed to the OS at least every flush_period_s [s], so a process killed -9 leaves its
    trajectory up to then. append=True continues an existing file (a restarted process of
    the same run) when its last stamp is older than the first new pose's; otherwise (False,
    no file, or time started over, e.g. a restarted simulation) the file starts afresh."""

    def __init__(self, path: str | Path, append: bool = False, flush_period_s: float = 1.0):
        self.path = Path(path)
        self._append = bool(append)
        self._flush_period_s = float(flush_period_s)
        self._file = None  # opened at the first pose (whether to append depends on it)
        self._lines: list[str] = []
        self._last_flush = time.monotonic()
        self.appended = False  # the file was continued

    def add(self, stamp: float, pose) -> None:
        """One pose: stamp [s], (x [m], y [m], theta [rad])."""
        x, y, theta = (float(v) for v in pose)
        if self._file is None:
            self._open(float(stamp))
        half = 0.5 * theta
        self._lines.append(_line(float(stamp), x, y,
                                 (0.0, 0.0, math.sin(half), math.cos(half))))
        if time.monotonic() - self._last_flush >= self._flush_period_s:
            self.flush()

    def _open(self, first_stamp: float) -> None:
        last = _last_stamp(self.path) if self._append else None
        self.appended = last is not None and last < first_stamp
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a" if self.appended else "w")  # noqa: SIM115
        except OSError as exc:
            raise FormatError(f"{self.path}: cannot write TUM file: {exc}") from None

    def flush(self) -> None:
        if self._lines and self._file is not None and not self._file.closed:
            self._file.write("\n".join(self._lines) + "\n")
            self._lines = []
            self._file.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._file is not None and not self._file.closed:
            self.flush()
            self._file.close()


def _last_stamp(path: Path) -> float | None:
    """The stamp of a TUM file's last pose line, or None (no file, no pose, unreadable)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 4096))
            tail = f.read().decode("ascii", errors="replace")
    except OSError:
        return None
    for line in reversed(tail.splitlines()):
        parts = line.strip().split()
        if len(parts) == 8 and not line.lstrip().startswith("#"):
            try:
                return float(parts[0])
            except ValueError:
                return None
    return None


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file -> (stamps [n] s, poses [n, 3] (x, y, yaw)).

    Blank lines and '#' comments are skipped; commas are accepted as separators. A line
    without 8 finite numbers, or a quaternion of norm ~0, raises FormatError naming the line.
    Quaternions are normalised before taking the yaw.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: cannot read TUM file: {exc}") from None
    rows = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise FormatError(f"{path}:{lineno}: expected 8 fields 'timestamp tx ty tz qx qy qz "
                              f"qw', got {len(parts)}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise FormatError(f"{path}:{lineno}: non-numeric field in {line[:80]!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise FormatError(f"{path}:{lineno}: NaN or inf in {line[:80]!r}")
        if math.sqrt(sum(v * v for v in values[4:])) < 1e-6:
            raise FormatError(f"{path}:{lineno}: quaternion has zero norm")
        rows.append(values)
    data = np.array(rows, dtype=np.float64).reshape(-1, 8)
    q = data[:, 4:8] / np.linalg.norm(data[:, 4:8], axis=1, keepdims=True)
    poses = np.column_stack([data[:, 1], data[:, 2], quaternion_to_yaw(q)])
    return data[:, 0].copy(), poses
