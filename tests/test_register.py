"""RegisterScan: golden grids drawn as tables ('?' unknown, '.' free, '#' occupied; the top
line is the highest y), the once-per-scan rule, clamping, levels, lazy tiles, versions."""

import math

import numpy as np
import pytest

from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scan, register_scans
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Scan

FREE = RegisterConfig().logodds_free
OCC = RegisterConfig().logodds_occupied


def store(levels=2, tile_size=8, resolution=1.0):
    return TileStore(TileGeometry(resolution=resolution, levels=levels, tile_size=tile_size))


def scan(ranges, angle_min=0.0, inc=0.01, range_min=0.1, range_max=10.0):
    return Scan(0.0, angle_min, inc, range_min, range_max, np.asarray(ranges, np.float32))


def draw(st, lv, i0, j0, w, h):
    c = st.geometry.cell_size(lv)
    d, _ = st.dense(lv, (i0 * c, j0 * c, (i0 + w) * c, (j0 + h) * c))
    return ["".join("?" if v == 0 else ("#" if v > 0 else ".") for v in row) for row in d[::-1]]


def assert_one_update_each(d):
    known = d[d != 0]
    assert np.all(np.isclose(known, FREE, rtol=1e-6) | np.isclose(known, OCC, rtol=1e-6))


def table(s):
    return [line.strip() for line in s.strip().splitlines()]


@pytest.mark.parametrize("pose, rng, expected", [
    ((0.5, 2.5, 0.0), 3.0, """
        ?????
        ?????
        ...#?
        ?????
        ?????"""),
    ((4.5, 2.5, math.pi), 3.0, """
        ?????
        ?????
        ?#...
        ?????
        ?????"""),
    ((2.5, 4.5, -math.pi / 2), 3.0, """
        ??.??
        ??.??
        ??.??
        ??#??
        ?????"""),
    ((0.5, 0.5, math.pi / 4), 3 * math.sqrt(2), """
        ?????
        ???#?
        ??.??
        ?.???
        .????"""),
    ((4.5, 0.5, 3 * math.pi / 4), 4 * math.sqrt(2), """
        #????
        ?.???
        ??.??
        ???.?
        ????."""),
])
def test_single_beam_golden(pose, rng, expected):
    st = store()
    register_scan(st, pose, scan([rng]))
    assert draw(st, 0, 0, 0, 5, 5) == table(expected)


def test_values_are_one_update_each():
    st = store()
    register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))
    d, _ = st.dense(0, (0, 0, 5, 5))
    assert d[2, 3] == pytest.approx(OCC)
    np.testing.assert_allclose(d[2, :3], FREE, rtol=1e-6)


def test_no_hit_beam_clears_up_to_max_range_clear():
    st = store()
    params = RegisterConfig(max_range_clear=3.0)
    register_scan(st, (0.5, 2.5, 0.0), scan([10.0], range_max=10.0), params)  # at max range
    register_scan(st, (0.5, 0.5, 0.0), scan([np.inf], range_max=10.0), params)  # over it
    assert draw(st, 0, 0, 0, 6, 5) == table("""
        ??????
        ??????
        ...???
        ??????
        ...???""")


def test_no_hit_clears_at_most_to_range_max_and_usable_range_is_no_hit():
    st = store()
    params = RegisterConfig(max_range_clear=8.0, usable_range=2.5)
    register_scan(st, (0.5, 2.5, 0.0), scan([4.0], range_max=4.0), params)  # no hit at 4
    register_scan(st, (0.5, 0.5, 0.0), scan([3.0], range_max=10.0), params)  # beyond usable
    assert draw(st, 0, 0, 0, 6, 5) == table("""
        ??????
        ??????
        ....??
        ??????
        ...???""")


def test_invalid_beams_do_nothing():
    st = store()
    register_scan(st, (2.5, 2.5, 0.0), scan([0.05, np.nan, -1.0], range_min=0.1))
    assert st.all_tiles() == []
    assert st.pop_dirty() == []


