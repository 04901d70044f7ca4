import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mrmap.mapping import se2
from mrmap.mapping.motion import predict_pose

coord = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-10.0, 10.0, allow_nan=False)
poses = st.tuples(coord, coord, angle)


def close(a, b, tol=1e-9):
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = a - b
    d[..., 2] = se2.wrap_angle(d[..., 2])
    return np.all(np.abs(d) < tol)


@given(poses)
def test_inverse_compose_is_identity(a):
    assert close(se2.compose(se2.inverse(a), a), (0, 0, 0))
    assert close(se2.compose(a, se2.inverse(a)), (0, 0, 0))


@given(poses, poses, poses)
def test_compose_is_associative(a, b, c):
    assert close(se2.compose(se2.compose(a, b), c), se2.compose(a, se2.compose(b, c)), 1e-7)


@given(poses, poses)
def test_between_undoes_compose(a, d):
    assert close(se2.between(a, se2.compose(a, d)), d, 1e-7)
    assert close(se2.between(a, d), se2.compose(se2.inverse(a), d), 1e-7)


@given(poses, poses)
@settings(max_examples=50, deadline=None)  # first call compiles
def test_scalar_versions_match_vectorized(a, b):
    assert close(se2.compose_s(*a, *b), se2.compose(a, b))
    assert close(se2.between_s(*a, *b), se2.between(a, b), 1e-7)
    assert close(se2.inverse_s(*a), se2.inverse(a))


def test_vectorized_over_arrays_and_wrap():
    rng = np.random.default_rng(1)
    a = rng.uniform(-5, 5, (20, 3))
    b = rng.uniform(-5, 5, (20, 3))
    out = se2.compose(a, b)
    assert out.shape == (20, 3)
    for k in range(20):
        assert close(out[k], se2.compose(tuple(a[k]), tuple(b[k])))
    assert np.all((out[:, 2] >= -math.pi) & (out[:, 2] < math.pi))
    assert se2.wrap_angle(3 * math.pi) == -math.pi


def test_transform_points():
    pts = np.array([[1.0, 0.0], [0.0, 2.0]])
    out = se2.transform_points((1.0, 1.0, math.pi / 2), pts)
    assert np.allclose(out, [[1.0, 2.0], [-1.0, 1.0]])


@given(poses, poses, poses)
def test_predict_pose_applies_the_odometry_increment(prev, u0, u1):
    # Eq. 4: the predicted pose relates to prev exactly as u1 relates to u0
    pred = predict_pose(prev, u0, u1)
    assert close(se2.between(prev, pred), se2.between(u0, u1), 1e-6)


def test_predict_pose_ignores_the_odometry_frame():
    prev = (2.0, 1.0, 0.3)
    assert close(predict_pose(prev, (5, 5, 1.0), (5, 5, 1.0)), prev)
    assert close(predict_pose(prev, (0, 0, 0), (1, 0, 0)),
                 (2.0 + math.cos(0.3), 1.0 + math.sin(0.3), 0.3))
