import math

import numpy as np
import pytest
from synthetic_world import TRUTHS, paint_store, pose_error, raycast

from mrmap.mapping.config import HectorConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.hector import match_hector
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Scan


@pytest.fixture(scope="module")
def store():
    return paint_store()


@pytest.mark.parametrize("truth", TRUTHS)
@pytest.mark.parametrize("direction", [0.0, 2.3, 4.1])
def test_recovers_a_known_perturbation(store, truth, direction):
    # 0.2 m in some direction and 5 degrees (issue 3, section 10)
    sign = 1.0 if direction < 3 else -1.0
    guess = (truth[0] + 0.2 * math.cos(direction), truth[1] + 0.2 * math.sin(direction),
             truth[2] + sign * math.radians(5.0))
    result = match_hector(store, raycast(truth), guess)
    dxy, dth = pose_error(result.pose, truth)
    assert dxy <= 0.01 and dth <= 0.3, (result, dxy, dth)
    assert result.converged
    assert 0.0 < result.score <= 1.0
    assert result.covariance.shape == (3, 3)
    assert np.all(np.linalg.eigvalsh(result.covariance) > 0)


def test_with_range_noise(store):
    truth = TRUTHS[0]
    scan = raycast(truth, noise=0.005, rng=np.random.default_rng(3))
    result = match_hector(store, scan, (truth[0] - 0.1, truth[1] + 0.12, truth[2] - 0.06))
    dxy, dth = pose_error(result.pose, truth)
    assert dxy <= 0.01 and dth <= 0.3


def test_the_unperturbed_pose_stays_put(store):
    truth = TRUTHS[1]
    result = match_hector(store, raycast(truth), truth)
    dxy, dth = pose_error(result.pose, truth)
    assert dxy <= 0.005 and dth <= 0.1


def test_each_level_alone_agrees_within_a_cell(store):
    # match on one level at a time (a one-level store holding just that level's tiles):
    # the results must agree within the coarser level's cell
    truth = TRUTHS[0]
    scan = raycast(truth)
    guess = (truth[0] + 0.06, truth[1] - 0.05, truth[2] + 0.03)
    poses = []
    for lv in range(store.geometry.levels):
        cell = store.geometry.cell_size(lv)
        single = TileStore(TileGeometry(resolution=cell, levels=1,
                                        tile_size=store.geometry.tile_size))
        single.levels[0] = store.levels[lv]
        result = match_hector(single, scan, guess, HectorConfig(iterations_fine=20))
        poses.append((result.pose, cell))
    for (pa, ca), (pb, cb) in zip(poses, poses[1:], strict=False):
        dxy, dth = pose_error(pa, pb)
        assert dxy <= max(ca, cb), poses
        assert dth <= 1.0, poses


def test_empty_map_returns_the_guess_unconverged():
    store = TileStore()
    guess = (1.0, 2.0, 0.5)
    result = match_hector(store, raycast((1.0, 2.0, 0.5)), guess)
    assert result.pose == pytest.approx(guess)
    assert not result.converged


def test_too_few_hits_returns_the_guess():
    scan = Scan(0.0, -1.0, 0.01, 0.1, 10.0, np.full(200, 10.0, dtype=np.float32))
    result = match_hector(paint_store(), scan, (0.3, 0.2, 0.1))
    assert result.pose == pytest.approx((0.3, 0.2, 0.1))
    assert not result.converged and result.iterations == 0


def test_ranges_outside_the_usable_interval_are_ignored(store):
    truth = TRUTHS[0]
    scan = raycast(truth)
    r = scan.ranges.copy()
    r[::7] = 0.01  # below range_min
    r[3::11] = np.nan
    bad = Scan(0.0, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max, r)
    result = match_hector(store, bad, (truth[0] + 0.1, truth[1], truth[2]))
    dxy, dth = pose_error(result.pose, truth)
    assert dxy <= 0.01 and dth <= 0.3


def test_non_finite_guess_is_rejected(store):
    from mrmap.mapping.errors import MappingError
    with pytest.raises(MappingError, match="guess"):
        match_hector(store, raycast(TRUTHS[0]), (float("nan"), 0.0, 0.0))


# a straight corridor, 2 m wide and 40 m long, seen with an 8 m range: nothing constrains
# the pose along it (the degenerate case the odometry prior is for)
CORRIDOR = np.array([(-20.0, -1.0, 20.0, -1.0), (-20.0, 1.0, 20.0, 1.0)]) + 0.025
PRIOR = HectorConfig(odometry_prior_translation=1.0, odometry_prior_angle=0.5,
                     odometry_prior_translation_scale=0.05, odometry_prior_angle_scale=0.05)


def test_prior_holds_the_odometry_along_a_corridor():
    store = paint_store(CORRIDOR)
    truth = (0.025, 0.025, 0.0)
    scan = raycast(truth, CORRIDOR, range_max=8.0)
    odometry = (0.125, 0.045, 0.02)  # 10 cm ahead along the corridor, 2 cm and ~1 deg off
    start = (0.325, 0.045, 0.02)  # a matcher start further along than the prediction
    held = match_hector(store, scan, start, PRIOR, prior=odometry)
    # along the corridor the odometry holds; across it and in angle the walls win
    assert held.pose[0] == pytest.approx(odometry[0], abs=0.02), held
    assert abs(held.pose[1] - truth[1]) <= 0.01 and abs(held.pose[2]) <= 0.005, held
    free = match_hector(store, scan, start, PRIOR)  # no prior: nothing moves it along
    assert abs(free.pose[0] - odometry[0]) > 0.1, free


@pytest.mark.parametrize("offset", [(0.04, -0.03, 0.02), (0.3, 0.2, 0.15)])
def test_map_wins_over_the_prior_where_it_constrains_the_pose(store, offset):
    # near (within the Cauchy scales) or far off, a wrong prediction must not drag the match
    truth = TRUTHS[0]
    guess = (truth[0] + 0.05, truth[1] - 0.04, truth[2] + 0.03)
    prior = (truth[0] + offset[0], truth[1] + offset[1], truth[2] + offset[2])
    result = match_hector(store, raycast(truth), guess, PRIOR, prior=prior)
    dxy, dth = pose_error(result.pose, truth)
    assert dxy <= 0.01 and dth <= 0.3, result