def test_clamping_after_many_updates():
    st = store()
    for _ in range(40):
        register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))
    d, _ = st.dense(0, (0, 0, 5, 5))
    p = RegisterConfig()
    assert d[2, 3] == p.logodds_max
    np.testing.assert_array_equal(d[2, :3], p.logodds_min)
    prob, _ = _dense_prob(st, 0, 5)
    assert prob[2, 3] == pytest.approx(1 / (1 + math.exp(-p.logodds_max)), abs=1e-6)


def _dense_prob(st, lv, n):
    g = st.level(lv)
    out = np.full((n, n), 0.5, np.float32)
    for j in range(n):
        for i in range(n):
            s = g.slot(i // g.tile_size, j // g.tile_size)
            if s >= 0:
                out[j, i] = g.prob[s, j % g.tile_size, i % g.tile_size]
    return out, None


def test_once_per_scan_near_field_and_occupied_wins():
    # 41 beams fanning over 40 deg all start in the sensor cell and overlap near it
    st = store(tile_size=16)
    ang = np.deg2rad(40.0) / 40
    register_scan(st, (0.5, 0.5, 0.0), scan(np.full(41, 6.0), 0.0, ang), fill_gap=0.0)
    d, _ = st.dense(0, (0, 0, 8, 8))
    assert_one_update_each(d)
    assert d[0, 0] == pytest.approx(FREE)  # crossed by all 41 beams, one update
    # two beams along one line: the first ends in (2, 2), the second passes through it
    st = store()
    register_scan(st, (0.5, 2.5, 0.0), scan([2.0, 4.0], 0.0, 1e-4), fill_gap=0.0)
    assert draw(st, 0, 0, 0, 6, 5)[2] == "..#.#?"
    d, _ = st.dense(0, (0, 0, 6, 5))
    assert d[2, 2] == pytest.approx(OCC)


def test_polygon_fill_once_per_scan_and_inside_the_room():
    # a closed 4 m x 3 m room seen from inside at 0.05 m: every known cell got exactly one
    # update, nothing beyond the walls is free, and the per-beam trace is (nearly) contained
    st = store(levels=3, tile_size=64, resolution=0.05)
    pose = (1.3, 1.1, 0.4)
    sc = _room_scan(pose, 4.0, 3.0, 541, math.radians(270))
    register_scan(st, pose, sc)
    d, (x0, y0) = st.dense(0, (-1, -1, 5, 4))
    assert_one_update_each(d)
    xs = x0 + (np.arange(d.shape[1]) + 0.5) * 0.05
    ys = y0 + (np.arange(d.shape[0]) + 0.5) * 0.05
    X, Y = np.meshgrid(xs, ys)
    outside = (X < -0.05) | (X > 4.05) | (Y < -0.05) | (Y > 3.05)
    assert not np.any(d[outside] < 0)
    ref = store(levels=3, tile_size=64, resolution=0.05)
    register_scan(ref, pose, sc, fill_gap=0.0)  # plain per-beam Bresenham
    r, _ = ref.dense(0, (-1, -1, 5, 4))
    covered = np.mean(d[r < 0] < 0)
    assert covered > 0.97
    assert np.sum(d < 0) > np.sum(r < 0)  # and it fills the gaps between diverging beams


def _room_scan(pose, wx, wy, n, fov, range_max=30.0):
    x, y, th = pose
    a = th - fov / 2 + fov / (n - 1) * np.arange(n)
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (wx - x) / c, -x / c)
        ty = np.where(s > 0, (wy - y) / s, -y / s)
    r = np.minimum(np.abs(tx), np.abs(ty))
    return Scan(0.0, -fov / 2, fov / (n - 1), 0.1, range_max, r.astype(np.float32))


