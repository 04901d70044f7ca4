"""Stage 1-2 of RegisterScan: one scan into the fine level's bit masks (free: the scan-line
fill of the beam-pair triangles plus Bresenham for the beam parts they leave; occupied: the
hit end cells), then the coarse levels by pooling and the plan + apply of stage 4-5.

Free space is the visibility polygon: adjacent beams k, k+1 bound a free triangle (sensor,
e_k, e_k+1) when their end points lie within `fill_gap` of each other, else the triangle is cut
where the rays are fill_gap apart and the rest of the longer beam is traced as hector would;
the union is filled in one scan-line pass (non-zero winding, cell centres inside). Why: the
cost is area + perimeter, not beams x range, and each near-field cell is written once."""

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
    _FLOOR_EPS,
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


@njit(**_KERNEL)
def _raster_batch(poses, ranges, k0, range_min, range_max, c0, closed, params, beam,
                  row_start, cross_x, cross_dir, cross_tmp_x, cross_tmp_row, free_bits,
                  occ_bits, extents, tile_slots, tile_changed, tile_dims, missing, queue,
                  info, pool_tmp, indices, origins, logodds, probs, versions, dirty, states,
                  state_versions):
    """_raster_scan for scans k0.. in turn; stops at the first that is not _OK and returns
    (its index, its status), else (n, _OK)."""
    for k in range(k0, poses.shape[0]):
        status = _raster_scan(poses[k, 0], poses[k, 1], poses[k, 2], ranges[k], range_min,
                              range_max, c0, closed, params, beam, row_start, cross_x,
                              cross_dir, cross_tmp_x, cross_tmp_row, free_bits,
                              occ_bits, extents, tile_slots, tile_changed, tile_dims, missing,
                              queue, info, pool_tmp, indices, origins, logodds, probs, versions,
                              dirty, states, state_versions)
        if status != _OK:
            return k, status
    return poses.shape[0], _OK


