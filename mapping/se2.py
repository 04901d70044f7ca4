"""SE(2) poses (x [m], y [m], theta [rad]): composition, inverse, relative pose, point transform.

`compose(a, b)` is a (+) b: the pose b, expressed in the frame of a, taken to a's parent frame.
`between(a, b)` is a (-) b = inverse(a) (+) b: the pose of b seen from a. Angles are wrapped to
[-pi, pi). Every function takes (x, y, theta) tuples or arrays of shape [..., 3] and returns
the same kind (numpy, vectorized). The `*_s` functions are numba-friendly scalar versions for
use inside other kernels; they take and return plain floats.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi


def wrap_angle(theta):
    """Angle(s) [rad] wrapped to [-pi, pi)."""
    t = np.asarray(theta, dtype=np.float64)
    out = (t + math.pi) % _TWO_PI - math.pi
    return float(out) if out.ndim == 0 else out


def _split(p):
    a = np.asarray(p, dtype=np.float64)
    return a[..., 0], a[..., 1], a[..., 2], a.ndim == 1


def _join(x, y, t, scalar: bool):
    if scalar:
        return float(x), float(y), float(t)
    return np.stack([x, y, t], axis=-1)


def compose(a, b):
    """a (+) b: b (in a's frame) expressed in a's parent frame."""
    ax, ay, at, sa = _split(a)
    bx, by, bt, sb = _split(b)
    c, s = np.cos(at), np.sin(at)
    return _join(ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(at + bt), sa and sb)


def inverse(a):
    """The pose p with a (+) p = identity."""
    ax, ay, at, sa = _split(a)
    c, s = np.cos(at), np.sin(at)
    return _join(-c * ax - s * ay, s * ax - c * ay, wrap_angle(-at), sa)


def between(a, b):
    """a (-) b = inverse(a) (+) b: the pose of b seen from a."""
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
    return (theta + math.pi) % _TWO_PI - math.pi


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
