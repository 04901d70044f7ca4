"""The paper's odometry noise model (Eq. 11-13) as implemented in sim2d.odometry."""

import math

import numpy as np
import pytest

from mrmap.protocol.se2 import wrap_angle
from mrmap.sim2d.config import NoiseForm, OdometryNoiseConfig
from mrmap.sim2d.odometry import (
    OdometryNoise,
    compose_deltas,
    noise_std,
    noisy_deltas,
    odometry_deltas,
    odometry_noise,
)

ALPHAS = OdometryNoiseConfig().alphas


def _random_walk(rng, n):
    """A true trajectory [n, 3] of forward arcs with varied turn rates (25 ms steps)."""
    poses = np.zeros((n, 3))
    for k in range(1, n):
        v = rng.uniform(0.05, 0.7) * 0.025
        w = rng.uniform(-2.0, 2.0) * 0.025
        x, y, t = poses[k - 1]
        poses[k] = (x + v * math.cos(t + 0.5 * w), y + v * math.sin(t + 0.5 * w),
                    wrap_angle(t + w))
    return poses


def test_deltas_compose_back_to_the_true_pose():
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.uniform(-5, 5, (500, 2)), rng.uniform(-np.pi, np.pi, 500)])
    b = np.column_stack([rng.uniform(-5, 5, (500, 2)), rng.uniform(-np.pi, np.pi, 500)])
    back = compose_deltas(a, odometry_deltas(a, b))  # Eq. 13 inverts Eq. 11
    np.testing.assert_allclose(back[:, :2], b[:, :2], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(back[:, 2] - b[:, 2]), 0.0, atol=1e-12)


def test_pure_rotation_and_standing_still_add_no_translation():
    d = odometry_deltas([1.0, 2.0, 0.5], [1.0, 2.0, 0.9])
    np.testing.assert_allclose(d, [0.0, 0.0, 0.4], atol=1e-15)
    odom = OdometryNoise(OdometryNoiseConfig(), np.random.default_rng(0), (1.0, 2.0, 0.5))
    for _ in range(100):
        pose = odom.update((1.0, 2.0, 0.5))  # standing still: all deltas 0, so no noise
    assert pose == (1.0, 2.0, 0.5)


def test_zero_noise_odometry_equals_truth():
    truth = _random_walk(np.random.default_rng(1), 4000)
    zero = OdometryNoiseConfig(alpha1=0.0, alpha2=0.0, alpha3=0.0, alpha4=0.0)
    odom = OdometryNoise(zero, np.random.default_rng(2), truth[0])
    out = np.array([odom.update(p) for p in truth[1:]])
    np.testing.assert_allclose(out[:, :2], truth[1:, :2], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(out[:, 2] - truth[1:, 2]), 0.0, atol=1e-9)


def test_noise_std_is_eq12():
    d = np.array([0.1, 0.5, -0.2])
    a1, a2, a3, a4 = ALPHAS
    np.testing.assert_allclose(noise_std(d, ALPHAS, NoiseForm.STD), [
        a1 * 0.1 + a2 * 0.5, a3 * 0.5 + a4 * abs(0.1 - 0.2), a1 * 0.2 + a2 * 0.5])
    np.testing.assert_allclose(noise_std(d, ALPHAS, NoiseForm.VARIANCE) ** 2,
                               noise_std(d, ALPHAS, NoiseForm.STD))
    # the default reading is the variance (sim2d.config.NoiseForm)
    np.testing.assert_allclose(noise_std(d, ALPHAS), noise_std(d, ALPHAS, NoiseForm.VARIANCE))


@pytest.mark.parametrize("form", list(NoiseForm))
def test_sampled_errors_have_eq12_mean_and_variance(form):
    rng = np.random.default_rng(3)
    n = 200_000
    d = np.tile([0.3, 0.8, -0.5], (n, 1))
    err = noisy_deltas(d, ALPHAS, rng, form) - d
    std = noise_std(d[0], ALPHAS, form)
    # mean within 5 standard errors; variance within 5 standard errors (chi-square: var
    # of the sample variance of a normal is 2 sigma^4 / n)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * std / math.sqrt(n))
    assert np.all(np.abs(err.var(axis=0) / std**2 - 1.0) < 5 * math.sqrt(2.0 / n))