def test_fill_gap_cut_at_depth_discontinuity():
    # two beams 20 deg apart, 1 m and 5 m: the triangle is cut where the rays are fill_gap
    # apart, the rest of the long beam is traced; nothing is claimed behind the short hit
    st = store(tile_size=16, resolution=0.1)
    register_scan(st, (0.05, 0.05, 0.0), scan([1.0, 5.0], 0.0, math.radians(20.0)),
                  fill_gap=0.3)
    d, _ = st.dense(0, (0, 0, 6, 3))
    # cell behind the short hit, between the rays: not free
    i, j = int(2.0 * math.cos(math.radians(10)) / 0.1), int(2.0 * math.sin(math.radians(10)) / 0.1)
    assert d[j, i] == 0
    # the long beam is free all along (Bresenham: within one cell of the exact ray)
    for t in np.linspace(0.3, 4.8, 20):
        i = int((0.05 + t * math.cos(math.radians(20))) / 0.1)
        j = int((0.05 + t * math.sin(math.radians(20))) / 0.1)
        assert np.any(d[j - 1:j + 2, i - 1:i + 2] < 0)
    assert d[int((0.05 + 5 * math.sin(math.radians(20))) / 0.1),
             int((0.05 + 5 * math.cos(math.radians(20))) / 0.1)] > 0


def test_levels_derived_consistently():
    st = store(levels=2)
    register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))
    assert draw(st, 1, 0, 0, 3, 3) == table("""
        ???
        .#?
        ???""")


def test_coarse_levels_are_the_parents_of_the_fine_updates():
    rng = np.random.default_rng(3)
    for trial in range(5):
        st = store(levels=3, tile_size=16, resolution=0.1)
        pose = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi))
        n = int(rng.integers(5, 200))
        rngs = rng.uniform(0.05, 4.0, n)
        rngs[rng.random(n) < 0.1] = 10.0  # some no-hits
        register_scan(st, pose, scan(rngs, -1.5, 3.0 / n, 0.1, 10.0),
                      fill_gap=float(rng.choice([0.0, 0.1, 0.3])))
        fine = _cells(st, 0)
        for lv in (1, 2):
            coarse = _cells(st, lv)
            occ = {(i >> lv, j >> lv) for (i, j), v in fine.items() if v > 0}
            free = {(i >> lv, j >> lv) for (i, j), v in fine.items() if v < 0} - occ
            assert {c for c, v in coarse.items() if v > 0} == occ, trial
            assert {c for c, v in coarse.items() if v < 0} == free, trial


def _cells(st, lv):
    g = st.level(lv)
    t = g.tile_size
    out = {}
    for tx, ty, s in g.tiles():
        jj, ii = np.nonzero(g.logodds[s])
        for j, i in zip(jj, ii, strict=True):
            out[(tx * t + int(i), ty * t + int(j))] = float(g.logodds[s, j, i])
    return out


def test_tiles_allocated_lazily_across_borders_and_negative_coordinates():
    st = store(levels=2, tile_size=8)
    register_scan(st, (-0.5, -0.5, 0.0), scan([10.0], range_max=20.0))  # to x = 9.5
    # level 0 cells -1..9 on row -1: tiles tx -1, 0, 1 at ty -1; level 1 cells -1..4
    assert [t for t in st.all_tiles() if t[0] == 0] == [(0, -1, -1), (0, 0, -1), (0, 1, -1)]
    assert [t for t in st.all_tiles() if t[0] == 1] == [(1, -1, -1), (1, 0, -1)]
    d, (x0, y0) = st.dense(0)
    assert (x0, y0) == (-8.0, -8.0)
    row = d[-1]  # y in [-1, 0)
    assert row[7] < 0 and row[8 + 8] < 0 and row[8 + 9] > 0 and row[8 + 10] == 0
    assert np.count_nonzero(d) == 11


def test_versions_and_dirty_set():
    st = store(levels=1, tile_size=8)
    register_scan(st, (0.5, 0.5, 0.0), scan([10.0], range_max=20.0))  # tiles (0,0), (1,0)
    assert st.pop_dirty() == [(0, 0, 0), (0, 1, 0)]
    assert st.pop_dirty() == []
    assert st.tile(0, 0, 0)[1] == 1 and st.tile(0, 1, 0)[1] == 1
    v0 = st.map_version
    register_scan(st, (0.5, 0.5, 0.0), scan([3.0]))  # only tile (0, 0)
    assert st.pop_dirty() == [(0, 0, 0)]
    assert st.tile(0, 0, 0)[1] == 2 and st.tile(0, 1, 0)[1] == 1
    assert st.map_version > v0


