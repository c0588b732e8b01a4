"""Compiled (numba) grid kernels for drawing P2D worlds fast: Dijkstra fields and the distance table.

The same moves and definitions as :mod:`flightsim.envs.astar` (4 edge moves of 1 cell, 4 corner
moves of sqrt(2) with no corner cutting) and as ``p2d._distance_table``; the tests compare them
with those pure-Python/numpy versions. A procedural training world needs one field per UAV and
one table, so these are what keeps a new world per episode cheap (the figures in
:mod:`flightsim.envs.p2d_worlds`).

Grids are ``occupied[row, col]`` bool arrays, row 0 northern-most; lengths are in cells.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

SQRT2 = math.sqrt(2.0)
_MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1], [-1, -1], [-1, 1], [1, -1], [1, 1]], dtype=np.int64)
"""(8, 2) grid moves (d_row, d_col): the 4 straight ones first, then the diagonals (the kernels' move order)."""


@numba.njit(cache=True, nogil=True, inline="always")
def _move_step(occ: NDArray[np.bool_], r: int, c: int, m: int) -> float:
    """Length (cells) of move m from (r, c): 1 or sqrt(2); 0.0 where it leaves the grid, enters an
    obstacle or cuts the corner of one (a diagonal needs both cells beside it free)."""
    h, w = occ.shape
    dr, dc = _MOVES[m, 0], _MOVES[m, 1]
    rr, cc = r + dr, c + dc
    if rr < 0 or rr >= h or cc < 0 or cc >= w or occ[rr, cc]:
        return 0.0
    if m >= 4:
        if occ[r + dr, c] or occ[r, c + dc]:
            return 0.0
        return SQRT2
    return 1.0


@numba.njit(cache=True, nogil=True)
def _best_move(field: NDArray[np.float64], occ: NDArray[np.bool_], cost: NDArray[np.float64], r: int, c: int,
               diagonal: bool) -> tuple[int, int]:  # fmt: skip
    """The neighbour of (r, c) with the least field + step * cost (the next cell down a
    :func:`distance_field_fast` field), or (-1, -1) if none is reachable; ties: the first in _MOVES."""
    best = np.inf
    br, bc = -1, -1
    for m in range(8 if diagonal else 4):
        step = _move_step(occ, r, c, m)
        if step == 0.0:
            continue
        rr, cc = r + _MOVES[m, 0], c + _MOVES[m, 1]
        v = field[rr, cc] + step * cost[rr, cc]
        if v < best:
            best, br, bc = v, rr, cc
    return br, bc


@numba.njit(cache=True, nogil=True)
def _push(keys: NDArray[np.float64], vals: NDArray[np.int64], n: int, key: float, val: int) -> int:
    """Binary min-heap in arrays: insert (key, val) at size n; returns the new size."""
    i = n
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] <= key:
            break
        keys[i], vals[i] = keys[parent], vals[parent]
        i = parent
    keys[i], vals[i] = key, val
    return n + 1


@numba.njit(cache=True, nogil=True)
def _pop(keys: NDArray[np.float64], vals: NDArray[np.int64], n: int) -> tuple[float, int, int]:
    """Remove the smallest (key, val) of a heap of size n; returns (key, val, new size)."""
    key, val = keys[0], vals[0]
    n -= 1
    lk, lv = keys[n], vals[n]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= n:
            break
        if child + 1 < n and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= lk:
            break
        keys[i], vals[i] = keys[child], vals[child]
        i = child
    if n > 0:
        keys[i], vals[i] = lk, lv
    return key, val, n


@numba.njit(cache=True, nogil=True)
def _field(occ: NDArray[np.bool_], gr: int, gc: int, cost: NDArray[np.float64], diagonal: bool,
           sr: int, sc: int) -> NDArray[np.float64]:  # fmt: skip
    h, w = occ.shape
    dist = np.full((h, w), np.inf)
    if occ[gr, gc]:
        return dist
    dist[gr, gc] = 0.0
    cap = 8 * h * w + 1
    keys = np.empty(cap)
    vals = np.empty(cap, dtype=np.int64)
    n = _push(keys, vals, 0, 0.0, gr * w + gc)
    while n > 0:
        d, v, n = _pop(keys, vals, n)
        r, c = v // w, v % w
        if d > dist[r, c]:
            continue
        if r == sr and c == sc:
            break  # the stop cell is settled, and so is every cell nearer the goal
        # reverse search: the forward move (r', c') -> (r, c) costs step * cost[r, c]
        k = cost[r, c]
        for m in range(8 if diagonal else 4):
            step = _move_step(occ, r, c, m)
            if step == 0.0:
                continue
            rr, cc = r + _MOVES[m, 0], c + _MOVES[m, 1]
            nd = d + step * k
            if nd < dist[rr, cc]:
                dist[rr, cc] = nd
                n = _push(keys, vals, n, nd, rr * w + cc)
    return dist


