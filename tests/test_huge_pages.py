"""Tile pools on huge pages (mapping.huge_pages): the same arrays as numpy's, placed at a
2 MiB boundary when large, and a grown level keeps its cells."""

from __future__ import annotations

import gc
import mmap

import numpy as np
import pytest

from mrmap.mapping.grid import LevelGrid
from mrmap.mapping.huge_pages import HUGE_PAGE_BYTES, HUGE_POOL_BYTES, pool_empty

HAS_ADVICE = hasattr(mmap, "MADV_HUGEPAGE")


@pytest.mark.skipif(not HAS_ADVICE, reason="no MADV_HUGEPAGE on this platform")
def test_a_large_pool_is_aligned_writable_and_outlives_its_views():
    shape = (130, 64, 64)  # 2.03 MiB of float32: not a whole number of huge pages
    a = pool_empty(shape, np.float32)
    assert a.shape == shape and a.dtype == np.float32 and a.flags.c_contiguous
    assert a.flags.writeable and a.ctypes.data % HUGE_PAGE_BYTES == 0
    a[:] = 0.5
    a[-1, -1, -1] = 7.0  # the last byte is inside the mapping
    b = a[3:5]
    del a
    gc.collect()
    assert float(b.sum()) == 0.5 * b.size  # the memory lives as long as any view


def test_a_small_array_stays_on_numpy():
    a = pool_empty((4, 8), np.int64)
    assert a.nbytes < HUGE_POOL_BYTES and a.shape == (4, 8) and a.dtype == np.int64
    assert a.base is None  # np.empty's own


def test_a_grown_level_keeps_its_cells_and_fills_the_new_ones():
    grid = LevelGrid(64, 0.05)
    for k in range(64):
        grid._new_slot(k, 0)
    grid.logodds[:64] = np.arange(64, dtype=np.float32)[:, None, None]
    grid.prob[:64] = 0.25
    for k in range(64, 200):  # two growths: 128, then 256 slots (2 and 4 MiB pools)
        grid._new_slot(k, 0)
    assert grid.logodds.shape == (256, 64, 64) and grid.prob.shape == (256, 64, 64)
    assert np.array_equal(grid.logodds[:64, 5, 7], np.arange(64, dtype=np.float32))
    assert np.all(grid.prob[:64] == 0.25)
    assert np.all(grid.logodds[64:] == 0.0) and np.all(grid.prob[64:] == 0.5)
    if HAS_ADVICE:
        assert grid.logodds.ctypes.data % HUGE_PAGE_BYTES == 0
        assert grid.prob.ctypes.data % HUGE_PAGE_BYTES == 0
