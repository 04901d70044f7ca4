"""TileStore: growth with negative tile coordinates, put_tile ordering, dense windows, the
OccupancyGrid int8 convention, dirty tracking, the probability pool."""

import numpy as np
import pytest
from numba import njit

from mrmap.mapping.errors import MappingError
from mrmap.mapping.grid import (
    TileStore,
    cell_logodds,
    cell_prob,
    logodds_to_prob,
    sigmoid32,
    to_occupancy_int8,
)
from mrmap.protocol.geometry import TileGeometry


def store(levels=2, tile_size=8, resolution=1.0):
    return TileStore(TileGeometry(resolution=resolution, levels=levels, tile_size=tile_size))


def test_ensure_grows_with_negative_coordinates_and_keeps_slots():
    st = store()
    g = st.level(0)
    s = g.ensure([0], [0])
    g.logodds[s[0]] = 1.5
    s2 = g.ensure([-5, 3, 0, -5], [-7, 2, 0, -7])
    assert s2[2] == s[0] and s2[0] == s2[3]  # existing and duplicate tiles keep one slot
    assert len({int(v) for v in s2}) == 3 and g.n == 3
    assert g.slot(0, 0) == s[0] and g.slot(-5, -7) == s2[0] and g.slot(3, 2) == s2[1]
    assert g.slot(100, 100) == -1 and g.slot(-4, -7) == -1
    assert np.all(g.logodds[s[0]] == 1.5)
    for tx, ty, slot in g.tiles():
        assert g.index[ty - g.ty0, tx - g.tx0] == slot


def test_pool_growth_keeps_data():
    st = store()
    g = st.level(0)
    txs = np.arange(200) - 100
    slots = g.ensure(txs, np.zeros(200, int))
    g.logodds[slots] = txs[:, None, None].astype(np.float32)
    assert g.n == 200 and g.logodds.shape[0] >= 200
    for tx in (-100, -1, 0, 99):
        assert g.logodds[g.slot(tx, 0), 3, 3] == tx
    assert st.bounds(0) == (-100.0 * 8, 0.0, 100.0 * 8, 8.0)


def test_put_tile_version_ordering_and_shape():
    st = store()
    a = np.full((8, 8), 2.0, np.float32)
    assert st.put_tile(1, -3, 4, a, 5)
    assert not st.put_tile(1, -3, 4, a * 0, 5)  # same version: ignored
    assert not st.put_tile(1, -3, 4, a * 0, 4)  # older: ignored
    data, ver = st.tile(1, -3, 4)
    assert ver == 5 and np.all(data == 2.0)
    assert st.put_tile(1, -3, 4, a * 3, 6)
    data, ver = st.tile(1, -3, 4)
    assert ver == 6 and np.all(data == 6.0)
    s = st.level(1).slot(-3, 4)
    np.testing.assert_allclose(st.level(1).prob[s], logodds_to_prob(data), atol=1e-6)
    data[:] = 0  # tile() returns a copy
    assert np.all(st.tile(1, -3, 4)[0] == 6.0)
    with pytest.raises(MappingError):
        st.put_tile(0, 0, 0, np.zeros((4, 4), np.float32), 1)
    assert st.tile(0, 9, 9) is None


def test_dense_window_across_tiles_and_negative_coordinates():
    st = store(tile_size=8, resolution=0.5)
    g = st.level(0)
    for tx, ty in [(-1, -1), (0, 0)]:
        s = g.ensure([tx], [ty])[0]
        j, i = np.mgrid[0:8, 0:8]
        g.logodds[s] = (tx * 8 + i) * 1000 + (ty * 8 + j)  # encodes the global cell
    d, origin = st.dense(0)
    assert origin == (-4.0, -4.0) and d.shape == (16, 16)
    assert d[0, 0] == (-8) * 1000 + (-8) and d[15, 15] == 7 * 1000 + 7
    assert np.all(d[8:, :8] == 0) and np.all(d[:8, 8:] == 0)  # missing tiles read unknown
    # a window snapped outward to cells, partly outside every tile
    d, origin = st.dense(0, (-0.7, 0.2, 5.1, 0.9))
    assert origin == (-1.0, 0.0) and d.shape == (2, 13)
    assert d[1, 2] == 0 * 1000 + 1 and d[0, 0] == 0 and d[0, 12] == 0
    ref = [[cell_logodds(g.index, g.tx0, g.ty0, g.logodds, 8, i, j) for i in range(-2, 11)]
           for j in range(0, 2)]
    np.testing.assert_array_equal(d, ref)
    assert store().dense(0)[0].shape == (0, 0)


def test_to_occupancy_int8_convention():
    lo = np.array([0.0, 50.0, -50.0, 1e-3, -1e-3, np.log(0.65 / 0.35)], np.float32)
    assert to_occupancy_int8(lo).tolist() == [-1, 100, 0, 50, 50, 65]
    assert to_occupancy_int8(lo).dtype == np.int8