def test_odometry_increments_over_a_trajectory_follow_eq12():
    """Recover each step's noisy deltas from the odometry poses; normalised by Eq. 12's std
    they must be standard normal. (The std reading: under the variance reading the noise of
    a 25 ms step can exceed the step itself, and a negative translation is not recoverable
    from poses; both readings' sampling is checked above.)"""
    rng = np.random.default_rng(4)
    truth = _random_walk(rng, 20_001)
    config = OdometryNoiseConfig(form=NoiseForm.STD)
    odom = OdometryNoise(config, np.random.default_rng(5), truth[0])
    out = np.vstack([truth[0], [odom.update(p) for p in truth[1:]]])
    true_d = odometry_deltas(truth[:-1], truth[1:])
    noisy_d = odometry_deltas(out[:-1], out[1:])
    z = (noisy_d - true_d)
    z[:, [0, 2]] = wrap_angle(z[:, [0, 2]])
    z /= noise_std(true_d, ALPHAS, config.form)
    n = len(z)
    assert np.all(np.abs(z.mean(axis=0)) < 5 / math.sqrt(n))
    assert np.all(np.abs(z.var(axis=0) - 1.0) < 5 * math.sqrt(2.0 / n))
    # and the noise accumulates: the end pose is off the truth, by a plausible amount
    drift = math.hypot(*(out[-1, :2] - truth[-1, :2]))
    assert 1e-5 < drift < 1.0


def test_functional_and_stateful_forms_agree():
    truth = _random_walk(np.random.default_rng(6), 50)
    odom = OdometryNoise(OdometryNoiseConfig(), np.random.default_rng(7), truth[0])
    rng = np.random.default_rng(7)
    pose = truth[0]
    for k in range(1, len(truth)):
        pose = odometry_noise(truth[k - 1], truth[k], pose, ALPHAS, rng)
        np.testing.assert_allclose(odom.update(truth[k]), pose, atol=1e-12)


def _update_with_numpy_scalars(odom, true_prev, true_now, rng):
    """OdometryNoise.update's arithmetic with the noise left as numpy float64 scalars."""
    from mrmap.protocol.se2 import wrap

    px, py, pt = true_prev
    x, y, t = true_now
    trans = math.hypot(x - px, y - py)
    rot1 = wrap((math.atan2(y - py, x - px) if trans > 1e-9 else pt) - pt)
    rot2 = wrap(t - pt - rot1)
    a1, a2, a3, a4 = ALPHAS
    n1, n2, n3 = rng.standard_normal(3)
    b1 = math.sqrt(a1 * abs(rot1) + a2 * trans)
    b2 = math.sqrt(a3 * trans + a4 * abs(rot1 + rot2))
    b3 = math.sqrt(a1 * abs(rot2) + a2 * trans)
    trans_hat = trans + n2 * b2
    h = odom[2] + (rot1 + n1 * b1)
    return (odom[0] + trans_hat * math.cos(h), odom[1] + trans_hat * math.sin(h),
            wrap(h + (rot2 + n3 * b3)))


def test_stateful_poses_are_python_floats_with_numpy_scalars_bits():
    # far from the origin, turning through +-pi: the sums round at every step
    truth = [(12.3 + x, -45.6 + y, wrap_angle(3.0 + t))
             for x, y, t in _random_walk(np.random.default_rng(8), 300)]
    odom = OdometryNoise(OdometryNoiseConfig(), np.random.default_rng(9), truth[0])
    rng = np.random.default_rng(9)
    reference = truth[0]
    for k in range(1, len(truth)):
        got = odom.update(truth[k])
        reference = _update_with_numpy_scalars(reference, truth[k - 1], truth[k], rng)
        assert all(type(v) is float for v in got)
        assert got == reference  # bit for bit
