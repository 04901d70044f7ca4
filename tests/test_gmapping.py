import math

import numpy as np
import pytest
from synthetic_world import TRUTHS, paint_store, pose_error, raycast

from mapping.config import GMappingConfig
from mapping.gmapping import match_gmapping
from mapping.grid import TileStore


@pytest.fixture(scope="module")
def store():
    return paint_store()


@pytest.mark.parametrize("truth", TRUTHS)
def test_recovers_a_smaller_perturbation(store, truth):
    # hill climbing from lstep 0.05 / astep 0.05: a few cm and ~2 degrees. The score is flat
    # within a cell (exp(-d^2/0.05) with d < 3.5 cm), so the result is good to a cell
    guess = (truth[0] + 0.06, truth[1] - 0.04, truth[2] + math.radians(2.0))
    result = match_gmapping(store, raycast(truth), guess)
    dxy, dth = pose_error(result.pose, truth)
    assert dxy <= 0.035 and dth <= 1.0, (result, dxy, dth)
    start_dxy, start_dth = pose_error(guess, truth)
    assert dxy < start_dxy and dth < start_dth
    assert result.converged
    assert result.covariance.shape == (3, 3)
    assert np.all(np.linalg.eigvalsh(result.covariance) > 0)


def test_score_peaks_near_the_truth(store):
    truth = TRUTHS[0]
    scan = raycast(truth)
    at_truth = match_gmapping(store, scan, truth)
    off = match_gmapping(store, scan, (truth[0] + 0.3, truth[1], truth[2]),
                         GMappingConfig(iterations=0, lstep=1e-6, astep=1e-9))
    assert at_truth.score > off.score
    assert at_truth.score > 0.8 * np.isfinite(scan.ranges).sum()


def test_the_free_cell_check_is_applied(store):
    # free_cell_ratio 0 puts the "free" cell on the candidate itself: no candidate can be
    # occupied and free at once, so nothing matches -- the check is really in the score
    truth = TRUTHS[1]
    scan = raycast(truth)
    still = dict(iterations=0, lstep=1e-6, astep=1e-9)
    base = match_gmapping(store, scan, truth, GMappingConfig(**still)).score
    none = match_gmapping(store, scan, truth, GMappingConfig(free_cell_ratio=0.0, **still))
    assert base > 100 and none.score == 0.0


def test_empty_map_keeps_the_guess():
    guess = (1.0, 2.0, 0.5)
    result = match_gmapping(TileStore(), raycast(guess), guess)
    assert result.pose == pytest.approx(guess)
    assert result.score == 0.0
    assert not result.converged


def test_without_the_free_cell_check_more_beams_match(store):
    truth = TRUTHS[2]
    scan = raycast(truth)
    still = dict(iterations=0, lstep=1e-6, astep=1e-9)
    checked = match_gmapping(store, scan, truth, GMappingConfig(**still)).score
    unchecked = match_gmapping(store, scan, truth,
                               GMappingConfig(free_cell_check=False, **still)).score
    assert unchecked >= checked > 0


def test_far_endpoints_are_matched_too():
    # a 24 m corridor seen from one end: endpoints 20+ m away must still be in the window
    corridor = np.array([(0.025, 0.025, 24.025, 0.025), (24.025, 0.025, 24.025, 3.025),
                         (24.025, 3.025, 0.025, 3.025), (0.025, 3.025, 0.025, 0.025),
                         (12.025, 0.025, 12.025, 1.025), (18.025, 3.025, 18.025, 2.025)])
    store = paint_store(corridor)
    truth = (1.0, 1.5, 0.1)
    scan = raycast(truth, corridor)
    hits = int((scan.ranges < scan.range_max).sum())
    still = GMappingConfig(iterations=0, lstep=1e-6, astep=1e-9)
    result = match_gmapping(store, scan, truth, still)
    assert result.score > 0.8 * hits
