"""The paper's odometry noise model (§4.1, Eq. 11-13), as pure numpy functions.

Each increment of true motion between two odometry samples is decomposed into a rotation,
a translation and a second rotation (Eq. 11); each part gets zero-mean Gaussian noise
epsilon_b ~ N(0, b) where b is a linear combination of the parts' magnitudes (Eq. 12) — by
default b is the variance (see sim2d.config.NoiseForm for why), optionally the std;
the noisy parts are composed onto the previous noisy pose (Eq. 13).
Poses are (x [m], y [m], theta [rad]).
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.se2 import wrap, wrap_angle

from .config import NoiseForm, OdometryNoiseConfig
from .normal_stream import NormalStream

# Below this translation the heading of the motion (atan2 in Eq. 11) is undefined: the
# increment is a pure rotation and delta_rot1 is taken as 0 (Probabilistic Robotics' rule).
PURE_ROTATION_TRANS = 1e-9  # [m]
NOISE_BLOCK_SAMPLES = 256  # odometry samples whose noise one numpy call draws (normal_stream)


def odometry_deltas(prev, now) -> np.ndarray:
    """Eq. 11: poses [..., 3] -> (delta_rot1 [rad], delta_trans [m], delta_rot2 [rad]) [..., 3]."""
    prev = np.asarray(prev, dtype=np.float64)
    now = np.asarray(now, dtype=np.float64)
    dx = now[..., 0] - prev[..., 0]
    dy = now[..., 1] - prev[..., 1]
    trans = np.hypot(dx, dy)
    heading = np.where(trans > PURE_ROTATION_TRANS, np.arctan2(dy, dx), prev[..., 2])
    rot1 = wrap_angle(heading - prev[..., 2])
    rot2 = wrap_angle(now[..., 2] - prev[..., 2] - rot1)
    return np.stack([rot1, trans, rot2], axis=-1)


def noise_std(deltas, alphas, form: NoiseForm = NoiseForm.VARIANCE) -> np.ndarray:
    """Eq. 12's standard deviations [rad, m, rad] [..., 3] for deltas [..., 3]: b itself
    (NoiseForm.STD) or sqrt(b) (NoiseForm.VARIANCE, the default)."""
    a1, a2, a3, a4 = alphas
    d = np.asarray(deltas, dtype=np.float64)
    rot1, trans, rot2 = np.abs(d[..., 0]), np.abs(d[..., 1]), np.abs(d[..., 2])
    b = np.stack([a1 * rot1 + a2 * trans,
                  a3 * trans + a4 * np.abs(d[..., 0] + d[..., 2]),
                  a1 * rot2 + a2 * trans], axis=-1)
    return b if form is NoiseForm.STD else np.sqrt(b)


def noisy_deltas(deltas, alphas, rng: np.random.Generator,
                 form: NoiseForm = NoiseForm.VARIANCE) -> np.ndarray:
    """Eq. 12: deltas [..., 3] plus Gaussian noise of std ``noise_std`` (one draw per part)."""
    d = np.asarray(deltas, dtype=np.float64)
    return d + rng.standard_normal(d.shape) * noise_std(d, alphas, form)


def compose_deltas(pose, deltas) -> np.ndarray:
    """Eq. 13: apply (rot1, trans, rot2) [..., 3] to pose(s) [..., 3] -> new pose(s)."""
    p = np.asarray(pose, dtype=np.float64)
    d = np.asarray(deltas, dtype=np.float64)
    heading = p[..., 2] + d[..., 0]
    return np.stack([p[..., 0] + d[..., 1] * np.cos(heading),
                     p[..., 1] + d[..., 1] * np.sin(heading),
                     wrap_angle(heading + d[..., 2])], axis=-1)


def odometry_noise(true_prev, true_now, odom_prev, alphas, rng: np.random.Generator,
                   form: NoiseForm = NoiseForm.VARIANCE):
    """One odometry sample (Eq. 11-13): the true increment true_prev -> true_now, with noise,
    applied to the previous odometry pose. Poses (x [m], y [m], theta [rad]); returns the new
    odometry pose as an ndarray [3]."""
    return compose_deltas(odom_prev, noisy_deltas(odometry_deltas(true_prev, true_now),
                                                  alphas, rng, form))


class OdometryNoise:
    """A robot's odometry: integrates noisy increments of its true motion (Eq. 11-13).

    ``update(true_pose)`` is called at every odometry sample with the true pose; it returns
    the odometry pose. The odometry frame coincides with the map frame at ``reset``.
    """

    def __init__(self, config: OdometryNoiseConfig, rng: np.random.Generator, start_pose):
        self._alphas = config.alphas
        self._sqrt = config.form is NoiseForm.VARIANCE
        self._noise = NormalStream(rng, 3 * NOISE_BLOCK_SAMPLES)
        self.reset(start_pose)

    def reset(self, pose) -> None:
        self._true = tuple(float(v) for v in pose)
        self._odom = self._true

    @property
    def pose(self) -> tuple[float, float, float]:
        return self._odom

    def update(self, true_pose) -> tuple[float, float, float]:
        # scalar path with math.*: ~10x faster than the array functions for one pose
        px, py, pt = self._true
        x, y, t = (float(v) for v in true_pose)
        dx, dy = x - px, y - py
        trans = math.hypot(dx, dy)
        heading = math.atan2(dy, dx) if trans > PURE_ROTATION_TRANS else pt
        rot1 = wrap(heading - pt)
        rot2 = wrap(t - pt - rot1)
        a1, a2, a3, a4 = self._alphas
        # as Python floats: the same IEEE arithmetic as numpy's scalars, without their
        # per-operation dispatch (and the pose a tuple of floats, as its type says)
        n1, n2, n3 = self._noise.floats(3)
        b1 = a1 * abs(rot1) + a2 * trans  # Eq. 12
        b2 = a3 * trans + a4 * abs(rot1 + rot2)
        b3 = a1 * abs(rot2) + a2 * trans
        if self._sqrt:
            b1, b2, b3 = math.sqrt(b1), math.sqrt(b2), math.sqrt(b3)
        rot1_hat = rot1 + n1 * b1
        trans_hat = trans + n2 * b2
        rot2_hat = rot2 + n3 * b3
        ox, oy, ot = self._odom
        h = ot + rot1_hat  # Eq. 13
        self._odom = (ox + trans_hat * math.cos(h), oy + trans_hat * math.sin(h),
                      wrap(h + rot2_hat))
        self._true = (x, y, t)
        return self._odom


