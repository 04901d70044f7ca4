"""The accuracy metrics on cases whose answer is known by construction."""

import math

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from mrmap.mapping.metrics import (
    TRI_FREE,
    TRI_OCCUPIED,
    TRI_UNKNOWN,
    absolute_trajectory_error,
    align_se2,
    associate_stamps,
    ate_report,
    common_frame,
    map_accuracy,
    squared_distance_transform,
    trinary_from_logodds,
)

RES = 0.05


def _room(rows=40, cols=50, walls=True):
    """A room: occupied border, free interior (trinary)."""
    g = np.full((rows, cols), TRI_FREE, dtype=np.int8)
    if walls:
        g[0, :] = g[-1, :] = TRI_OCCUPIED
        g[:, 0] = g[:, -1] = TRI_OCCUPIED
    return g


def _vertical_walls(rows=30, cols=40):
    g = np.full((rows, cols), TRI_FREE, dtype=np.int8)
    g[:, 5] = g[:, 20] = g[:, 34] = TRI_OCCUPIED
    return g


def test_edt_matches_scipy_on_random_masks():
    rng = np.random.default_rng(1)
    for shape, p in [((37, 53), 0.05), ((1, 20), 0.2), ((64, 3), 0.01), ((30, 30), 0.5)]:
        mask = rng.random(shape) < p
        mask[0, 0] = True
        ours = np.sqrt(squared_distance_transform(mask))
        ref = distance_transform_edt(~mask)
        np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_edt_of_empty_mask_is_infinite():
    assert np.all(np.isinf(squared_distance_transform(np.zeros((4, 5), bool))))


def test_identical_maps_give_zero():
    room = _room()
    acc = map_accuracy(room, (0.0, 0.0), room, (0.0, 0.0), RES).as_dict()
    assert acc["avg_grid_distance_m"] == 0.0
    assert acc["avg_grid_distance_map_to_truth_m"] == 0.0
    assert acc["coverage"] == 1.0
    assert acc["truth_occupied_cells_counted"] == acc["truth_occupied_cells"] > 0


def test_shift_by_one_cell_gives_one_cell():
    truth = _vertical_walls()
    result = np.roll(truth, 1, axis=1)
    acc = map_accuracy(truth, (0.0, 0.0), result, (0.0, 0.0), RES).as_dict()
    assert acc["avg_grid_distance_cells"] == pytest.approx(1.0)
    assert acc["avg_grid_distance_m"] == pytest.approx(RES)
    assert acc["avg_grid_distance_map_to_truth_cells"] == pytest.approx(1.0)


def test_same_map_with_shifted_origin_gives_zero_and_shifted_content_gives_one():
    """Origins are aligned by world coordinates: the same walls in a grid cropped (origin
    moved by 3 cells) score 0; the same array with its origin moved one cell scores 1."""
    truth = _vertical_walls()
    cropped = truth[:, 3:]
    acc = map_accuracy(truth, (0.0, 0.0), cropped, (3 * RES, 0.0), RES)
    assert acc.truth_to_map_cells == 0.0 and acc.map_to_truth_cells == 0.0
    moved = map_accuracy(truth, (1.0, 2.0), truth, (1.0 + RES, 2.0), RES)
    assert moved.truth_to_map_cells == pytest.approx(1.0)
    assert moved.snap_residual_m == pytest.approx(0.0, abs=1e-12)


def test_sub_cell_origin_offset_is_snapped_and_reported():
    frame = common_frame((10, 10), (0.0, 0.0), (5, 5), (0.26, -0.11), RES)
    # 0.26 / 0.05 = 5.2 -> 5 cells; -0.11 / 0.05 = -2.2 -> -2 cells
    assert frame.offsets == ((2, 0), (0, 5))
    assert frame.shape == (12, 10)
    assert frame.snap_residual_m == pytest.approx(math.hypot(0.01, 0.01))