def distance_field_fast(
    occupied: NDArray[np.bool_],
    goal: tuple[int, int],
    *,
    diagonal: bool = True,
    cell_cost: NDArray[np.float64] | None = None,
    stop: tuple[int, int] | None = None,
) -> NDArray[np.float64]:
    """(H, W) shortest-path cost from every cell to goal (inf where unreachable or occupied).

    Without cell_cost it equals :func:`flightsim.envs.astar.distance_field` (path length in cells).
    With cell_cost (H, W), entering a cell costs step * cell_cost[cell], as in
    :func:`flightsim.envs.astar.astar`, so ``field[start]`` is the cost of A*'s path from start.
    stop: end the search once this cell is settled (Dijkstra's order: every cell nearer the goal is
    exact, the rest are upper bounds or inf), enough for :func:`descend_path` from it.
    """
    occ = np.ascontiguousarray(occupied, dtype=np.bool_)
    cost = np.ones(occ.shape) if cell_cost is None else np.ascontiguousarray(cell_cost, dtype=np.float64)
    sr, sc = (-1, -1) if stop is None else (int(stop[0]), int(stop[1]))
    return np.asarray(_field(occ, int(goal[0]), int(goal[1]), cost, bool(diagonal), sr, sc))


@numba.njit(cache=True, nogil=True)
def _descend(field: NDArray[np.float64], occ: NDArray[np.bool_], cost: NDArray[np.float64], sr: int, sc: int,
             diagonal: bool) -> NDArray[np.int64]:  # fmt: skip
    h, w = occ.shape
    out = np.empty((h * w, 2), dtype=np.int64)
    r, c = sr, sc
    out[0, 0], out[0, 1] = r, c
    n = 1
    while field[r, c] > 0.0 and n < h * w:
        br, bc = _best_move(field, occ, cost, r, c, diagonal)
        if br < 0:
            break
        r, c = br, bc
        out[n, 0], out[n, 1] = r, c
        n += 1
    return out[:n]


def descend_path(
    field: NDArray[np.float64],
    occupied: NDArray[np.bool_],
    start: tuple[int, int],
    *,
    diagonal: bool = True,
    cell_cost: NDArray[np.float64] | None = None,
) -> NDArray[np.int64]:
    """(K, 2) cells of a shortest path from start down a :func:`distance_field_fast` field to its goal.

    Each move goes to the neighbour with the least (step cost + field); ends at the goal (field 0).
    Empty when start is unreachable.
    """
    occ = np.ascontiguousarray(occupied, dtype=np.bool_)
    if not np.isfinite(field[start]):
        return np.zeros((0, 2), dtype=np.int64)
    cost = np.ones(occ.shape) if cell_cost is None else np.ascontiguousarray(cell_cost, dtype=np.float64)
    return np.asarray(_descend(np.ascontiguousarray(field), occ, cost, int(start[0]), int(start[1]), bool(diagonal)))


@numba.njit(cache=True, nogil=True)
def _table(occ: NDArray[np.bool_], s: int, reach: int) -> NDArray[np.float32]:
    h, w = occ.shape
    k = reach + 1
    hs, ws = h * s, w * s
    g = np.full((hs, w), np.inf)
    for u in range(hs):
        y = (u + 0.5) / s
        ry = int(math.floor(y))
        for off in range(-k, k + 1):
            r = ry + off
            if r < 0 or r >= h:
                continue
            dy = max(abs(y - (r + 0.5)) - 0.5, 0.0)
            dy2 = dy * dy
            for c in range(w):
                if occ[r, c] and dy2 < g[u, c]:
                    g[u, c] = dy2
    # column offsets and their squared distances per sample column (invalid columns: inf)
    cols = np.empty((ws, 2 * k + 1), dtype=np.int64)
    dx2 = np.empty((ws, 2 * k + 1))
    for v in range(ws):
        x = (v + 0.5) / s
        cx = int(math.floor(x))
        for j in range(2 * k + 1):
            c = cx + j - k
            if c < 0 or c >= w:
                cols[v, j] = 0
                dx2[v, j] = np.inf
            else:
                dx = max(abs(x - (c + 0.5)) - 0.5, 0.0)
                cols[v, j] = c
                dx2[v, j] = dx * dx
    out = np.empty((hs, ws), dtype=np.float32)
    for u in range(hs):
        for v in range(ws):
            best = np.inf
            for j in range(2 * k + 1):
                val = g[u, cols[v, j]] + dx2[v, j]
                if val < best:
                    best = val
            out[u, v] = min(math.sqrt(best), float(k))
    return out