@njit(**_KERNEL)
def _raster_scan(x, y, th, ranges, range_min, range_max, c0, closed, params, beam, row_start,
                 cross_x, cross_dir, cross_tmp_x, cross_tmp_row, free_bits, occ_bits,
                 extents, tile_slots, tile_changed, tile_dims, missing, queue, info, pool_tmp,
                 indices, origins, logodds, probs, versions, dirty, states, state_versions):
    """Rasterise one scan into the fine bit masks, pool the coarse ones, then plan + apply.
    Returns _OK, _MISSING_TILES (masks kept for _plan_apply), _GROW or _OUT_OF_RANGE (nothing
    written).
    beam rows: cos, sin of the beam angles, 1 / chord, then scratch end x, end y, length,
    cut [cells]."""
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
    sx = x / c0  # sensor, in fine cells: cell (i, j) spans [i, i+1) x [j, j+1)
    sy = y / c0
    # no beam reaches further than this [cells]; beyond _MAX_CELL the int64 cell arithmetic
    # below would overflow (NaN fails the test too)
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
        if r >= range_min:  # False for NaN: an invalid beam stays at the sensor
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
    # bbox with a one-cell margin, aligned to the coarsest level so pooling meets its grid,
    # in x to the tiles of the coarsest level, so that at every level mask column c is in
    # tile column c // tile_size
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
    # from here on ex/ey are relative to the bbox
    for k in range(n):
        ex[k] -= i0
        ey[k] -= j0
    rsx = sx - i0
    rsy = sy - j0
    s0 = _row_words(w)
    status = _fill_free(n, closed, rsx, rsy, beam, fill_gap, row_start, cross_x, cross_dir,
                        cross_tmp_x, cross_tmp_row, free_bits[0], extents[0], s0, w, h, info)
    if status != _OK:
        return status
    # occupied end cells of hits (occupied wins: the apply clears their free bits)
    ob = occ_bits[0]
    e0 = extents[0]
    for k in range(n):
        r = ranges[k]
        if r >= range_min and r < range_max and r < usable:
            ci = math.floor(ex[k])
            cj = math.floor(ey[k])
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
def _fill_free(n, closed, sx, sy, beam, fill_gap, row_start, cross_x, cross_dir, tmp_x,
               tmp_row, bits, ext, stride, w, h, info):
    """Mark free cells in the fine bit mask: the scan-line fill (non-zero winding, cell
    centres) of the union of the beam-pair triangles, then Bresenham traces of the beam parts
    no triangle covers. The polygon is s, a_0, b_1, a_1, ..., b_n-1 (open scans) or
    a_0, b_1, ..., a_n-1, b_0 (a full turn): a_k / b_k are beam k's vertices of the triangles
    of pairs (k, k+1) / (k-1, k); the fan of those triangles from s is the polygon."""
    ex = beam[_B_EX]
    ey = beam[_B_EY]
    lens = beam[_B_LEN]
    cuts = beam[_B_CUT]
    inv_chord = beam[_B_INV_CHORD]
    n_pairs = n if closed else n - 1
    use_triangles = n_pairs > 0 and fill_gap > 0.0
    g2 = fill_gap * fill_gap
    # cuts[k]: how far [cells] the triangle of pair (k, k+1) reaches: both whole beams if
    # their end points are within fill_gap, else where the two rays are still within
    # fill_gap of each other, at most the shorter beam
    # (selects, not branches, over contiguous slices: the loop vectorises)
    n_open = n - 1 if use_triangles else 0  # pairs (k, k + 1); a full turn adds (n - 1, 0)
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
        # one pass over the polygon edges appends every crossing (row, x, winding) in edge
        # order; a counting sort by row then gives each row its crossings (still in edge
        # order, so ties resolve as before). One pass, not a count pass and a store pass:
        # the edges' data-dependent branches (most cross 0 or 1 row) are the cost here
        for r in range(h + 1):
            row_start[r] = 0
        cap = cross_x.shape[0]
        total = np.int64(0)  # not the literal 0: a helper would compile for Literal[int](0) too
        if closed:
            px, py = _vertex(np.int64(0), cuts[n - 1], sx, sy, ex, ey, lens)
        else:
            px, py = sx, sy
        for k in range(n):
            if k > 0 or closed:  # b_k
                cut_b = cuts[k - 1 if k > 0 else n - 1]
                if k < n_pairs and cut_b >= lens[k] and cuts[k] >= lens[k] and lens[k] > 0.0:
                    # b_k = a_k = e_k (both triangles take the whole beam, as along any
                    # smooth wall): the edge b_k -> a_k is a point
                    qx, qy = ex[k], ey[k]
                    total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
                    px, py = qx, qy
                    continue
                qx, qy = _vertex(k, cut_b, sx, sy, ex, ey, lens)
                total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
                px, py = qx, qy
            if k < n_pairs:  # a_k
                qx, qy = _vertex(k, cuts[k], sx, sy, ex, ey, lens)
                total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
                px, py = qx, qy
        if closed:
            qx, qy = _vertex(np.int64(0), cuts[n - 1], sx, sy, ex, ey, lens)
        else:
            qx, qy = sx, sy
        total = _edge(px, py, qx, qy, total, cap, row_start, tmp_x, tmp_row, h)
        info[_I_NCROSS] = total
        if total > cap:
            info[_I_NEED_CROSS] = total
            return _GROW
        acc = 0
        for r in range(h):
            c = row_start[r]
            row_start[r] = acc
            acc += c
        for i in range(total):  # scatter, stable
            v = tmp_row[i]
            r = v >> 1
            pos = row_start[r]
            cross_x[pos] = tmp_x[i]
            cross_dir[pos] = 2 * (v & 1) - 1
            row_start[r] = pos + 1
        # now row_start[r] is the end of row r's crossings, i.e. the start of r+1
        a = np.int64(0)
        for r in range(h):
            b = row_start[r]
            if b - a >= 2:
                _fill_row(cross_x, cross_dir, a, b, bits, ext, r, stride, w)
            a = b
    # Bresenham for the beam parts beyond the triangles on either side of the beam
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
        _bresenham_free(math.floor(sx + f * (ex[k] - sx)), math.floor(sy + f * (ey[k] - sy)),
                        math.floor(ex[k]), math.floor(ey[k]), bits, ext, stride)
    return _OK


