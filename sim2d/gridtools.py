"""Grid kernels for worlds and routes: flood fill, distance transform, A*, line of sight.

Grids are indexed [row, col] with row = y (up) and col = x, cells of side ``res`` [m].
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.kernel_cache import njit


@njit(cache=True)
def _flood(passable, seed_rows, seed_cols):
    rows, cols = passable.shape
    reached = np.zeros((rows, cols), dtype=np.bool_)
    stack = np.empty(rows * cols, dtype=np.int64)
    top = 0
    for k in range(seed_rows.shape[0]):
        r, c = seed_rows[k], seed_cols[k]
        if 0 <= r < rows and 0 <= c < cols and passable[r, c] and not reached[r, c]:
            reached[r, c] = True
            stack[top] = r * cols + c
            top += 1
    while top > 0:
        top -= 1
        r, c = divmod(stack[top], cols)
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < rows and 0 <= cc < cols and passable[rr, cc] and not reached[rr, cc]:
                reached[rr, cc] = True
                stack[top] = rr * cols + cc
                top += 1
    return reached


def flood_fill(passable: np.ndarray, seeds_rc) -> np.ndarray:
    """Cells reachable (4-connected) through ``passable`` from the seed cells (row, col)."""
    seeds = np.asarray(seeds_rc, dtype=np.int64).reshape(-1, 2)
    return _flood(np.ascontiguousarray(passable, dtype=np.bool_), seeds[:, 0].copy(),
                  seeds[:, 1].copy())


@njit(cache=True)
def _chamfer(blocked):
    # two-pass 3-4 chamfer distance to the nearest blocked cell, in cells (within ~8 %)
    rows, cols = blocked.shape
    big = 1e18
    d = np.empty((rows, cols))
    for r in range(rows):
        for c in range(cols):
            d[r, c] = 0.0 if blocked[r, c] else big
    for r in range(rows):
        for c in range(cols):
            v = d[r, c]
            if r > 0:
                v = min(v, d[r - 1, c] + 3.0)
                if c > 0:
                    v = min(v, d[r - 1, c - 1] + 4.0)
                if c < cols - 1:
                    v = min(v, d[r - 1, c + 1] + 4.0)
            if c > 0:
                v = min(v, d[r, c - 1] + 3.0)
            d[r, c] = v
    for r in range(rows - 1, -1, -1):
        for c in range(cols - 1, -1, -1):
            v = d[r, c]
            if r < rows - 1:
                v = min(v, d[r + 1, c] + 3.0)
                if c > 0:
                    v = min(v, d[r + 1, c - 1] + 4.0)
                if c < cols - 1:
                    v = min(v, d[r + 1, c + 1] + 4.0)
            if c < cols - 1:
                v = min(v, d[r, c + 1] + 3.0)
            d[r, c] = v
    return d / 3.0


def clearance(blocked: np.ndarray, res: float) -> np.ndarray:
    """Approximate distance [m] from each cell centre to the nearest blocked cell (chamfer
    3-4, never more than 8 % over the Euclidean distance); cells outside the grid count as
    blocked."""
    padded = np.ones((blocked.shape[0] + 2, blocked.shape[1] + 2), dtype=np.bool_)
    padded[1:-1, 1:-1] = blocked
    return _chamfer(padded)[1:-1, 1:-1] * res


@njit(cache=True)
def _astar(cost, start_r, start_c, goal_r, goal_c):
    # 8-connected A* on per-cell traversal costs (inf = blocked); binary heap on arrays
    rows, cols = cost.shape
    n = rows * cols
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    heap_f = np.empty(n // 8 + 64)  # lazy-deletion heap, grown on demand
    heap_i = np.empty(n // 8 + 64, dtype=np.int64)
    size = 0
    s = start_r * cols + start_c
    goal = goal_r * cols + goal_c
    g[s] = 0.0
    heap_f[0] = 0.0
    heap_i[0] = s
    size = 1
    sq2 = math.sqrt(2.0)
    while size > 0:
        cur = heap_i[0]
        # pop
        size -= 1
        lf, li = heap_f[size], heap_i[size]
        k = 0
        while True:
            ch = 2 * k + 1
            if ch >= size:
                break
            if ch + 1 < size and heap_f[ch + 1] < heap_f[ch]:
                ch += 1
            if heap_f[ch] >= lf:
                break
            heap_f[k] = heap_f[ch]
            heap_i[k] = heap_i[ch]
            k = ch
        heap_f[k] = lf
        heap_i[k] = li
        if closed[cur]:
            continue
        closed[cur] = True
        if cur == goal:
            break
        r, c = divmod(cur, cols)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == 0 and dc == 0:
                    continue
                rr, cc = r + dr, c + dc
                if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
                    continue
                if not np.isfinite(cost[rr, cc]):
                    continue
                if dr != 0 and dc != 0 and (not np.isfinite(cost[r, cc])
                                            or not np.isfinite(cost[rr, c])):
                    continue  # no corner cutting
                nb = rr * cols + cc
                step = sq2 if (dr != 0 and dc != 0) else 1.0
                ng = g[cur] + step * 0.5 * (cost[r, c] + cost[rr, cc])
                if ng < g[nb]:
                    g[nb] = ng
                    parent[nb] = cur
                    h = math.hypot(rr - goal_r, cc - goal_c)
                    # push
                    if size == heap_f.shape[0]:
                        grown_f = np.empty(2 * size)
                        grown_i = np.empty(2 * size, dtype=np.int64)
                        grown_f[:size] = heap_f[:size]
                        grown_i[:size] = heap_i[:size]
                        heap_f, heap_i = grown_f, grown_i
                    k = size
                    size += 1
                    f = ng + h
                    while k > 0:
                        p = (k - 1) // 2
                        if heap_f[p] <= f:
                            break
                        heap_f[k] = heap_f[p]
                        heap_i[k] = heap_i[p]
                        k = p
                    heap_f[k] = f
                    heap_i[k] = nb
    if not closed[goal]:
        return np.zeros((0, 2), dtype=np.int64)
    length = 1
    cur = goal
    while cur != s:
        cur = parent[cur]
        length += 1
    out = np.empty((length, 2), dtype=np.int64)
    cur = goal
    for k in range(length - 1, -1, -1):
        out[k, 0], out[k, 1] = divmod(cur, cols)
        cur = parent[cur]
    return out


def astar(cost: np.ndarray, start_rc, goal_rc) -> np.ndarray:
    """Cheapest 8-connected path of cells (row, col) [k, 2] from start to goal over per-cell
    costs (>= 1 per cell length, inf = blocked); empty if the goal is unreachable."""
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    return _astar(cost, int(start_rc[0]), int(start_rc[1]), int(goal_rc[0]), int(goal_rc[1]))


@njit(cache=True)
def _line_free(ok, r0, c0, r1, c1):
    # every cell the segment between two cell centres touches (supercover) must be ok
    n = int(max(abs(r1 - r0), abs(c1 - c0)) * 3) + 1
    for k in range(n + 1):
        t = k / n
        r = r0 + (r1 - r0) * t
        c = c0 + (c1 - c0) * t
        for rr in (int(math.floor(r + 0.49)), int(math.floor(r + 0.51))):
            for cc in (int(math.floor(c + 0.49)), int(math.floor(c + 0.51))):
                if not ok[rr, cc]:
                    return False
    return True


def line_free(ok: np.ndarray, a_rc, b_rc) -> bool:
    """True when the straight line between two cell centres stays in ``ok`` cells."""
    return bool(_line_free(np.ascontiguousarray(ok, dtype=np.bool_), float(a_rc[0]),
                           float(a_rc[1]), float(b_rc[0]), float(b_rc[1])))


def simplify_path(ok: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight pruning of a cell path: keep a cell only where the straight line
    from the last kept cell to the next one would leave ``ok``. Returns kept cells [m, 2]."""
    if len(cells) <= 2:
        return cells
    kept = [0]
    i = 0
    while i < len(cells) - 1:
        j = len(cells) - 1
        # binary-ish search from far to near for the farthest visible cell
        lo, hi = i + 1, j
        best = i + 1
        while lo <= hi:
            mid = (lo + hi) // 2
            if line_free(ok, cells[i], cells[mid]):
                best = mid
                lo = mid + 1
            else:
                hi = mid - 1
        kept.append(best)
        i = best
    return cells[kept]