def distance_table_fast(occupied: NDArray[np.bool_], samples_per_cell: int, reach_cells: int) -> NDArray[np.float32]:
    """The static-distance table of ``p2d._distance_table`` (same samples, same definition), compiled."""
    occ = np.ascontiguousarray(occupied, dtype=np.bool_)
    return np.asarray(_table(occ, int(samples_per_cell), int(reach_cells)))


@numba.njit(cache=True, nogil=True)
def _potential(geo: NDArray[np.float64], world: NDArray[np.int64], pos: NDArray[np.float64], north_max_m: float,
               east_min_m: float, cell_m: float) -> NDArray[np.float64]:  # fmt: skip
    m_rows, n = pos.shape[0], pos.shape[1]
    h, w = geo.shape[2] - 2, geo.shape[3] - 2
    out = np.empty((m_rows, n))
    for m in range(m_rows):
        k = world[m]
        for a in range(n):
            pn, pe = pos[m, a, 0], pos[m, a, 1]
            r0 = min(max(int(math.floor((north_max_m - pn) / cell_m)), -1), h)
            c0 = min(max(int(math.floor((pe - east_min_m) / cell_m)), -1), w)
            best = np.inf
            for dr in range(-1, 2):
                r = min(max(r0 + dr, -1), h)
                cn = north_max_m - (r + 0.5) * cell_m
                for dc in range(-1, 2):
                    c = min(max(c0 + dc, -1), w)
                    ce = east_min_m + (c + 0.5) * cell_m
                    v = geo[k, a, r + 1, c + 1] + math.sqrt((pn - cn) ** 2 + (pe - ce) ** 2)
                    if v < best:
                        best = v
            out[m, a] = best
    return out


@numba.njit(cache=True, nogil=True)
def _clearance(occ_pad: NDArray[np.bool_], world: NDArray[np.int64], pos: NDArray[np.float64], north_max_m: float,
               east_min_m: float, cell_m: float, pad: int) -> NDArray[np.float64]:  # fmt: skip
    m = pos.shape[0]
    hp, wp = occ_pad.shape[1], occ_pad.shape[2]
    out = np.empty(m)
    for i in range(m):
        k = world[i]
        rows = (north_max_m - pos[i, 0]) / cell_m + pad
        cols = (pos[i, 1] - east_min_m) / cell_m + pad
        r0 = min(max(int(math.floor(rows)), 1), hp - 2)
        c0 = min(max(int(math.floor(cols)), 1), wp - 2)
        best = 1.0
        for dr in range(-1, 2):
            r = r0 + dr
            dy = max(abs(rows - (r + 0.5)) - 0.5, 0.0)
            for dc in range(-1, 2):
                c = c0 + dc
                if occ_pad[k, r, c]:
                    dx = max(abs(cols - (c + 0.5)) - 0.5, 0.0)
                    d = math.sqrt(dx * dx + dy * dy)
                    if d < best:
                        best = d
        out[i] = min(best, 1.0) * cell_m
    return out