def test_prob_pool_is_refreshed_for_changed_cells():
    st = store(levels=2, tile_size=8)
    register_scans(st, [(0.5, 0.5, 0.0)] * 3, [scan([5.0])] * 3)
    for g in st.levels:
        for _, _, s in g.tiles():
            np.testing.assert_allclose(g.prob[s], 1 / (1 + np.exp(-g.logodds[s].astype(float))),
                                       atol=1e-6)


def test_batch_equals_sequential_and_grows_scratch():
    rng = np.random.default_rng(7)
    poses = np.column_stack([rng.uniform(-2, 2, 12), rng.uniform(-2, 2, 12),
                             rng.uniform(-3, 3, 12)])
    scans = [scan(rng.uniform(0.2, 25.0, 181), -math.pi / 2, math.pi / 180, 0.1, 30.0)
             for _ in range(12)]
    a = store(levels=3, tile_size=16, resolution=0.05)
    b = store(levels=3, tile_size=16, resolution=0.05)
    for p, s in zip(poses, scans, strict=True):
        register_scan(a, p, s)
    register_scans(b, poses, scans)
    assert a.all_tiles() == b.all_tiles()
    for lv, tx, ty in a.all_tiles():
        ta, tb = a.tile(lv, tx, ty), b.tile(lv, tx, ty)
        np.testing.assert_array_equal(ta[0], tb[0])
        assert ta[1] == tb[1]
    assert a.pop_dirty() == b.pop_dirty()


def test_full_turn_scan_fills_around_the_sensor():
    st = store(levels=2, tile_size=16, resolution=0.1)
    n = 360
    sc = scan(np.full(n, 1.0), 0.0, 2 * math.pi / n, 0.05, 10.0)
    register_scan(st, (0.0, 0.0, 0.0), sc)
    d, (x0, y0) = st.dense(0, (-1.5, -1.5, 1.5, 1.5))
    xs = x0 + (np.arange(d.shape[1]) + 0.5) * 0.1
    X, Y = np.meshgrid(xs, xs)
    rr = np.hypot(X, Y)
    assert np.all(d[rr < 0.85] < 0)  # the whole disc, also behind the first beam
    assert np.all(d[rr > 1.2] == 0)
    assert np.all(d[(rr > 0.95) & (rr < 1.05)] != 0)


def test_bad_pose_is_rejected():
    from mrmap.mapping.errors import MappingError
    with pytest.raises(MappingError):
        register_scan(store(), (np.nan, 0.0, 0.0), scan([1.0]))


def test_saturated_tiles_are_not_republished():
    st = store(levels=2, tile_size=8)
    for _ in range(40):  # every cell of the beam at its clamp
        register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))
    st.pop_dirty()
    before = st.tile(0, 0, 0)
    register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))
    assert st.pop_dirty() == []
    after = st.tile(0, 0, 0)
    assert after[1] == before[1] and np.array_equal(after[0], before[0])
    # (2, 2) turns occupied: a change at level 0; its parent (1, 1) was already occupied
    # (parent of the old end cell (3, 2)) and at the clamp: no change at level 1
    register_scan(st, (0.5, 2.5, 0.0), scan([2.0]))
    assert st.pop_dirty() == [(0, 0, 0)]


def test_inputs_are_not_mutated_and_bad_fill_gap_is_rejected():
    from mrmap.mapping.errors import MappingError
    sc = scan([3.0, 2.0, np.nan])
    copy = sc.ranges.copy()
    register_scan(store(), (0.5, 2.5, 0.0), sc)
    np.testing.assert_array_equal(sc.ranges, copy)
    with pytest.raises(MappingError):
        register_scan(store(), (0.5, 2.5, 0.0), sc, fill_gap=-1.0)


