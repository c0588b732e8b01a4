"""Grid search on 2D occupancy grids: A* (8-connected, octile heuristic), Dijkstra distance fields.

Grids are boolean arrays ``occupied[row, col]`` (True = obstacle), row 0 the northern-most row and
col 0 the western-most, as :class:`flightsim.scenario.Grid` stores them. Cells are ``(row, col)``
tuples; lengths are in cells (multiply by the cell size for metres).

Moves: the 4 edge neighbours cost 1 and, with ``diagonal=True``, the 4 corner neighbours cost
sqrt(2). A diagonal move is allowed only when both cells it passes between are free (no corner
cutting): a point UAV that keeps a safe distance from obstacles cannot squeeze between two cells
that touch at a corner.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numpy.typing import NDArray

Cell = tuple[int, int]

SQRT2 = math.sqrt(2.0)
_EDGE = ((-1, 0), (1, 0), (0, -1), (0, 1))
_CORNER = ((-1, -1), (-1, 1), (1, -1), (1, 1))


def octile(a: Cell, b: Cell) -> float:
    """Octile distance between cells, in cells: the 8-connected path length on an empty grid."""
    dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc)


def _moves(occupied: NDArray[np.bool_], cell: Cell, diagonal: bool) -> list[tuple[int, int, float]]:
    """Neighbours (row, col, step length in cells) reachable from cell in one move."""
    n_rows, n_cols = occupied.shape
    r, c = cell
    out: list[tuple[int, int, float]] = []
    for dr, dc in _EDGE:
        rr, cc = r + dr, c + dc
        if 0 <= rr < n_rows and 0 <= cc < n_cols and not occupied[rr, cc]:
            out.append((rr, cc, 1.0))
    if diagonal:
        for dr, dc in _CORNER:
            rr, cc = r + dr, c + dc
            if (
                0 <= rr < n_rows
                and 0 <= cc < n_cols
                and not occupied[rr, cc]
                and not occupied[r + dr, c]
                and not occupied[r, c + dc]
            ):
                out.append((rr, cc, SQRT2))
    return out


def astar(
    occupied: NDArray[np.bool_],
    start: Cell,
    goal: Cell,
    *,
    diagonal: bool = True,
    cell_cost: NDArray[np.float64] | None = None,
) -> list[Cell] | None:
    """Shortest path from start to goal over free cells, both ends included; None when unreachable.

    occupied: (H, W) bool. cell_cost: optional (H, W) multiplier >= 1 of the cost of entering a cell
    (the map generator uses it to route corridors); without it the path is the shortest in cells.
    Ties are broken deterministically (by insertion order), so the same grid gives the same path.
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ[start] or occ[goal]:
        return None
    if cell_cost is not None and float(np.min(cell_cost)) < 1.0:
        raise ValueError("cell_cost must be >= 1 everywhere (the octile heuristic must stay admissible)")
    h = octile if diagonal else (lambda a, b: float(abs(a[0] - b[0]) + abs(a[1] - b[1])))
    g: dict[Cell, float] = {start: 0.0}
    parent: dict[Cell, Cell] = {}
    counter = 0
    heap: list[tuple[float, int, Cell]] = [(h(start, goal), counter, start)]
    closed: set[Cell] = set()
    while heap:
        _, _, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        if cell == goal:
            path = [cell]
            while cell in parent:
                cell = parent[cell]
                path.append(cell)
            return path[::-1]
        closed.add(cell)
        g_cell = g[cell]
        for rr, cc, step in _moves(occ, cell, diagonal):
            nxt = (rr, cc)
            cost = step if cell_cost is None else step * float(cell_cost[rr, cc])
            g_new = g_cell + cost
            if g_new < g.get(nxt, math.inf):
                g[nxt] = g_new
                parent[nxt] = cell
                counter += 1
                heapq.heappush(heap, (g_new + h(nxt, goal), counter, nxt))
    return None


def path_length_cells(path: list[Cell]) -> float:
    """Length of a cell path in cells (1 per edge move, sqrt(2) per diagonal move)."""
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path[:-1], path[1:], strict=True)))


def distance_field(occupied: NDArray[np.bool_], goal: Cell, *, diagonal: bool = True) -> NDArray[np.float64]:
    """(H, W) shortest-path length from every cell to goal, in cells (inf where unreachable or occupied).

    Dijkstra from the goal with the same moves as :func:`astar` (moves are symmetric), so
    ``field[start]`` equals the A* path length from start to goal.
    """
    occ = np.asarray(occupied, dtype=bool)
    dist = np.full(occ.shape, np.inf)
    if occ[goal]:
        return dist
    dist[goal] = 0.0
    heap: list[tuple[float, Cell]] = [(0.0, goal)]
    while heap:
        d, cell = heapq.heappop(heap)
        if d > dist[cell]:
            continue
        for rr, cc, step in _moves(occ, cell, diagonal):
            nd = d + step
            if nd < dist[rr, cc]:
                dist[rr, cc] = nd
                heapq.heappush(heap, (nd, (rr, cc)))
    return dist


def inflate(occupied: NDArray[np.bool_], radius_cells: int) -> NDArray[np.bool_]:
    """Occupancy grown by a disc of radius_cells (cells whose centres lie that close to an obstacle cell)."""
    occ = np.asarray(occupied, dtype=bool)
    if radius_cells <= 0:
        return occ.copy()
    out = occ.copy()
    n_rows, n_cols = occ.shape
    for dr in range(-radius_cells, radius_cells + 1):
        for dc in range(-radius_cells, radius_cells + 1):
            if dr * dr + dc * dc > radius_cells * radius_cells:
                continue
            src = occ[max(0, -dr) : n_rows - max(0, dr), max(0, -dc) : n_cols - max(0, dc)]
            out[max(0, dr) : n_rows - max(0, -dr), max(0, dc) : n_cols - max(0, -dc)] |= src
    return out