def test_spurious_wall_counts_only_map_to_truth():
    truth = _room()
    result = truth.copy()
    result[20, 10:30] = TRI_OCCUPIED  # a wall that is not there
    acc = map_accuracy(truth, (0.0, 0.0), result, (0.0, 0.0), RES)
    assert acc.truth_to_map_cells == 0.0
    assert acc.map_to_truth_cells > 0.5
    # the spurious cells are 19..20 rows from the horizontal walls, 9+ cols from the sides
    n_true = int((truth == TRI_OCCUPIED).sum())
    d = [min(20 - 0, 39 - 20, c - 0, 49 - c) for c in range(10, 30)]
    assert acc.map_to_truth_cells == pytest.approx(sum(d) / (n_true + 20))


def test_unobserved_walls_count_only_in_the_unrestricted_figure():
    truth = _room(40, 100)
    result = np.full_like(truth, TRI_UNKNOWN)
    result[:, :50] = truth[:, :50]  # the robots saw the left half only
    acc = map_accuracy(truth, (0.0, 0.0), result, (0.0, 0.0), RES)
    # observed = within 2 cells of a result-free cell: the seen half plus the two wall
    # cells just past it (rows 0 and 39, col 50), each 1 cell from the mapped wall's end
    assert acc.truth_cells_counted == 138 + 2
    assert acc.truth_to_map_cells == pytest.approx(2 / 140)
    assert acc.truth_to_map_all_cells > 5.0  # the unseen right half is far from any wall
    assert acc.truth_cells_counted < acc.truth_cells_all
    assert acc.coverage == pytest.approx(
        ((truth == TRI_FREE) & (result == TRI_FREE)).sum() / (truth == TRI_FREE).sum())


def test_bool_truth_has_no_coverage():
    room = _room()
    acc = map_accuracy(room == TRI_OCCUPIED, (0.0, 0.0), room, (0.0, 0.0), RES)
    assert acc.truth_to_map_cells == 0.0 and math.isnan(acc.coverage)


def test_trinary_thresholds_follow_map_server():
    p = np.array([0.1, 0.19, 0.2, 0.5, 0.65, 0.66, 0.99])
    lo = np.log(p / (1 - p))
    assert trinary_from_logodds(lo).tolist() == [0, 0, -1, -1, -1, 100, 100]


def test_associate_nearest_within_tolerance():
    ia, ib = associate_stamps([0.0, 1.0, 2.0, 5.0], [2.004, 0.0, 0.999], max_dt=0.01)
    assert ia.tolist() == [0, 1, 2] and ib.tolist() == [1, 2, 0]


def test_ate_of_a_known_offset():
    t = np.arange(50) * 0.1
    truth = np.stack([np.cos(t), np.sin(t), t], axis=1)
    est = truth + np.array([0.03, -0.04, 0.0])
    err = absolute_trajectory_error(t, est, t, truth)
    assert err.rmse == pytest.approx(0.05) and err.n == 50 and err.n_unmatched == 0
    assert absolute_trajectory_error(t, truth, t, truth).rmse == 0.0
    aligned = absolute_trajectory_error(t, est, t, truth, align=True)
    assert aligned.rmse == pytest.approx(0.0, abs=1e-9)


def test_align_se2_recovers_a_rigid_transform():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 2))
    th = 0.7
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    dst = src @ rot.T + np.array([1.5, -2.0])
    theta, t = align_se2(src, dst)
    assert theta == pytest.approx(th) and t == pytest.approx([1.5, -2.0])


def test_ate_report_pools_robots():
    t = np.arange(10.0)
    truth = np.zeros((10, 3))
    est_a = truth + [0.1, 0, 0]
    est_b = truth + [0.0, 0.3, 0]
    rep = ate_report({"r0": (t, est_a), "r1": (t, est_b)}, {"r0": (t, truth), "r1": (t, truth)})
    assert rep["per_robot"]["r0"]["ate_rmse_m"] == pytest.approx(0.1)
    assert rep["per_robot"]["r1"]["ate_rmse_m"] == pytest.approx(0.3)
    assert rep["ate_rmse_m"] == pytest.approx(math.sqrt((0.01 + 0.09) / 2))
