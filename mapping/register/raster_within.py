"""RegisterScan's raster stage limited to a window of fine cells: the cells inside the window
get exactly the masks `raster._raster_scan` gives them, the cells outside get none. Why: an
agent writes its own registrations back into the few tiles it just installed
(robot_agent.replica), and rasterising the whole scan for each was most of that write-back.

How it stays exact: the bounding box (i0, j0, w, h) and every vertex are computed as in
`_raster_scan`, with the same arithmetic in the same order; only the rows the scan-line
fill visits, the columns it keeps, the Bresenham cells and the hit cells are tested against
the window. A fine cell's mask bits depend only on that cell's row crossings (fill), on the
beam walks through it and on the hits in it, and a coarse cell is pooled from the fine cells
under it, so a window covering whole tiles (of any level) gives those tiles the same update.
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.kernel_cache import njit

from .apply import _plan_apply
from .masks import (
    _ALL,
    _B_COS,
    _B_CUT,
    _B_EX,
    _B_EY,
    _B_INV_CHORD,
    _B_LEN,
    _B_SIN,
    _CLOSED_FORM_STEPS,
    _EMPTY,
    _GROW,
    _HELPER,
    _I_H,
    _I_I0,
    _I_J0,
    _I_NCROSS,
    _I_NEED_CROSS,
    _I_NEED_MASK,
    _I_W,
    _KERNEL,
    _MAX_CELL,
    _OK,
    _ONE,
    _OUT_OF_RANGE,
    _row_words,
)
from .pooling import _pool
from .raster import _fill_row, _floor_exact, _vertex


@njit(**_KERNEL)
def _raster_scan_within(x, y, th, ranges, range_min, range_max, c0, closed, params, window,
                        beam, row_start, cross_x, cross_dir, cross_tmp_x, cross_tmp_row,
                        free_bits, occ_bits, extents, tile_slots, tile_changed, tile_dims,
                        missing, queue, info, pool_tmp, indices, origins, logodds, probs,
                        versions, dirty, states, state_versions):
    """`_raster_scan` with the masks limited to window = (column lo, column hi, row lo, row
    hi) [fine cells, absolute, inclusive]; the same statuses."""
    n_levels = len(free_bits)
    cos_a = beam[_B_COS]
    sin_a = beam[_B_SIN]
    ex = beam[_B_EX]
    ey = beam[_B_EY]
    lens = beam[_B_LEN]
    max_range_clear = params[4]
    usable = params[5]
    fill_gap = params[6] / c0
    n = ranges.shape[0]
    ct = math.cos(th)
    st = math.sin(th)
    sx = x / c0
    sy = y / c0
    reach = max(min(usable, range_max), min(max_range_clear, range_max)) / c0 + 2.0
    if not (abs(sx) + reach < _MAX_CELL and abs(sy) + reach < _MAX_CELL):
        return _OUT_OF_RANGE
    bx0 = math.floor(sx)
    bx1 = bx0
    by0 = math.floor(sy)
    by1 = by0
    for k in range(n):
        r = ranges[k]
        length = 0.0
        if r >= range_min:
            if r < range_max and r < usable:
                length = r
            else:
                length = min(min(r, range_max), max_range_clear)
        length = length / c0
        lens[k] = length
        ex[k] = sx + length * (ct * cos_a[k] - st * sin_a[k])
        ey[k] = sy + length * (st * cos_a[k] + ct * sin_a[k])
        fx = math.floor(ex[k])
        fy = math.floor(ey[k])
        bx0 = min(bx0, fx)
        bx1 = max(bx1, fx)
        by0 = min(by0, fy)
        by1 = max(by1, fy)
    t = logodds[0].shape[1]
    a = 1 << (n_levels - 1)
    ax = t << (n_levels - 1)
    i0 = ((bx0 - 1) // ax) * ax
    j0 = ((by0 - 1) // a) * a
    w = ((bx1 + 2 - i0 + ax - 1) // ax) * ax
    h = ((by1 + 2 - j0 + a - 1) // a) * a
    info[_I_I0] = i0
    info[_I_J0] = j0
    info[_I_W] = w
    info[_I_H] = h
    info[_I_NEED_MASK] = w * h
    info[_I_NEED_CROSS] = 0
    if h + 2 > row_start.shape[0] or h > extents[0].shape[0]:
        return _GROW
    for lv in range(n_levels):
        if (h >> lv) * _row_words(w >> lv) > free_bits[lv].shape[0]:
            return _GROW
        li0 = i0 >> lv
        lj0 = j0 >> lv
        ntx = (li0 + (w >> lv) - 1) // t - li0 // t + 1
        nty = (lj0 + (h >> lv) - 1) // t - lj0 // t + 1
        if ntx * nty > tile_slots.shape[1]:
            return _GROW
    for k in range(n):
        ex[k] -= i0
        ey[k] -= j0
    # the window relative to the bbox, clipped to it
    clo = max(window[0] - i0, 0)
    chi = min(window[1] - i0, w - 1)
    rlo = max(window[2] - j0, 0)
    rhi = min(window[3] - j0, h - 1)
    if clo > chi or rlo > rhi:
        return _OK  # the scan reaches no cell of the window: nothing to write
    rsx = sx - i0
    rsy = sy - j0
    s0 = _row_words(w)
    status = _fill_free_within(n, closed, rsx, rsy, beam, fill_gap, row_start, cross_x,
                               cross_dir, cross_tmp_x, cross_tmp_row, free_bits[0],
                               extents[0], s0, w, h, info, clo, chi, rlo, rhi)
    if status != _OK:
        return status
    ob = occ_bits[0]
    e0 = extents[0]
    for k in range(n):
        r = ranges[k]
        if r >= range_min and r < range_max and r < usable:
            ci = math.floor(ex[k])
            cj = math.floor(ey[k])
            if clo <= ci <= chi and rlo <= cj <= rhi:
                ob[cj * s0 + (ci >> 6)] |= _ONE << np.uint64(ci & 63)
                e0[cj, 0] = min(e0[cj, 0], ci)
                e0[cj, 1] = max(e0[cj, 1], ci)
    for lv in range(1, n_levels):
        _pool(free_bits[lv - 1], occ_bits[lv - 1], extents[lv - 1], _row_words(w >> (lv - 1)),
              h >> (lv - 1), free_bits[lv], occ_bits[lv], extents[lv], _row_words(w >> lv),
              pool_tmp)
    return _plan_apply(free_bits, occ_bits, extents, tile_slots, tile_changed, tile_dims,
                       missing, queue, info, pool_tmp, params, indices, origins, logodds, probs,
                       versions, dirty, states, state_versions)


@njit(**_KERNEL)
def _fill_free_within(n, closed, sx, sy, beam, fill_gap, row_start, cross_x, cross_dir,
                      tmp_x, tmp_row, bits, ext, stride, w, h, info, clo, chi, rlo, rhi):
    """`raster._fill_free` over rows rlo..rhi and columns clo..chi only (bbox-relative,
    inclusive): the same polygon, its crossings computed as there for those rows."""
    ex = beam[_B_EX]
    ey = beam[_B_EY]
    lens = beam[_B_LEN]
    cuts = beam[_B_CUT]
    inv_chord = beam[_B_INV_CHORD]
    n_pairs = n if closed else n - 1
    use_triangles = n_pairs > 0 and fill_gap > 0.0
    g2 = fill_gap * fill_gap
    n_open = n - 1 if use_triangles else 0
    ex0 = ex[:n_open]
    ex1 = ex[1:n_open + 1]
    ey0 = ey[:n_open]
    ey1 = ey[1:n_open + 1]
    len0 = lens[:n_open]
    len1 = lens[1:n_open + 1]
    inv_c = inv_chord[:n_open]
    cut = cuts[:n_open]
    for k in range(n_open):
        dx = ex0[k] - ex1[k]
        dy = ey0[k] - ey1[k]
        near = dx * dx + dy * dy <= g2
        cut[k] = max(len0[k], len1[k]) if near else \
            min(min(len0[k], len1[k]), fill_gap * inv_c[k])
    if use_triangles and closed:
        k = n - 1
        dx = ex[k] - ex[0]
        dy = ey[k] - ey[0]
        if dx * dx + dy * dy <= g2:
            cuts[k] = max(lens[k], lens[0])
        else:
            cuts[k] = min(min(lens[k], lens[0]), fill_gap * inv_chord[k])
    if use_triangles:
        for r in range(h + 1):
            row_start[r] = 0
        cap = cross_x.shape[0]
        total = np.int64(0)
        if closed:
            px, py = _vertex(np.int64(0), cuts[n - 1], sx, sy, ex, ey, lens)
        else:
            px, py = sx, sy
        for k in range(n):
            if k > 0 or closed:
                cut_b = cuts[k - 1 if k > 0 else n - 1]
                if k < n_pairs and cut_b >= lens[k] and cuts[k] >= lens[k] and lens[k] > 0.0:
                    qx, qy = ex[k], ey[k]
                    total = _edge_rows(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row,
                                       rlo, rhi)
                    px, py = qx, qy
                    continue
                qx, qy = _vertex(k, cut_b, sx, sy, ex, ey, lens)
                total = _edge_rows(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row,
                                   rlo, rhi)
                px, py = qx, qy
            if k < n_pairs:
                qx, qy = _vertex(k, cuts[k], sx, sy, ex, ey, lens)
                total = _edge_rows(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row,
                                   rlo, rhi)
                px, py = qx, qy
        if closed:
            qx, qy = _vertex(np.int64(0), cuts[n - 1], sx, sy, ex, ey, lens)
        else:
            qx, qy = sx, sy
        total = _edge_rows(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, rlo, rhi)
        info[_I_NCROSS] = total
        if total > cap:
            info[_I_NEED_CROSS] = total
            return _GROW
        acc = 0
        for r in range(h):
            c = row_start[r]
            row_start[r] = acc
            acc += c
        for i in range(total):
            v = tmp_row[i]
            r = v >> 1
            pos = row_start[r]
            cross_x[pos] = tmp_x[i]
            cross_dir[pos] = 2 * (v & 1) - 1
            row_start[r] = pos + 1
        a = np.int64(0)
        for r in range(h):
            b = row_start[r]
            if b - a >= 2:
                _fill_row(cross_x, cross_dir, a, b, bits, ext, r, stride, w)
                _clip_row(bits, ext, r, stride, clo, chi)
            a = b
    for k in range(n):
        length = lens[k]
        if length <= 0.0:
            continue
        cover = 0.0
        if use_triangles:
            if k < n_pairs:
                cover = cuts[k]
            if k > 0 or closed:
                cover = max(cover, cuts[k - 1 if k > 0 else n - 1])
        if cover >= length:
            continue
        f = cover / length
        _bresenham_free_within(math.floor(sx + f * (ex[k] - sx)),
                               math.floor(sy + f * (ey[k] - sy)),
                               math.floor(ex[k]), math.floor(ey[k]), bits, ext, stride,
                               clo, chi, rlo, rhi)
    return _OK


@njit(**_HELPER)
def _edge_rows(px, py, qx, qy, total, cap, row_count, tmp_x, tmp_row, rlo, rhi):
    """`raster._edge` for the row centre lines of rows rlo..rhi only (the same crossing x
    for each of them)."""
    if py == qy:
        return total
    up = 1 if py < qy else 0
    ylo = min(py, qy)
    yhi = max(py, qy)
    r0 = max(math.ceil(ylo - 0.5), rlo)
    r1 = min(math.ceil(yhi - 0.5) - 1, rhi)
    if r1 < r0:
        return total
    slope = (qx - px) / (qy - py)
    for r in range(r0, r1 + 1):
        if total < cap:
            tmp_x[total] = px + (r + 0.5 - py) * slope
            tmp_row[total] = 2 * r + up
        row_count[r] += 1
        total += 1
    return total


@njit(**_HELPER)
def _clip_row(bits, ext, r, stride, clo, chi):
    """Clear row r's bits outside columns clo..chi and narrow its extent to them (the row
    was empty before this fill: only the fill's own span is touched)."""
    e0 = ext[r, 0]
    e1 = ext[r, 1]
    if e1 < e0:
        return
    base = r * stride
    if e1 < clo or e0 > chi:
        for q in range(e0 >> 6, (e1 >> 6) + 1):
            bits[base + q] = 0
        ext[r, 0] = _EMPTY
        ext[r, 1] = -1
        return
    for q in range(e0 >> 6, (e1 >> 6) + 1):
        keep = _ALL
        if q == clo >> 6:
            keep &= _ALL << np.uint64(clo & 63)
        elif q < clo >> 6:
            keep = np.uint64(0)
        if q == chi >> 6:
            keep &= _ALL >> np.uint64(63 - (chi & 63))
        elif q > chi >> 6:
            keep = np.uint64(0)
        bits[base + q] &= keep
    ext[r, 0] = max(e0, clo)
    ext[r, 1] = min(e1, chi)


