"""RegisterScan's kernels against their plain versions: the closed-form Bresenham against the
stepping loop, pext pooling against the shift/mask fold, the row fill against the winding
number of every cell centre."""

import numpy as np
import pytest
from numba import njit

from mrmap.mapping.register import masks, pooling, raster, scratch

_BIG = 1 << 40


def _fresh(rows, stride):
    bits = np.zeros(rows * stride, dtype=np.uint64)
    ext = np.empty((rows, 2), dtype=np.int64)
    ext[:, 0] = _BIG
    ext[:, 1] = -1
    return bits, ext


@njit(cache=False)
def _walks_differ(x0s, y0, reach, stride, rows):
    """How many walks (x0, y0) -> (x0 + dx, y0 + dy), |dx|, |dy| <= reach, mark other cells
    or extents in closed form than by stepping."""
    bits_a = np.zeros(rows * stride, dtype=np.uint64)
    bits_b = np.zeros(rows * stride, dtype=np.uint64)
    ext_a = np.zeros((rows, 2), dtype=np.int64)
    ext_b = np.zeros((rows, 2), dtype=np.int64)
    bad = 0
    for x0 in x0s:
        for dx in range(-reach, reach + 1):
            for dy in range(-reach, reach + 1):
                bits_a[:] = 0
                bits_b[:] = 0
                ext_a[:, 0] = 1 << 40
                ext_a[:, 1] = -1
                ext_b[:, 0] = 1 << 40
                ext_b[:, 1] = -1
                raster._bresenham_free(x0, y0, x0 + dx, y0 + dy, bits_a, ext_a, stride)
                raster._bresenham_steps(x0, y0, x0 + dx, y0 + dy, bits_b, ext_b, stride)
                if not (np.array_equal(bits_a, bits_b) and np.array_equal(ext_a, ext_b)):
                    bad += 1
    return bad


def test_bresenham_closed_form_equals_stepping_for_every_short_walk():
    # start columns at and around a word boundary
    assert _walks_differ(np.array([200, 255, 256, 263]), 100, 60, 8, 200) == 0


@pytest.mark.parametrize("seed", range(3))
def test_bresenham_closed_form_equals_stepping_for_long_walks(seed):
    rng = np.random.default_rng(seed)
    for _ in range(12):
        n = int(rng.integers(100, masks._CLOSED_FORM_STEPS + 300))  # both sides of the limit
        minor = int(rng.integers(0, 60))
        sx, sy = (int(v) for v in rng.choice([-1, 1], 2))
        if rng.random() < 0.5:  # x-major: a wide, low mask
            x0, y0, x1, y1, stride, rows = 17000, 64, 17000 + sx * n, 64 + sy * minor, 540, 130
        else:  # y-major: a tall, narrow one
            x0, y0, x1, y1, stride, rows = 64, 17000, 64 + sx * minor, 17000 + sy * n, 4, 34100
        bits_a, ext_a = _fresh(rows, stride)
        bits_b, ext_b = _fresh(rows, stride)
        raster._bresenham_free(x0, y0, x1, y1, bits_a, ext_a, stride)
        raster._bresenham_steps(x0, y0, x1, y1, bits_b, ext_b, stride)
        np.testing.assert_array_equal(bits_a, bits_b)
        np.testing.assert_array_equal(ext_a, ext_b)


@pytest.mark.skipif(not pooling._USE_PEXT, reason="no BMI2 pext on this CPU")
def test_pext_pooling_equals_fold():
    rng = np.random.default_rng(5)
    rows, words = 40, 6  # fine rows, words per fine row (the last a spare)
    fine_free = rng.integers(0, 1 << 63, rows * words, dtype=np.uint64) \
        & rng.integers(0, 1 << 63, rows * words, dtype=np.uint64)
    fine_occ = rng.integers(0, 1 << 63, rows * words, dtype=np.uint64) \
        & rng.integers(0, 1 << 63, rows * words, dtype=np.uint64) \
        & rng.integers(0, 1 << 63, rows * words, dtype=np.uint64)
    ext = np.empty((rows, 2), dtype=np.int64)
    for r in range(rows):
        a, b = sorted(rng.integers(0, 64 * (words - 1), 2))
        ext[r] = (a, b) if r % 7 else (masks._EMPTY, -1)  # some empty rows
    outs = []
    for pool in (pooling._pool_fold, pooling._pool_pext):
        free = np.zeros((rows // 2) * words, dtype=np.uint64)
        occ = np.zeros_like(free)
        dext = scratch._empty_extents(rows // 2)
        tmp = np.zeros((2, 64), dtype=np.uint64)
        pool(fine_free, fine_occ, ext, words, rows, free, occ, dext, words, tmp)
        outs.append((free, occ, dext))
    for a, b in zip(outs[0], outs[1], strict=True):
        np.testing.assert_array_equal(a, b)


def _winding_cells(xs, ds, w):
    """Cells c of a row whose centre c + 0.5 has non-zero winding (crossings at x <= it)."""
    out = set()
    for c in range(w):
        if sum(d for x, d in zip(xs, ds, strict=True) if x <= c + 0.5) != 0:
            out.add(c)
    return out


@pytest.mark.parametrize("n", [2, 4, 6, 8])
def test_row_fill_marks_the_cells_of_non_zero_winding(n):
    rng = np.random.default_rng(n)
    w, stride = 150, 4
    for trial in range(300):
        # on a half-cell grid in some trials: crossings at equal x and at cell centres
        xs = rng.uniform(-5, w + 5, n)
        if trial % 2:
            xs = np.round(xs * 2) / 2
        ds = np.array([1, -1] * (n // 2), dtype=np.int8)
        rng.shuffle(ds)
        bits, ext = _fresh(3, stride)
        raster._fill_row(xs.copy(), ds.copy(), 0, n, bits, ext, 1, stride, w)
        got = {c for c in range(w) if (int(bits[stride + (c >> 6)]) >> (c & 63)) & 1}
        want = _winding_cells(xs, ds, w)
        assert got == want, (xs, ds)
        if want:
            assert tuple(ext[1]) == (min(want), max(want))
        assert not bits[:stride].any() and not bits[2 * stride:].any()