def test_mark_touched_and_pop_dirty():
    st = store()
    g = st.level(1)
    slots = g.ensure([2, -1, 5], [0, 0, -3])
    g.logodds[slots[0]] = 1.0
    st.mark_touched(1, [slots[0], slots[0], slots[2]])
    assert g.versions[slots[0]] == 1 and g.versions[slots[1]] == 0
    assert g.versions[slots[2]] == 1  # once per call even if listed twice
    np.testing.assert_allclose(g.prob[slots[0]], logodds_to_prob(1.0), atol=1e-6)
    assert st.pop_dirty() == [(1, 2, 0), (1, 5, -3)]
    assert st.pop_dirty() == []
    with pytest.raises(MappingError):
        st.mark_touched(1, [7])


def test_sigmoid32_matches_exact():
    x = np.linspace(-40, 40, 400001).astype(np.float32)
    out = np.empty_like(x)
    _apply_sigmoid(x, out)
    np.testing.assert_allclose(out, 1.0 / (1.0 + np.exp(-x.astype(np.float64))), atol=1e-6)


@njit
def _apply_sigmoid(x, out):
    for i in range(x.shape[0]):
        out[i] = sigmoid32(x[i])


def test_cell_lookups():
    st = store(tile_size=8)
    g = st.level(0)
    s = g.ensure([-1], [0])[0]
    g.logodds[s, 2, 7] = 3.0
    g.refresh_prob([s])
    assert cell_logodds(g.index, g.tx0, g.ty0, g.logodds, 8, -1, 2) == 3.0
    assert cell_logodds(g.index, g.tx0, g.ty0, g.logodds, 8, 50, 2) == 0.0
    assert cell_prob(g.index, g.tx0, g.ty0, g.prob, 8, -1, 2) == pytest.approx(
        logodds_to_prob(3.0), abs=1e-6)
    assert cell_prob(g.index, g.tx0, g.ty0, g.prob, 8, -9, 2) == 0.5


def test_ensure_one_creates_tiles_as_ensure_does():
    from mrmap.mapping.grid import LevelGrid

    rng = np.random.default_rng(5)
    coords = [tuple(c) for c in rng.integers(-40, 40, size=(300, 2)).tolist()]
    batch, single = LevelGrid(64, 0.05), LevelGrid(64, 0.05)
    for tx, ty in coords:
        expected = int(batch.ensure([tx], [ty])[0])
        assert single.ensure_one(tx, ty) == expected
    assert single.n == batch.n == len(set(coords))
    assert sorted(single.tiles()) == sorted(batch.tiles())
    for tx, ty in coords:
        assert single.slot(tx, ty) == batch.slot(tx, ty) >= 0


def test_ensure_in_scalar_steps_makes_the_same_tiles_as_the_array_path(monkeypatch):
    """A few tiles per call are created in scalar steps (speed): the same slots, in the same
    first-seen order, the same index, as the array path gives them."""
    import mrmap.mapping.grid as grid_module
    from mrmap.mapping.grid import LevelGrid

    rng = np.random.default_rng(3)
    calls = [(rng.integers(-6, 6, k), rng.integers(-6, 6, k)) for k in rng.integers(1, 40, 30)]
    grids = {}
    for path, limit in (("scalar", 64), ("array", 0)):
        monkeypatch.setattr(grid_module, "_SCALAR_ENSURE", limit)
        g = LevelGrid(64, 0.05, capacity=8)
        grids[path] = (g, [g.ensure(txs, tys) for txs, tys in calls])
    (a, slots_a), (b, slots_b) = grids["scalar"], grids["array"]
    assert all(np.array_equal(x, y) and x.dtype == y.dtype for x, y in zip(slots_a, slots_b,
                                                                          strict=True))
    assert a.n == b.n and np.array_equal(a.coords[: a.n], b.coords[: b.n])
    assert (a.tx0, a.ty0) == (b.tx0, b.ty0) and np.array_equal(a.index, b.index)


def test_ensure_few_makes_the_same_tiles_as_ensure_and_growth_fills_new_slots():
    """RegisterScan's allocation (ensure_few: Python ints, no slots returned) creates the
    same tiles in the same order, with the same index, as ensure; a grown pool keeps the old
    rows and starts the new ones at log-odds 0, prob 0.5."""
    from mrmap.mapping.grid import LevelGrid

    rng = np.random.default_rng(11)
    calls = [(rng.integers(-9, 9, k).tolist(), rng.integers(-9, 9, k).tolist())
             for k in rng.integers(1, 6, 60)]
    few, full = LevelGrid(8, 1.0, capacity=4), LevelGrid(8, 1.0, capacity=4)
    for txs, tys in calls:
        full.ensure(txs, tys)
        few.ensure_few(txs, tys)
        full.logodds[: full.n] += 1.0  # rows written before the next growth must survive it
        few.logodds[: few.n] += 1.0
    assert few.n == full.n > 4 and np.array_equal(few.coords[: few.n], full.coords[: full.n])
    assert (few.tx0, few.ty0) == (full.tx0, full.ty0) and np.array_equal(few.index, full.index)
    assert np.array_equal(few.logodds, full.logodds)
    assert np.all(few.prob[few.n:] == 0.5) and np.all(few.logodds[few.n:] == 0.0)
    assert np.all(few.versions == 0) and np.all(few.dirty == 0)