@njit(**_HELPER)
def _mark(bits, ext, stride, x, y):
    bits[y * stride + (x >> 6)] |= _ONE << np.uint64(x & 63)
    ext[y, 0] = min(ext[y, 0], x)
    ext[y, 1] = max(ext[y, 1], x)


@njit(**_HELPER)
def _bresenham_free_within(x0, y0, x1, y1, bits, ext, stride, clo, chi, rlo, rhi):
    """`raster._bresenham_free`'s cells (the same closed form) that lie in columns clo..chi
    and rows rlo..rhi."""
    a = abs(x1 - x0)
    b = abs(y1 - y0)
    n = max(a, b)
    if n == 0:
        return
    if n > _CLOSED_FORM_STEPS:
        _bresenham_steps_within(x0, y0, x1, y1, bits, ext, stride, clo, chi, rlo, rhi)
        return
    m = min(a, b)
    sx = 1 if x0 < x1 else -1
    sy = 1 if y0 < y1 else -1
    if a >= b:
        last = (2 * m * (n - 1) + n) // (2 * n)
        inv = 1.0 / max(2 * m, 1)
        # rows k of the walk (y = y0 + sy k) inside rlo..rhi
        k_lo = (rlo - y0) if sy > 0 else (y0 - rhi)
        k_hi = (rhi - y0) if sy > 0 else (y0 - rlo)
        k_lo = max(k_lo, 0)
        k_hi = min(k_hi, last)
        if k_hi < k_lo:
            return
        i_s = 0 if k_lo == 0 else \
            _floor_exact((n * (2 * (k_lo - 1) + 1) + 2 * m - 1) * inv)
        for k in range(k_lo, k_hi + 1):
            i_e = n - 1
            if k < last:
                i_e = _floor_exact((n * (2 * k + 1) + 2 * m - 1) * inv) - 1
            y = y0 + sy * k
            c0 = x0 + i_s if sx > 0 else x0 - i_e
            c1 = x0 + i_e if sx > 0 else x0 - i_s
            c0 = max(c0, clo)
            c1 = min(c1, chi)
            if c1 >= c0:
                _set_bits(bits, y * stride, c0, c1)
                ext[y, 0] = min(ext[y, 0], c0)
                ext[y, 1] = max(ext[y, 1], c1)
            i_s = i_e + 1
        return
    inv = 1.0 / (2 * n)
    i_lo = (rlo - y0) if sy > 0 else (y0 - rhi)
    i_hi = (rhi - y0) if sy > 0 else (y0 - rlo)
    i_lo = max(i_lo, 0)
    i_hi = min(i_hi, n - 1)
    for i in range(i_lo, i_hi + 1):
        x = x0 + sx * _floor_exact((2 * m * i + n) * inv)
        if clo <= x <= chi:
            _mark(bits, ext, stride, x, y0 + sy * i)


@njit(**_HELPER)
def _set_bits(bits, base, c0, c1):
    """Set bits c0..c1 (inclusive) of the bit row starting at word `base`."""
    w0 = c0 >> 6
    w1 = c1 >> 6
    lo = _ALL << np.uint64(c0 & 63)
    hi = _ALL >> np.uint64(63 - (c1 & 63))
    if w0 == w1:
        bits[base + w0] |= lo & hi
    else:
        bits[base + w0] |= lo
        for q in range(w0 + 1, w1):
            bits[base + q] = _ALL
        bits[base + w1] |= hi


@njit(**_HELPER)
def _bresenham_steps_within(x0, y0, x1, y1, bits, ext, stride, clo, chi, rlo, rhi):
    """`raster._bresenham_steps`'s cells inside the window (walks too long for the closed
    form)."""
    dx = abs(x1 - x0)
    dy = -abs(y1 - y0)
    sx = 1 if x0 < x1 else -1
    sy = 1 if y0 < y1 else -1
    err = dx + dy
    x = x0
    y = y0
    while x != x1 or y != y1:
        if clo <= x <= chi and rlo <= y <= rhi:
            _mark(bits, ext, stride, x, y)
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x += sx
        if e2 <= dx:
            err += dx
            y += sy