@njit(**_HELPER)
def _vertex(k, cut, sx, sy, ex, ey, lens):
    """Beam k's vertex of a triangle that reaches `cut` [cells]."""
    lk = lens[k]
    if lk <= 0.0:
        return sx, sy
    if cut >= lk:  # the whole beam (most pairs): no division, same result as min(cut/lk, 1)
        return ex[k], ey[k]
    f = cut / lk
    return sx + f * (ex[k] - sx), sy + f * (ey[k] - sy)


@njit(**_HELPER)
def _edge(px, py, qx, qy, total, cap, row_count, tmp_x, tmp_row, h):
    """Append the crossings of polygon edge p->q with the row centre lines y = r + 0.5
    (half-open) at tmp[total:] (as 2 * row + (1 if upward)); count them per row. Returns the
    new total (counted on past `cap`, nothing stored there)."""
    if py == qy:
        return total
    up = 1 if py < qy else 0
    ylo = min(py, qy)
    yhi = max(py, qy)
    r0 = max(math.ceil(ylo - 0.5), 0)
    r1 = min(math.ceil(yhi - 0.5) - 1, h - 1)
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
def _fill_row(xs, ds, a, b, bits, ext, r, stride, w):
    """Sort row r's crossings by x and mark the cells whose centre has non-zero winding.
    The cells are a function of the winding along the row alone (crossings at equal x may
    come in any order: the span between them holds no cell centre)."""
    if b - a == 2 and ds[a] + ds[a + 1] == 0:  # the common row: one span
        _span(bits, ext, r, stride, w, min(xs[a], xs[a + 1]), max(xs[a], xs[a + 1]))
        return
    if b - a == 4 and ds[a] + ds[a + 1] + ds[a + 2] + ds[a + 3] == 0:
        # the next most common (~60 rows a scan: corners, doorways): sorted by a network of
        # selects, not branches; the winding is non-zero after the first crossing and before
        # the last, so the spans are [x0, x3) if it is after the second, else [x0, x1) and
        # [x2, x3)
        x0, d0, x1, d1 = _order(xs[a], ds[a], xs[a + 1], ds[a + 1])
        x2, d2, x3, d3 = _order(xs[a + 2], ds[a + 2], xs[a + 3], ds[a + 3])
        x0, d0, x2, d2 = _order(x0, d0, x2, d2)
        x1, d1, x3, d3 = _order(x1, d1, x3, d3)
        x1, d1, x2, d2 = _order(x1, d1, x2, d2)
        if d0 + d1 != 0:
            _span(bits, ext, r, stride, w, x0, x3)
        else:
            _span(bits, ext, r, stride, w, x0, x1)
            _span(bits, ext, r, stride, w, x2, x3)
        return
    for i in range(a + 1, b):  # insertion sort: a row holds a handful of crossings
        x = xs[i]
        d = ds[i]
        j = i - 1
        while j >= a and xs[j] > x:
            xs[j + 1] = xs[j]
            ds[j + 1] = ds[j]
            j -= 1
        xs[j + 1] = x
        ds[j + 1] = d
    wnd = 0
    start = 0.0
    base = r * stride
    for k in range(a, b):
        prev = wnd
        wnd += ds[k]
        if prev == 0 and wnd != 0:
            start = xs[k]
        elif prev != 0 and wnd == 0:
            c0 = max(math.ceil(start - 0.5), 0)
            c1 = min(math.ceil(xs[k] - 0.5) - 1, w - 1)
            if c1 >= c0:
                _set_span(bits, base, c0, c1)
                ext[r, 0] = min(ext[r, 0], c0)
                ext[r, 1] = max(ext[r, 1], c1)


@njit(**_HELPER)
def _order(xa, da, xb, db):
    """The crossings (xa, da), (xb, db) in order of x."""
    swap = xb < xa
    return (xb if swap else xa, db if swap else da, xa if swap else xb, da if swap else db)