def test_tiles_spanned_by_a_row_but_not_reached_are_not_allocated():
    # two beams from (0.5, 12.5): one steep to (3.5, 0.5), one shallow to (50.5, 0.5); on
    # rows 0..7 both leave cells, so the rows' written extents span tile (1, 0) (x 8..15),
    # which no beam reaches: it must not be allocated (nor any tile of an empty stretch)
    st = store(levels=1, tile_size=8)
    sx, sy = 0.5, 12.5
    ends = [(3.5, 0.5), (50.5, 0.5)]
    angs = [math.atan2(y - sy, x - sx) for x, y in ends]
    rngs = [math.hypot(x - sx, y - sy) for x, y in ends]
    sc = scan(rngs, angs[0], angs[1] - angs[0], 0.1, 100.0)
    register_scan(st, (sx, sy, 0.0), sc, RegisterConfig(usable_range=100.0), fill_gap=0.0)
    tiles = st.all_tiles()
    assert (0, 0, 0) in tiles and (0, 2, 0) in tiles and (0, 6, 0) in tiles
    assert (0, 1, 0) not in tiles
    for _, tx, ty in tiles:  # every allocated tile holds an update
        assert np.any(st.tile(0, tx, ty)[0] != 0)
    d, _ = st.dense(0, (0, 0, 8, 8))
    assert d[0, 3] > 0 and d[0, 0] == 0


def test_tile_written_elsewhere_is_not_skipped_by_stale_clamp_bits():
    # RegisterScan skips cells its clamp bits say are at the clamp; a tile replaced through
    # put_tile (newer version) must be re-read, not trusted from the bits of the old values
    st = store(levels=1, tile_size=8)
    for _ in range(40):
        register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))
    _, version = st.tile(0, 0, 0)
    assert st.put_tile(0, 0, 0, np.zeros((8, 8), np.float32), version + 10)
    register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))
    d, _ = st.dense(0, (0, 0, 5, 5))
    np.testing.assert_allclose(d[2, :3], FREE, rtol=1e-6)
    assert d[2, 3] == pytest.approx(OCC)


def test_new_clamps_are_not_skipped_by_stale_clamp_bits():
    st = store(levels=1, tile_size=8)
    for _ in range(40):
        register_scan(st, (0.5, 2.5, 0.0), scan([3.0]))  # free cells at -10
    wider = RegisterConfig(logodds_min=-20.0, logodds_max=20.0)
    register_scan(st, (0.5, 2.5, 0.0), scan([3.0]), wider)
    d, _ = st.dense(0, (0, 0, 5, 5))
    np.testing.assert_allclose(d[2, :3], -10.0 + FREE, rtol=1e-6)
    assert d[2, 3] == pytest.approx(min(10.0 + OCC, 20.0))


def test_non_negative_free_update_leaves_free_cells():
    st = store(levels=1, tile_size=8)
    params = RegisterConfig(logodds_free=0.0)
    register_scan(st, (0.5, 2.5, 0.0), scan([3.0]), params)
    d, _ = st.dense(0, (0, 0, 5, 5))
    np.testing.assert_array_equal(d[2, :3], 0.0)
    assert d[2, 3] == pytest.approx(OCC)


@pytest.mark.parametrize("tile_size", [8, 16, 96, 128])
def test_tile_size_does_not_change_the_map(tile_size):
    # the apply has a word path (tile_size 64, the default) and a bit-field path (any other)
    rng = np.random.default_rng(11)
    poses = np.column_stack([rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6),
                             rng.uniform(-3, 3, 6)])
    scans = [scan(rng.uniform(0.2, 6.0, 181), -math.pi / 2, math.pi / 180, 0.1, 30.0)
             for _ in range(6)]
    maps = []
    for t in (64, tile_size):
        st = store(levels=3, tile_size=t, resolution=0.05)
        for _ in range(3):  # revisits: saturation and clamp bits come into play
            register_scans(st, poses, scans)
        maps.append([_cells(st, lv) for lv in range(3)])
    for lv in range(3):
        assert maps[0][lv] == maps[1][lv], lv
