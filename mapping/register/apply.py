"""Stage 4-5 of RegisterScan: find the tiles a scan's masks reach (reporting the missing
ones before anything is written, so Python allocates them), then write the cells whose value
changes. Per slot, clamp bits say which cells sit at logodds_min / logodds_max: with
logodds_free < 0 < logodds_occupied, `(free & ~at_min) | (occ & ~at_max)` is exactly the set
to write. Why: in a warm map only ~1 % of the masked cells change, and the apply visits those
alone. The clamp bits of a slot are valid while its version equals the one they were computed
at (every writer of `logodds` bumps the version, see mapping.grid)."""

from __future__ import annotations

import numpy as np
from numba.cpython.unsafe.numbers import trailing_zeros

from mrmap.protocol.kernel_cache import njit

from ..grid import sigmoid32
from .masks import (
    _ALL,
    _EMPTY,
    _HELPER,
    _I_COUNT,
    _I_H,
    _I_I0,
    _I_J0,
    _I_NMISS,
    _I_TOUCHED,
    _I_W,
    _KERNEL,
    _MISSING_TILES,
    _OK,
    _ONE,
    _row_words,
)


@njit(**_HELPER)
def _field(bits, base, b, n):
    """n (1..64) bits at bit offset b of the bit row starting at word `base`, as the low
    bits of a word."""
    wi = base + (b >> 6)
    off = np.uint64(b & 63)
    x = bits[wi] >> off
    if off != np.uint64(0):
        x |= bits[wi + 1] << (np.uint64(64) - off)
    if n < 64:
        x &= (_ONE << np.uint64(n)) - _ONE
    return x