@njit(**_HELPER)
def _span(bits, ext, r, stride, w, xa, xb):
    """Mark the cells of row r whose centre lies in [xa, xb)."""
    c0 = max(math.ceil(xa - 0.5), 0)
    c1 = min(math.ceil(xb - 0.5) - 1, w - 1)
    if c1 >= c0:
        _set_span(bits, r * stride, c0, c1)
        ext[r, 0] = min(ext[r, 0], c0)
        ext[r, 1] = max(ext[r, 1], c1)


@njit(**_HELPER)
def _set_span(bits, base, c0, c1):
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
def _bresenham_free(x0, y0, x1, y1, bits, ext, stride):
    """Mark the cells from (x0, y0) up to, not including, (x1, y1) free: the cells of the
    Bresenham walk (x0, y0) -> (x1, y1), in closed form, without its loop-carried error
    term. The walk takes n = max(|dx|, |dy|) steps; before step i it is i along the major
    axis and floor((2 m i + n) / (2 n)) along the minor one (m = min(|dx|, |dy|); checked
    against the stepping loop for every |dx|, |dy| < 400). x-major walks are set a row's
    run of cells at a time, y-major ones a cell per row, each independent of the last."""
    a = abs(x1 - x0)
    b = abs(y1 - y0)
    n = max(a, b)
    if n == 0:
        return
    if n > _CLOSED_FORM_STEPS:
        _bresenham_steps(x0, y0, x1, y1, bits, ext, stride)
        return
    m = min(a, b)
    sx = 1 if x0 < x1 else -1
    sy = 1 if y0 < y1 else -1
    if a >= b:
        # row k holds steps i_k .. i_k+1 - 1, i_k = ceil((2k - 1) n / (2m)) (k >= 1)
        last = (2 * m * (n - 1) + n) // (2 * n)  # the row of the last step
        inv = 1.0 / max(2 * m, 1)
        i_s = 0
        for k in range(last + 1):
            i_e = n - 1
            if k < last:  # ceil(N / D) = floor((N + D - 1) / D)
                i_e = _floor_exact((n * (2 * k + 1) + 2 * m - 1) * inv) - 1
            y = y0 + sy * k
            c0 = x0 + i_s if sx > 0 else x0 - i_e
            c1 = x0 + i_e if sx > 0 else x0 - i_s
            _set_span(bits, y * stride, c0, c1)
            ext[y, 0] = min(ext[y, 0], c0)
            ext[y, 1] = max(ext[y, 1], c1)
            i_s = i_e + 1
        return
    inv = 1.0 / (2 * n)
    for i in range(n):
        x = x0 + sx * _floor_exact((2 * m * i + n) * inv)
        y = y0 + sy * i
        bits[y * stride + (x >> 6)] |= _ONE << np.uint64(x & 63)
        ext[y, 0] = min(ext[y, 0], x)
        ext[y, 1] = max(ext[y, 1], x)


@njit(**_HELPER)
def _floor_exact(q):
    """floor(N / D) from q = N * (1 / D) in float64, for integers 0 <= N < 2^31 and
    1 <= D <= 2^15 with N / D < 2^15 (as _bresenham_free's walks of at most
    _CLOSED_FORM_STEPS give): q is within 2^-36 of N / D, which is an integer or at least
    1 / D away from one, so rounding q + 2^-20 down is exact."""
    return np.int64(math.floor(q + _FLOOR_EPS))


@njit(**_HELPER)
def _bresenham_steps(x0, y0, x1, y1, bits, ext, stride):
    """_bresenham_free by stepping (for walks too long for its closed form)."""
    dx = abs(x1 - x0)
    dy = -abs(y1 - y0)
    sx = 1 if x0 < x1 else -1
    sy = 1 if y0 < y1 else -1
    err = dx + dy
    x = x0
    y = y0
    while x != x1 or y != y1:
        bits[y * stride + (x >> 6)] |= _ONE << np.uint64(x & 63)
        ext[y, 0] = min(ext[y, 0], x)
        ext[y, 1] = max(ext[y, 1], x)
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x += sx
        if e2 <= dx:
            err += dx
            y += sy