def clearance(occ_pad: NDArray[np.bool_], world: NDArray[np.int64], pos_m: NDArray[np.float64], north_max_m: float,
              east_min_m: float, cell_m: float, pad: int) -> NDArray[np.float64]:  # fmt: skip
    """(M,) distance of points pos_m (M, 2) [north, east] m to the nearest occupied cell among the 3 x 3
    cells around each, capped at one cell, metres (``flightsim.envs.p2d._clearance_m``'s definition,
    compiled). occ_pad (K, H + 2 pad, W + 2 pad): the padded occupancy of each world (the world's
    edge is occupied padding); world (M,): the world of each point."""
    return np.asarray(_clearance(np.ascontiguousarray(occ_pad), np.ascontiguousarray(world, dtype=np.int64),
                                 np.ascontiguousarray(pos_m, dtype=np.float64), float(north_max_m), float(east_min_m),
                                 float(cell_m), int(pad)))  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _local_grid(table: NDArray[np.float32], world: NDArray[np.int64], pos: NDArray[np.float64],
                off: NDArray[np.float64], active: NDArray[np.bool_], north_max_m: float, east_min_m: float,
                cell_m: float, pad: int, per_cell: int, reach_m: float,
                inflate_m: float) -> NDArray[np.float64]:  # fmt: skip
    b, n, gg = off.shape[0], off.shape[1], off.shape[2]
    h, w = table.shape[1], table.shape[2]
    out = np.empty((b, n, gg))
    for k in range(b):
        wk = world[k]
        for i in range(n):
            pn, pe = pos[k, i, 0], pos[k, i, 1]
            for g in range(gg):
                rows = (north_max_m - (pn + off[k, i, g, 0])) / cell_m + pad
                cols = ((pe + off[k, i, g, 1]) - east_min_m) / cell_m + pad
                u = min(max(int(math.floor(rows * per_cell)), 0), h - 1)
                v = min(max(int(math.floor(cols * per_cell)), 0), w - 1)
                out[k, i, g] = float(table[wk, u, v]) * cell_m
            for j in range(n):
                if j == i or not active[k, j]:
                    continue
                rn, re = pn - pos[k, j, 0], pe - pos[k, j, 1]
                if not math.sqrt(rn * rn + re * re) < reach_m:
                    continue  # cannot come within range of any of i's cells
                for g in range(gg):
                    dn, de = rn + off[k, i, g, 0], re + off[k, i, g, 1]
                    d = math.sqrt(dn * dn + de * de)
                    if inflate_m > 0.0:
                        d = max(d - inflate_m, 0.0)
                    if d < out[k, i, g]:
                        out[k, i, g] = d
    return out


def local_grid(table: NDArray[np.float32], world: NDArray[np.int64], pos_m: NDArray[np.float64],
               offsets_m: NDArray[np.float64], active: NDArray[np.bool_], north_max_m: float, east_min_m: float,
               cell_m: float, pad: int, per_cell: int, reach_m: float,
               inflate_m: float = 0.0) -> NDArray[np.float64]:  # fmt: skip
    """(B, N, C) distance, metres, from each of a UAV's C local-grid cell centres to the nearest obstacle
    (the static table: ``table`` (K, rows, cols) float32 cells, ``per_cell`` samples per map cell, of
    the padded map) or other flying UAV (``active``, only UAVs within ``reach_m`` of the UAV).

    pos_m (B, N, 2) [north, east]; offsets_m (B, N, C, 2) each UAV's cell centres relative to it;
    world (B,): the world of each copy; distances to UAVs are reduced by ``inflate_m`` (floored at 0).
    ``flightsim.envs.p2d._Engine.observe``'s grid, compiled."""
    return np.asarray(_local_grid(np.ascontiguousarray(table), np.ascontiguousarray(world, dtype=np.int64),
                                  np.ascontiguousarray(pos_m, dtype=np.float64),
                                  np.ascontiguousarray(offsets_m, dtype=np.float64), np.ascontiguousarray(active),
                                  float(north_max_m), float(east_min_m), float(cell_m), int(pad), int(per_cell),
                                  float(reach_m), float(inflate_m)))  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _neighbours(pos: NDArray[np.float64], cos_h: NDArray[np.float64], sin_h: NDArray[np.float64],
                speed: NDArray[np.float64], active: NDArray[np.bool_], k: int, range_m: float, vel_scale: float,
                body: bool) -> NDArray[np.float64]:  # fmt: skip
    b, n = pos.shape[0], pos.shape[1]
    out = np.zeros((b, n, k, 5))
    key = np.empty(n)
    for c in range(b):
        for i in range(n):
            if not active[c, i]:
                continue
            for j in range(n):
                key[j] = np.inf
                if j != i and active[c, j]:
                    rn, re = pos[c, j, 0] - pos[c, i, 0], pos[c, j, 1] - pos[c, i, 1]
                    d = math.sqrt(rn * rn + re * re)
                    if d < range_m:
                        key[j] = d
            for slot in range(k):
                best, jb = np.inf, -1
                for j in range(n):  # the nearest left, the lower index on a tie (a stable sort's order)
                    if key[j] < best:
                        best, jb = key[j], j
                if jb < 0:
                    break
                key[jb] = np.inf
                rn, re = pos[c, jb, 0] - pos[c, i, 0], pos[c, jb, 1] - pos[c, i, 1]
                vn = cos_h[c, jb] * speed[c, jb] - cos_h[c, i] * speed[c, i]
                ve = sin_h[c, jb] * speed[c, jb] - sin_h[c, i] * speed[c, i]
                if body:
                    ci, si = cos_h[c, i], sin_h[c, i]
                    rn, re = rn * ci + re * si, -rn * si + re * ci
                    vn, ve = vn * ci + ve * si, -vn * si + ve * ci
                out[c, i, slot, 0] = rn / range_m
                out[c, i, slot, 1] = re / range_m
                out[c, i, slot, 2] = min(max(vn / vel_scale, -1.0), 1.0)
                out[c, i, slot, 3] = min(max(ve / vel_scale, -1.0), 1.0)
                out[c, i, slot, 4] = 1.0
    return out