@njit(**_HELPER)
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(**_KERNEL)
def _plan_apply(free_bits, occ_bits, extents, tile_slots, tile_changed, tile_dims, missing,
                queue, info, word_tmp, params, indices, origins, logodds, probs, versions, dirty,
                states, state_versions):
    """Find the tiles with any update per level; if all exist, apply the updates to them,
    bump the versions of the tiles whose values changed, flag those dirty, clear the masks.
    Else record the missing tiles (level, tx, ty) and return _MISSING_TILES without writing
    anything. The candidates are the tiles the union of the row extents of their band of
    tile rows overlaps (one index lookup per tile); only one that does not exist has its
    mask bits read (an extent may span an empty tile, which must not be allocated)."""
    n_levels = len(free_bits)
    i0 = info[_I_I0]
    j0 = info[_I_J0]
    w = info[_I_W]
    h = info[_I_H]
    t = logodds[0].shape[1]
    segs = (t + 63) // 64  # 64-cell segments of a tile row
    n_miss = 0
    count_cells = info[_I_COUNT] != 0
    for lv in range(n_levels):
        li0 = i0 >> lv
        lj0 = j0 >> lv
        lw = w >> lv
        lh = h >> lv
        stride = _row_words(lw)
        txf = li0 // t
        tyf = lj0 // t
        ntx = (li0 + lw - 1) // t - txf + 1
        nty = (lj0 + lh - 1) // t - tyf + 1
        tile_dims[lv, 0] = txf
        tile_dims[lv, 1] = tyf
        tile_dims[lv, 2] = ntx
        tile_dims[lv, 3] = nty
        slots = tile_slots[lv]
        slots[: ntx * nty] = -2  # -2 not needed, -3 missing (recorded), else the slot
        fb = free_bits[lv]
        ob = occ_bits[lv]
        ext = extents[lv]
        index = indices[lv]
        ox = origins[lv, 0]
        oy = origins[lv, 1]
        if count_cells:
            touched = 0
            for r in range(lh):
                if ext[r, 1] >= ext[r, 0]:
                    for q in range(ext[r, 0] >> 6, (ext[r, 1] >> 6) + 1):
                        touched += np.int64(_popcount(fb[r * stride + q] | ob[r * stride + q]))
            info[_I_TOUCHED + lv] = touched
        for by in range(nty):
            ty = tyf + by
            ra = max(ty * t - lj0, 0)
            rb = min((ty + 1) * t - lj0, lh)
            u0 = _EMPTY
            u1 = -1
            for r in range(ra, rb):
                u0 = min(u0, ext[r, 0])
                u1 = max(u1, ext[r, 1])
            if u1 < u0:
                continue
            rr = ty - oy
            for kx in range(u0 // t, u1 // t + 1):  # li0 is tile-aligned
                tx = txf + kx
                cc = tx - ox
                sl = -1
                if 0 <= rr < index.shape[0] and 0 <= cc < index.shape[1]:
                    sl = index[rr, cc]
                if sl >= 0:
                    slots[by * ntx + kx] = sl
                    continue
                # missing: only if a row of the band has an update in this tile
                seen = np.uint64(0)
                for r in range(ra, rb):
                    if ext[r, 1] < ext[r, 0]:
                        continue
                    for g in range(segs):
                        b = kx * t + 64 * g
                        nb = min(64, t - 64 * g)
                        seen |= (_field(fb, r * stride, b, nb)
                                 | _field(ob, r * stride, b, nb))
                if seen != 0:
                    slots[by * ntx + kx] = -3
                    if n_miss < missing.shape[0]:
                        missing[n_miss, 0] = lv
                        missing[n_miss, 1] = tx
                        missing[n_miss, 2] = ty
                    n_miss += 1
    info[_I_NMISS] = n_miss
    if n_miss > 0:
        return _MISSING_TILES
    lo_free = np.float32(params[0])
    lo_occ = np.float32(params[1])
    lo_min = np.float32(params[2])
    lo_max = np.float32(params[3])
    # with lo_free < 0 < lo_occ a free update changes a cell iff it is not at lo_min, an
    # occupied one iff it is not at lo_max: the clamp bits say which cells to visit
    by_clamp = lo_free < 0.0 and lo_occ > 0.0
    clamp_on = _ALL if by_clamp else np.uint64(0)  # else every masked cell is visited
    for lv in range(n_levels):
        lj0 = j0 >> lv
        lw = w >> lv
        lh = h >> lv
        stride = _row_words(lw)
        tyf = tile_dims[lv, 1]
        ntx = tile_dims[lv, 2]
        slots = tile_slots[lv]
        changed = tile_changed[lv]
        changed[: ntx * tile_dims[lv, 3]] = 0
        fb = free_bits[lv]
        ob = occ_bits[lv]
        ext = extents[lv]
        pool = logodds[lv]
        prob_flat = probs[lv].reshape(probs[lv].size)
        n_q = np.int64(0)  # queued prob refreshes (not a literal 0: see _fill_free's total)
        ver = versions[lv]
        state = states[lv]
        state_ver = state_versions[lv]
        n_cand = ntx * tile_dims[lv, 3]
        for k in range(n_cand):  # clamp bits of new tiles, or of tiles written by others
            sl = slots[k]
            if sl >= 0 and state_ver[sl] != ver[sl]:
                _clamp_bits(pool[sl], state[sl], lo_min, lo_max)
                state_ver[sl] = ver[sl]
        st_flat = state.reshape(state.size)  # [((slot * t + row) * segs + g) * 2 + 0 / 1]
        words_todo = word_tmp[0]  # the t == 64 path's list of words with cells to visit
        words_occ = word_tmp[1]
        words_state = word_tmp[2]  # index in st_flat; the word's first cell is 32 times it
        words_tile = word_tmp[3]  # index in slots / changed
        n_words = np.int64(0)
        ty = lj0 // t  # tile row and row in the tile of mask row r (no division per row)
        rr = lj0 - ty * t
        for r in range(lh):
            if r > 0:
                rr += 1
                if rr == t:
                    rr = 0
                    ty += 1
            c0 = ext[r, 0]
            c1 = ext[r, 1]
            if c1 < c0:
                continue
            ext[r, 0] = _EMPTY
            ext[r, 1] = -1
            base = r * stride
            row = (ty - tyf) * ntx
            if t == 64:  # mask word q is row rr of tile column q: list the words to visit
                for q in range(c0 >> 6, (c1 >> 6) + 1):
                    wi = np.uint64(base + q)  # unsigned: no negative-index wraparound code
                    ov = ob[wi]
                    fv = fb[wi] & ~ov
                    ob[wi] = 0
                    fb[wi] = 0
                    sl = max(slots[np.uint64(row + q)], 0)  # (no tile here: no bits either)
                    o = np.uint64((sl * 64 + rr) * 2)
                    todo = (fv & ~(st_flat[o] & clamp_on)) | \
                        (ov & ~(st_flat[o + _ONE] & clamp_on))
                    # appended always, kept only if it has cells to visit: no branch on the
                    # unpredictable todo != 0 (~1 word in 8)
                    words_todo[n_words] = todo
                    words_occ[n_words] = ov
                    words_state[n_words] = o
                    words_tile[n_words] = row + q
                    n_words += 1 if todo != 0 else 0
                continue
            # any other tile size (the tests' small maps): each tile's 64-cell segments as
            # bit fields of the mask row
            for kx in range(c0 // t, c1 // t + 1):
                sl = slots[row + kx]
                if sl < 0:
                    continue
                ga = max(c0 - kx * t, 0) >> 6
                gb = min(c1 - kx * t, t - 1) >> 6
                for g in range(ga, gb + 1):
                    b = kx * t + 64 * g
                    nb = min(64, t - 64 * g)
                    ov = _field(ob, base, b, nb)
                    fv = _field(fb, base, b, nb) & ~ov
                    o = ((sl * t + rr) * segs + g) * 2
                    at_min = st_flat[o]
                    at_max = st_flat[o + 1]
                    todo = (fv & ~(at_min & clamp_on)) | (ov & ~(at_max & clamp_on))
                    if todo != 0:
                        d, n_q, at_min, at_max = _update_cells(
                            todo, ov, at_min, at_max, pool[sl, rr], (sl * t + rr) * t + 64 * g,
                            64 * g, prob_flat, lo_free, lo_occ, lo_min, lo_max, queue, n_q)
                        st_flat[o] = at_min
                        st_flat[o + 1] = at_max
                        if d:
                            changed[row + kx] = 1
            for q in range(c0 >> 6, (c1 >> 6) + 1):
                fb[base + q] = 0
                ob[base + q] = 0
        if n_words > 0:
            n_q = _visit_words(words_todo, words_occ, words_state, words_tile, n_words,
                               pool.reshape(pool.size), st_flat, changed, prob_flat, lo_free,
                               lo_occ, lo_min, lo_max, queue, n_q)
        _refresh_queued(queue, n_q, prob_flat)
        dty = dirty[lv]
        for k in range(ntx * tile_dims[lv, 3]):
            s = slots[k]
            if s >= 0 and changed[k]:
                ver[s] += 1
                dty[s] = 1
                state_ver[s] = ver[s]  # the clamp bits describe the values just written
    return _OK


@njit(**_HELPER)
def _visit_words(todo, occ, state_at, tile_at, n, logodds_flat, st_flat, changed, prob_flat,
                 lo_free, lo_occ, lo_min, lo_max, queue, n_q):
    """_update_cells for the listed words of a 64-cell tile level, as one loop over their
    cells (one iteration per cell; moving on to the next word is a select, not the exit of
    an inner loop, which would be mispredicted once per word). Returns the queue length."""
    k = 0
    cur = todo[0]
    while True:
        q = np.uint64(trailing_zeros(cur))
        bit = _ONE << q
        o = state_at[k]
        c = o * np.uint64(32) + q  # flat cell index: (slot * 64 + row) * 64 + q
        v = logodds_flat[c]
        nv = min(max(v + (lo_occ if (occ[k] & bit) != 0 else lo_free), lo_min), lo_max)
        if nv != v:
            logodds_flat[c] = nv
            if n_q == queue.shape[1]:
                n_q = _refresh_queued(queue, n_q, prob_flat)
            queue[0, n_q] = c
            queue[1, n_q] = nv
            n_q += 1
            st_flat[o] = st_flat[o] | bit if nv == lo_min else st_flat[o] & ~bit
            st_flat[o + _ONE] = st_flat[o + _ONE] | bit if nv == lo_max else \
                st_flat[o + _ONE] & ~bit
            changed[tile_at[k]] = 1
        cur &= cur - _ONE
        done = cur == 0
        k += 1 if done else 0
        if k == n:
            break
        nxt = todo[k]
        cur = nxt if done else cur
    return n_q


@njit(**_HELPER)
def _update_cells(todo, ov, at_min, at_max, lrow, flat0, c0, prob_flat, lo_free, lo_occ,
                  lo_min, lo_max, queue, n_q):
    """Update the cells of bits `todo` of one 64-cell segment (cells c0 + bit of the log-odds
    row lrow; flat0 + bit their flat prob index): occupied where ov has the bit, else free;
    keep the segment's clamp bits at_min / at_max. The prob refresh of a changed cell is
    queued (queue[0] flat prob index, queue[1] new log-odds) and done in batches by
    _refresh_queued, where the sigmoid vectorises. Returns (whether a value changed, the new
    queue length, at_min, at_max)."""
    differs = False
    while todo != 0:
        q = trailing_zeros(todo)  # the lowest set bit (llvm.cttz: tzcnt)
        bit = _ONE << np.uint64(q)
        todo &= ~bit
        c = c0 + q
        v = lrow[c]
        d = lo_occ if (ov & bit) != 0 else lo_free
        nv = min(max(v + d, lo_min), lo_max)
        if nv != v:
            lrow[c] = nv
            if n_q == queue.shape[1]:
                n_q = _refresh_queued(queue, n_q, prob_flat)
            queue[0, n_q] = flat0 + q
            queue[1, n_q] = nv
            n_q += 1
            differs = True
            at_min = at_min | bit if nv == lo_min else at_min & ~bit
            at_max = at_max | bit if nv == lo_max else at_max & ~bit
    return differs, n_q, at_min, at_max


@njit(**_HELPER)
def _refresh_queued(queue, n_q, prob_flat):
    """prob of the queued cells from their new log-odds; returns 0 (the emptied queue)."""
    vals = queue[1, :n_q]
    out = queue[2, :n_q]
    for i in range(n_q):  # contiguous: vectorises
        out[i] = sigmoid32(vals[i])
    idx = queue[0, :n_q]
    for i in range(n_q):
        prob_flat[np.int64(idx[i])] = out[i]
    return 0


@njit(**_HELPER)
def _clamp_bits(tile, bits, lo_min, lo_max):
    """Recompute a tile's clamp bits: bits[row, g, 0] bit q = cell 64 g + q of the row is at
    lo_min, bits[row, g, 1] the same for lo_max."""
    t = tile.shape[1]
    for a in range(tile.shape[0]):
        row = tile[a]
        for g in range(bits.shape[1]):
            at_min = np.uint64(0)
            at_max = np.uint64(0)
            for q in range(min(64, t - 64 * g)):
                v = row[64 * g + q]
                bit = _ONE << np.uint64(q)
                at_min |= bit if v == lo_min else np.uint64(0)
                at_max |= bit if v == lo_max else np.uint64(0)
            bits[a, g, 0] = at_min
            bits[a, g, 1] = at_max
