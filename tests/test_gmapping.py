import math

import numpy as np
import pytest
from synthetic_world import TRUTHS, paint_store, pose_error, raycast

from mrmap.mapping import gmapping
from mrmap.mapping.config import GMappingConfig, RegisterConfig
from mrmap.mapping.gmapping import match_gmapping
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scan
from mrmap.mapping.scan_points import scan_endpoints
from mrmap.protocol.geometry import TileGeometry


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


def _dense_occupied(store, threshold=0.5):
    """Finest-level occupancy (p > threshold) over the whole tile index box, [rows, cols]."""
    grid = store.levels[0]
    t = grid.tile_size
    prob = np.full((grid.index.shape[0] * t, grid.index.shape[1] * t), 0.5, dtype=np.float32)
    for tx, ty, slot in grid.tiles():
        r, c = (ty - grid.ty0) * t, (tx - grid.tx0) * t
        prob[r:r + t, c:c + t] = grid.prob[slot]
    return prob > threshold


def _assert_packed_matches(store):
    packed = gmapping.occupancy_bits(store, 0.5)
    occ = _dense_occupied(store)
    rows, cols = occ.shape
    assert (packed.rows, packed.cols) == (rows, cols)
    padded = np.zeros((rows + 2, cols + 64), dtype=bool)  # one empty row below and above
    padded[1:-1, :cols] = occ
    rng = np.random.default_rng(1)
    # every occupied cell's 3x3 block, and as many random ones
    cells = np.argwhere(occ)
    cells = np.concatenate([cells, rng.integers(0, [rows, cols - 2], (len(cells), 2))])
    for r, c in cells:
        c = min(c, cols - 3)
        word = int(packed.triple[(r << packed.row_shift) + (c >> 4)]) >> (c & 15)
        got = [[(word >> (21 * dr + dc)) & 1 for dc in range(3)] for dr in range(3)]
        np.testing.assert_array_equal(got, padded[r:r + 3, c:c + 3], err_msg=f"cell {r},{c}")


@pytest.mark.parametrize("tile_size", [64, 24])  # whole 32-bit words per tile row, or not
def test_packed_occupancy_follows_the_map(tile_size):
    # the packed map in the store's scratch is refreshed by tile version: painted, then
    # changed by RegisterScan (which grows the tile index too), it matches the tiles
    store = paint_store(geometry=TileGeometry(tile_size=tile_size))
    _assert_packed_matches(store)
    first = store.scratch["gmapping"]
    seen = first.seen.copy()
    register_scan(store, TRUTHS[0], raycast(TRUTHS[0], noise=0.05), RegisterConfig())
    _assert_packed_matches(store)
    assert store.scratch["gmapping"] is first and np.any(first.seen != seen)  # refreshed
    # a far wall beyond the painted room: new tiles, a grown index box
    corridor = np.array([(20.025, -6.0, 20.025, 6.0)])
    register_scan(store, (16.0, 0.0, 0.0), raycast((16.0, 0.0, 0.0), corridor), RegisterConfig())
    _assert_packed_matches(store)
    assert store.scratch["gmapping"] is not first


def test_branch_free_kernel_agrees_with_the_general_one(store):
    # the default config takes the vectorised kernel-1 score; the general one must give the
    # same scores (up to its exact exp) at arbitrary poses around the truth
    packed = gmapping.occupancy_bits(store, 0.5)
    arrays = (packed.base, packed.triple, packed.row_shift, packed.rows, packed.cols)
    rng = np.random.default_rng(2)
    cell = store.levels[0].cell_size
    for truth in TRUTHS:
        scan = raycast(truth)
        pts = scan_endpoints(scan)
        n = len(pts)
        r = np.hypot(pts[:, 0], pts[:, 1])
        f = np.minimum(math.sqrt(2.0) * cell, r) / r
        robot = (pts[:, 0].copy(), pts[:, 1].copy(), -pts[:, 0] * f, -pts[:, 1] * f)
        for _ in range(20):
            x, y, t = np.add(truth, rng.normal(0.0, [0.05, 0.05, 0.05]))
            beams = tuple(np.empty(n) for _ in range(4))
            gmapping._rotate(robot, n, t, 1.0 / cell, beams)
            ux, uy = x / cell - packed.origin[0], y / cell - packed.origin[1]
            weights = (cell * cell / 0.05, cell * cell / 0.075, -0.5 / 0.075)
            for checks in ((True, True), (True, False), (False, True), (False, False)):
                fast = gmapping._score(beams, n, ux, uy, arrays, 1, checks, True, weights)
                slow = gmapping._score(beams, n, ux, uy, arrays, 1, checks, False, weights)
                assert fast[2] == slow[2] and fast[2] > 0
                assert fast[0] == pytest.approx(slow[0], rel=1e-6)
                assert fast[1] == pytest.approx(slow[1], rel=1e-9)


@pytest.mark.parametrize("behind_occupied", [True, False])
@pytest.mark.parametrize("border", [True, False])
def test_a_thick_wall_is_matched_at_its_border(behind_occupied, border):
    # a beam along +x ends 0.3 cells past the centre of occupied cell A; the cell before A is
    # free. With the cell behind A occupied too (a wall two cells thick), the target is A's
    # far border (0.2 cells away); with it free, or without thick_wall_border, A's centre
    # (0.3 cells away)
    g = TileGeometry()
    store = TileStore(g)
    tile = np.full((g.tile_size, g.tile_size), -2.0, dtype=np.float32)  # free
    tile[5, 10] = 4.0  # A: row (y) 5, column (x) 10
    if behind_occupied:
        tile[5, 11] = 4.0
    store.put_tile(0, 0, 0, tile, 1)
    packed = gmapping.occupancy_bits(store, 0.5)
    arrays = (packed.base, packed.triple, packed.row_shift, packed.rows, packed.cols)
    n = 12  # the same beam repeated, as the kernels take arrays
    ex = np.full(n, 10.8 - packed.origin[0])
    ey = np.full(n, 5.5 - packed.origin[1])
    fx = np.full(n, -math.sqrt(2.0))  # back along the beam, in cells
    fy = np.zeros(n)
    k_lsigma = 0.05 ** 2 / 0.075
    weights = (0.05 ** 2 / 0.05, k_lsigma, -0.5 / 0.075)
    expect = 0.2 ** 2 if behind_occupied and border else 0.3 ** 2
    for fast in (True, False):
        score, likelihood, matched = gmapping._score((ex, ey, fx, fy), n, 0.0, 0.0, arrays, 1,
                                                     (True, border), fast, weights)
        assert matched == n
        assert likelihood / n == pytest.approx(-expect * k_lsigma, rel=1e-9)
