"""SE(2) poses (x [m], y [m], theta [rad]): composition, inverse, relative pose, angle wrap.

The one home of this algebra (protocol, so the simulator, the mapping core and the agents all
share it). `compose(a, b)` is a (+) b: the pose b, expressed in the frame of a, taken to a's
parent frame. `between(a, b)` is a (-) b = inverse(a) (+) b: the pose of b seen from a.
Angles are wrapped to [-pi, pi).

Three forms of each, the same formulas:
- scalar: plain (x, y, theta) tuples in, a tuple of floats out, with `math` (what per-scan
  Python calls: the numpy path costs ~10 us a call);
- array: arrays (or lists) of shape [..., 3] in, numpy out (vectorized);
- numba (`*_s`): unpacked floats in and out, inlined into other kernels.
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.kernel_cache import njit

TWO_PI = 2.0 * math.pi


def wrap(theta: float) -> float:
    """A scalar angle [rad] wrapped to [-pi, pi)."""
    return (theta + math.pi) % TWO_PI - math.pi


def wrap_angle(theta):
    """Angle(s) [rad] wrapped to [-pi, pi): a float for a scalar, else an array."""
    if isinstance(theta, (float, int)):
        return float(wrap(theta))
    t = np.asarray(theta, dtype=np.float64)
    out = (t + math.pi) % TWO_PI - math.pi
    return float(out) if out.ndim == 0 else out


def _is_pose_tuple(p) -> bool:
    return type(p) is tuple and len(p) == 3


def _split(p):
    a = np.asarray(p, dtype=np.float64)
    return a[..., 0], a[..., 1], a[..., 2], a.ndim == 1


def _join(x, y, t, scalar: bool):
    if scalar:
        return float(x), float(y), float(t)
    return np.stack([x, y, t], axis=-1)


def compose(a, b):
    """a (+) b: b (in a's frame) expressed in a's parent frame."""
    if _is_pose_tuple(a) and _is_pose_tuple(b):
        c, s = math.cos(a[2]), math.sin(a[2])
        return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1],
                (a[2] + b[2] + math.pi) % TWO_PI - math.pi)
    ax, ay, at, sa = _split(a)
    bx, by, bt, sb = _split(b)
    c, s = np.cos(at), np.sin(at)
    return _join(ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(at + bt), sa and sb)


def inverse(a):
    """The pose p with a (+) p = identity."""
    if _is_pose_tuple(a):
        c, s = math.cos(a[2]), math.sin(a[2])
        return (-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2]))
    ax, ay, at, sa = _split(a)
    c, s = np.cos(at), np.sin(at)
    return _join(-c * ax - s * ay, s * ax - c * ay, wrap_angle(-at), sa)


def between(a, b):
    """a (-) b = inverse(a) (+) b: the pose of b seen from a."""
    if _is_pose_tuple(a) and _is_pose_tuple(b):
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[0] - a[0], b[1] - a[1]
        return (c * dx + s * dy, -s * dx + c * dy, (b[2] - a[2] + math.pi) % TWO_PI - math.pi)
    ax, ay, at, sa = _split(a)
    bx, by, bt, sb = _split(b)
    c, s = np.cos(at), np.sin(at)
    dx, dy = bx - ax, by - ay
    return _join(c * dx + s * dy, -s * dx + c * dy, wrap_angle(bt - at), sa and sb)


def transform_points(pose, points: np.ndarray) -> np.ndarray:
    """Points [n, 2] in the pose's frame -> parent frame [n, 2] (float64)."""
    x, y, t = (float(v) for v in pose)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    c, s = math.cos(t), math.sin(t)
    out = np.empty_like(pts)
    out[:, 0] = x + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = y + s * pts[:, 0] + c * pts[:, 1]
    return out


# -- numba scalar versions -----------------------------------------------------------------

@njit(cache=True, inline="always")
def wrap_angle_s(theta):
    """Scalar angle [rad] wrapped to [-pi, pi)."""
    return (theta + math.pi) % TWO_PI - math.pi


@njit(cache=True, inline="always")
def compose_s(ax, ay, at, bx, by, bt):
    """Scalar a (+) b -> (x, y, theta)."""
    c, s = math.cos(at), math.sin(at)
    return ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle_s(at + bt)


@njit(cache=True, inline="always")
def inverse_s(ax, ay, at):
    """Scalar inverse(a) -> (x, y, theta)."""
    c, s = math.cos(at), math.sin(at)
    return -c * ax - s * ay, s * ax - c * ay, wrap_angle_s(-at)


@njit(cache=True, inline="always")
def between_s(ax, ay, at, bx, by, bt):
    """Scalar a (-) b = inverse(a) (+) b -> (x, y, theta)."""
    c, s = math.cos(at), math.sin(at)
    dx, dy = bx - ax, by - ay
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle_s(bt - at)