def neighbours(pos_m: NDArray[np.float64], cos_h: NDArray[np.float64], sin_h: NDArray[np.float64],
               speed_m_s: NDArray[np.float64], active: NDArray[np.bool_], k: int, range_m: float,
               vel_scale_m_s: float, body: bool) -> NDArray[np.float64]:  # fmt: skip
    """(B, N, K, 5) the K nearest other active UAVs within ``range_m`` of each active UAV, nearest first
    (the lower index on a tie): [position difference over range_m (2), velocity difference over
    vel_scale_m_s clipped to [-1, 1] (2), 1], in the UAV's frame [forward, right] with ``body``, else
    [north, east]; empty slots and inactive UAVs all 0. pos_m (B, N, 2) [north, east] m; cos_h, sin_h,
    speed_m_s (B, N) of the headings and speeds. ``flightsim.envs.p2d``'s neighbour slots, compiled."""
    return np.asarray(_neighbours(np.ascontiguousarray(pos_m, dtype=np.float64),
                                  np.ascontiguousarray(cos_h, dtype=np.float64),
                                  np.ascontiguousarray(sin_h, dtype=np.float64),
                                  np.ascontiguousarray(speed_m_s, dtype=np.float64), np.ascontiguousarray(active),
                                  int(k), float(range_m), float(vel_scale_m_s), bool(body)))  # fmt: skip


def geodesic_potential(geo: NDArray[np.float64], world: NDArray[np.int64], pos_m: NDArray[np.float64],
                       north_max_m: float, east_min_m: float, cell_m: float) -> NDArray[np.float64]:  # fmt: skip
    """(M, N) geodesic distance of points pos_m (M, N, 2) [north, east] m to each UAV's goal.

    geo (K, N, H + 2, W + 2): one padded Dijkstra field per world and UAV, metres (inf where blocked);
    world (M,): the world of each row. The value is min over the 3 x 3 cells c around the point of
    geo[c] + |point - centre(c)| (``flightsim.envs.p2d._potential_m``'s definition, compiled).
    """
    return np.asarray(_potential(np.ascontiguousarray(geo), np.ascontiguousarray(world, dtype=np.int64),
                                 np.ascontiguousarray(pos_m, dtype=np.float64), float(north_max_m), float(east_min_m),
                                 float(cell_m)))  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _route_next(occ: NDArray[np.bool_], field: NDArray[np.float64], cost: NDArray[np.float64],
                steps: int) -> NDArray[np.int32]:  # fmt: skip
    h, w = occ.shape
    hp, wp = h + 2, w + 2
    nxt = np.arange(hp * wp).astype(np.int64)  # padded flat index -> next cell (itself by default)
    for r in range(h):
        for c in range(w):
            # the goal (field 0), obstacles and unreachable cells stay where they are
            if occ[r, c] or not 0.0 < field[r, c] < np.inf:
                continue
            br, bc = _best_move(field, occ, cost, r, c, True)
            if br >= 0:
                nxt[(r + 1) * wp + c + 1] = (br + 1) * wp + bc + 1
    out = np.empty(hp * wp, dtype=np.int32)
    for i in range(hp * wp):
        j = i
        for _ in range(steps):
            j = nxt[j]
        out[i] = j
    return out


def route_next(occupied: NDArray[np.bool_], field: NDArray[np.float64], cell_cost: NDArray[np.float64],
               steps: int) -> NDArray[np.int32]:  # fmt: skip
    """((H + 2) * (W + 2),) flat index, on the grid padded by one cell, of the cell ``steps`` moves down
    ``field`` (a :func:`distance_field_fast` field with ``cell_cost``) from every cell, each move as
    :func:`descend_path` makes it. Goal, occupied, unreachable and padding cells map to themselves."""
    return np.asarray(_route_next(np.ascontiguousarray(occupied, dtype=np.bool_), np.ascontiguousarray(field),
                                  np.ascontiguousarray(cell_cost, dtype=np.float64), int(steps)))  # fmt: skip
