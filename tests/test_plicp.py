import math

import numpy as np
import pytest
from synthetic_world import raycast

from mrmap.mapping import se2
from mrmap.mapping.plicp import plicp
from mrmap.mapping.scan_points import scan_endpoints


@pytest.mark.parametrize("a, b", [
    ((0.3, 0.2, 0.4), (0.42, 0.15, 0.47)),
    ((-2.2, -1.4, -2.0), (-2.0, -1.5, -2.1)),
    ((3.9, 3.0, 2.9), (3.85, 3.1, 2.95)),
])
def test_recovers_a_known_transform(a, b):
    ref = scan_endpoints(raycast(a))
    cur = scan_endpoints(raycast(b, noise=0.005, rng=np.random.default_rng(0)))
    truth = se2.between(a, b)  # pose of b's frame in a's frame
    transform, converged, inliers, rms = plicp(ref, cur, (0.0, 0.0, 0.0))
    assert converged
    assert inliers > 0.5 * len(cur)
    assert rms < 0.02
    assert math.hypot(transform[0] - truth[0], transform[1] - truth[1]) < 0.005
    assert abs(transform[2] - truth[2]) < math.radians(0.2)


def test_ref_is_transform_of_cur():
    a, b = (0.0, 0.0, 0.0), (0.1, -0.05, 0.05)
    ref = scan_endpoints(raycast(a))
    cur = scan_endpoints(raycast(b))
    transform, converged, _, rms = plicp(ref, cur, (0.05, 0.0, 0.0))
    assert converged and rms < 0.005
    moved = se2.transform_points(transform, cur)
    # every moved point lies near some reference point
    d = np.sqrt(((moved[:, None, :] - ref[None, :, :]) ** 2).sum(-1)).min(axis=1)
    assert np.median(d) < 0.05


def test_degenerate_inputs_do_not_converge():
    pts = np.array([[1.0, 0.0], [1.0, 0.1]])
    transform, converged, inliers, _ = plicp(pts, pts, (0.0, 0.0, 0.0))
    assert not converged
    assert transform == (0.0, 0.0, 0.0)
    far = scan_endpoints(raycast((0.3, 0.2, 0.4)))
    _, converged, inliers, _ = plicp(far, far + 50.0, (0.0, 0.0, 0.0))
    assert not converged and inliers == 0
