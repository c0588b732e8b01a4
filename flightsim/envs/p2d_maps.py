"""P2D maps: random occupancy maps at a given obstacle coverage, their scenario files, A* references.

The frame is the scenario's 2D frame: positions are ``[north, east]`` metres; the occupancy grid's
row 0 is the northern-most row and col 0 the western-most, and cell (r, c) has its centre at
``north = north_max - (r + 0.5) * cell_m``, ``east = east_min + (c + 0.5) * cell_m``.

How a map is made (:func:`generate_map`), all from one seed:

1. a smooth random field (white noise blurred with a Gaussian) gives every cell a rank in [0, 1];
2. the starts (in a band along the west edge) and goals (a band along the east edge) are drawn;
3. for each UAV a 4-connected corridor is routed from its start to its goal by A* over a cost that
   is high on high-ranked cells and low on cells already in a corridor, so corridors follow the
   field's valleys and share trunks; corridors are widened to ``corridor_cells``;
4. the highest-ranked cells outside the corridors become obstacles, exactly
   ``round(coverage * H * W)`` of them.

So every start reaches its goal whatever the coverage (the corridors stay free), the obstacles form
blobs like the paper's base maps (Appendix C), and the coverage is exact to one cell. The ten maps
shipped in ``scenarios/p2d`` are :data:`PAPER_MAPS` written by :func:`write_paper_maps`;
``python -m flightsim.envs.p2d_maps [OUT_DIR]`` regenerates them byte for byte.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from flightsim.envs.astar import Cell, astar
from flightsim.scenario import Scenario

# --- the grid frame --------------------------------------------------------------------------


@dataclass(frozen=True)
class GridFrame:
    """Where an occupancy grid lies in the 2D world frame."""

    north_max_m: float
    """North coordinate of the grid's northern edge (row 0's top), metres."""
    east_min_m: float
    """East coordinate of the grid's western edge (col 0's left), metres."""
    cell_m: float
    """Edge length of one cell, metres."""
    n_rows: int
    n_cols: int

    @classmethod
    def of(cls, scn: Scenario) -> GridFrame:
        """The frame of a 2D scenario's grid (one cell per world if it has no grid)."""
        w = scn.world
        if w.grid is None:
            raise ValueError(f"scenario {scn.name!r} has no [world.grid]; P2D maps need an occupancy grid")
        return cls(w.north_m[1], w.east_m[0], w.grid.cell_m, len(w.grid.rows), len(w.grid.rows[0]))

    def center_m(self, cells: NDArray[np.int64]) -> NDArray[np.float64]:
        """(..., 2) integer (row, col) -> (..., 2) [north, east] of the cell centres, metres."""
        rc = np.asarray(cells, dtype=float)
        return np.stack(
            [self.north_max_m - (rc[..., 0] + 0.5) * self.cell_m, self.east_min_m + (rc[..., 1] + 0.5) * self.cell_m],
            axis=-1,
        )

    def cell_of(self, pos_m: NDArray[np.float64]) -> NDArray[np.int64]:
        """(..., 2) [north, east] metres -> (..., 2) integer (row, col) of the containing cell (unclipped)."""
        p = np.asarray(pos_m, dtype=float)
        rows = np.floor((self.north_max_m - p[..., 0]) / self.cell_m)
        cols = np.floor((p[..., 1] - self.east_min_m) / self.cell_m)
        return np.stack([rows, cols], axis=-1).astype(np.int64)


def occupancy(scn: Scenario) -> NDArray[np.bool_]:
    """(H, W) occupancy of a 2D scenario's grid, True where occupied."""
    if scn.world.grid is None:
        raise ValueError(f"scenario {scn.name!r} has no [world.grid]")
    return scn.world.grid.occupancy()


def reference_path(
    occupied: NDArray[np.bool_], frame: GridFrame, start_m: NDArray[np.float64], goal_m: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float]:
    """A* reference path from a start to a goal position, as (K, 2) [north, east] metres and its length, metres.

    The path is the start, the centres of the A* cells between the start's and the goal's cells
    (8-connected, octile heuristic, no corner cutting) and the goal. Raises ValueError when the
    goal cannot be reached.
    """
    s = tuple(int(v) for v in frame.cell_of(np.asarray(start_m)))
    g = tuple(int(v) for v in frame.cell_of(np.asarray(goal_m)))
    cells = astar(occupied, (s[0], s[1]), (g[0], g[1]))
    if cells is None:
        raise ValueError(f"no path from {list(start_m)} to {list(goal_m)} on the occupancy grid")
    centres = frame.center_m(np.array(cells, dtype=np.int64))
    pts = np.vstack([np.asarray(start_m, float)[None], centres[1:-1], np.asarray(goal_m, float)[None]])
    return pts, float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


# --- random maps -----------------------------------------------------------------------------


@dataclass(frozen=True)
class MapLayout:
    """A generated map: its occupancy, starts and goals."""

    occupied: NDArray[np.bool_]
    """(H, W) True where occupied; row 0 northern-most."""
    frame: GridFrame
    starts_m: NDArray[np.float64]
    """(N, 2) start positions [north, east], metres (cell centres)."""
    headings_deg: NDArray[np.float64]
    """(N,) initial headings along the first A* move, degrees clockwise from north."""
    goals_m: NDArray[np.float64]
    """(N, 2) goal positions [north, east], metres (cell centres)."""
    reference_lengths_m: NDArray[np.float64]
    """(N,) A* reference path lengths, metres."""
    coverage: float
    """Fraction of occupied cells (the target coverage to one cell)."""
    target_coverage: float
    """The coverage asked for."""
    seed: int
    attempts: int
    """Layouts drawn until one fitted the coverage (the seed determines it)."""
    generator: str = ""
    """The call that made it, for the scenario file's header ('' : generate_map with coverage and seed)."""
    style: str = "blobs"
    """Obstacle style (:data:`flightsim.envs.p2d_worlds.STYLES`)."""
    goal_fields: NDArray[np.float64] | None = None
    """(N, H, W) shortest-path length from every cell to each goal's cell, cells, when the generator
    computed them (the environment reuses them instead of running Dijkstra again)."""


def _smooth_rank(rng: np.random.Generator, shape: tuple[int, int], sigma_cells: float) -> NDArray[np.float64]:
    """A smooth random field on the grid, as ranks in [0, 1] (every value distinct)."""
    noise = rng.standard_normal(shape)
    ky = np.fft.fftfreq(shape[0])[:, None]
    kx = np.fft.fftfreq(shape[1])[None, :]
    kernel = np.exp(-2.0 * (math.pi * sigma_cells) ** 2 * (kx**2 + ky**2))
    field = np.real(np.fft.ifft2(np.fft.fft2(noise) * kernel))
    order = np.argsort(field, axis=None, kind="stable")
    rank = np.empty(field.size)
    rank[order] = np.arange(field.size) / (field.size - 1)
    return rank.reshape(shape)


def _draw_cells(
    rng: np.random.Generator, rank: NDArray[np.float64], cols: range, count: int, min_sep_cells: float
) -> list[Cell]:
    """count cells in the given columns (one in from the top and bottom rows), at least min_sep_cells apart.

    Low-ranked cells (the field's valleys, which stay free) are likelier, so endpoints need short corridors.
    """
    h = rank.shape[0]
    band = [(r, c) for r in range(1, h - 1) for c in cols]
    weight = np.array([(1.05 - rank[c]) ** 2 for c in band])
    order = rng.choice(len(band), size=len(band), replace=False, p=weight / weight.sum())
    cells: list[Cell] = []
    for k in order:
        c = band[int(k)]
        if all(math.hypot(c[0] - o[0], c[1] - o[1]) >= min_sep_cells for o in cells):
            cells.append(c)
            if len(cells) == count:
                return cells
    raise RuntimeError("cannot place the starts/goals: band too small for the count and separation")


def _dilate(mask: NDArray[np.bool_], radius: int) -> NDArray[np.bool_]:
    out = mask.copy()
    h, w = mask.shape
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            out[max(0, dr) : h - max(0, -dr), max(0, dc) : w - max(0, -dc)] |= mask[
                max(0, -dr) : h - max(0, dr), max(0, -dc) : w - max(0, dc)
            ]
    return out


def generate_map(
    coverage: float,
    seed: int,
    *,
    size_cells: tuple[int, int] = (48, 48),
    cell_m: float = 1.0,
    n_uavs: int = 20,
    band_cells: int = 6,
    min_sep_cells: float = 3.0,
    corridor_cells: int = 3,
    sigma_cells: float = 2.5,
    rank_cost: float = 30.0,
    reuse_cost: float = 0.05,
    max_attempts: int = 50,
) -> MapLayout:
    """A random map with exactly round(coverage * H * W) obstacle cells where every start reaches its goal.

    coverage: target fraction of occupied cells, in [0, 1). seed: the only source of randomness.
    size_cells: (H, W). n_uavs starts are drawn in the western ``band_cells`` columns and goals in the
    eastern ones (one cell in from the border, at least ``min_sep_cells`` apart); UAV i flies from
    start i to goal i. corridor_cells: width of the free corridors (odd). sigma_cells: blob size.
    rank_cost / reuse_cost shape the corridor routing (see the module docstring). A layout whose
    corridors leave too few cells for the coverage is redrawn, at most max_attempts times.
    """
    if not 0.0 <= coverage < 1.0:
        raise ValueError(f"coverage must be in [0, 1), got {coverage}")
    h, w = size_cells
    n_obstacles = round(coverage * h * w)
    frame = GridFrame(north_max_m=h * cell_m, east_min_m=0.0, cell_m=cell_m, n_rows=h, n_cols=w)
    rng = np.random.default_rng(seed)
    radius = corridor_cells // 2
    for attempt in range(1, max_attempts + 1):
        rank = _smooth_rank(rng, (h, w), sigma_cells)
        starts = _draw_cells(rng, rank, range(1, 1 + band_cells), n_uavs, min_sep_cells)
        goals = _draw_cells(rng, rank, range(w - 1 - band_cells, w - 1), n_uavs, min_sep_cells)
        corridor = np.zeros((h, w), dtype=bool)
        free = np.zeros((h, w), dtype=bool)
        for s, g in zip(starts, goals, strict=True):
            # cost >= 1 everywhere; cells already in a corridor cost little so corridors merge into trunks
            cost = np.where(corridor, 1.0 + reuse_cost * rank_cost * rank, 1.0 + rank_cost * rank**2)
            cells = astar(free, s, g, diagonal=False, cell_cost=cost)
            assert cells is not None  # the grid is empty while routing
            for c in cells:
                corridor[c] = True
        reserved = _dilate(corridor, radius)
        if (~reserved).sum() < n_obstacles:
            continue  # corridors too wide for this coverage: draw another layout
        candidates = np.flatnonzero(~reserved.ravel())
        order = np.argsort(-rank.ravel()[candidates], kind="stable")
        occupied = np.zeros(h * w, dtype=bool)
        occupied[candidates[order[:n_obstacles]]] = True
        occ = occupied.reshape(h, w)
        starts_m = frame.center_m(np.array(starts, dtype=np.int64))
        goals_m = frame.center_m(np.array(goals, dtype=np.int64))
        headings, lengths = [], []
        for i in range(n_uavs):
            path, length = reference_path(occ, frame, starts_m[i], goals_m[i])
            step = path[1] - path[0] if len(path) > 1 else goals_m[i] - starts_m[i]
            headings.append(round(math.degrees(math.atan2(step[1], step[0])), 1))
            lengths.append(length)
        return MapLayout(
            occupied=occ,
            frame=frame,
            starts_m=starts_m,
            headings_deg=np.array(headings),
            goals_m=goals_m,
            reference_lengths_m=np.array(lengths),
            coverage=float(occ.mean()),
            target_coverage=coverage,
            seed=seed,
            attempts=attempt,
        )
    raise RuntimeError(f"no layout fitted coverage {coverage} in {max_attempts} attempts (seed {seed})")


# --- scenario files --------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperMap:
    """One of the paper's ten P2D base maps (Appendix C, Tables A5-A7)."""

    number: int
    """Map number, 1..10."""
    coverage: float
    """The paper's obstacle coverage, fraction."""
    seed: int
    """Generator seed of the shipped file."""


PAPER_MAPS: tuple[PaperMap, ...] = (
    PaperMap(1, 0.40, 101),
    PaperMap(2, 0.25, 102),
    PaperMap(3, 0.40, 103),
    PaperMap(4, 0.70, 104),
    PaperMap(5, 0.65, 105),
    PaperMap(6, 0.55, 106),
    PaperMap(7, 0.45, 107),
    PaperMap(8, 0.65, 108),
    PaperMap(9, 0.60, 109),
    PaperMap(10, 0.30, 110),
)
"""The shipped maps: map number, coverage and seed."""

SWARM_SIZES: tuple[int, ...] = (6, 10, 20)
"""Swarm sizes of the paper (Tables 4, A3, A4): one scenario file per map and size."""

AIRSPEED_M_S = 0.5
"""P2D UAV speed: 0.5 m/s at one decision per second, i.e. 0.5 m (half a cell) per step."""
EPISODE_LIMIT_S = 300.0
"""Episode time limit: 300 steps of 1 s."""
GOAL_RADIUS_M = 1.0
"""Goal acceptance radius, metres."""


def scenario_toml(layout: MapLayout, name: str, count: int, *, description: str = "") -> str:
    """The scenario file text of a layout flown by its first ``count`` UAVs."""
    if not 1 <= count <= len(layout.starts_m):
        raise ValueError(f"count must be in 1..{len(layout.starts_m)}, got {count}")
    f = layout.frame
    made_by = layout.generator or (
        f"flightsim.envs.p2d_maps.generate_map(coverage={layout.target_coverage}, seed={layout.seed})"
    )
    route = "UAVs fly from the west band to the east band."
    if layout.generator:
        route = "UAV i flies from start i to goal i."
    lines = [
        f"# P2D map generated by {made_by}: {layout.coverage:.2%} of the cells are occupied. Do not edit by hand.",
        f"# {f.n_rows} x {f.n_cols} cells of {f.cell_m:g} m; "
        + route,
        f'name = "{name}"',
        f'description = "{description}"',
        f"seed = {layout.seed}",
        "",
        "[origin]",
        "lat_deg = 47.397742",
        "lon_deg = 8.545594",
        "alt_m = 488.0",
        "",
        "[world]",
        "dimension = 2",
        f"north_m = [{f.north_max_m - f.n_rows * f.cell_m:.1f}, {f.north_max_m:.1f}]",
        f"east_m = [{f.east_min_m:.1f}, {f.east_min_m + f.n_cols * f.cell_m:.1f}]",
        "",
        "[world.grid]",
        f"cell_m = {f.cell_m:.1f}",
        "rows = [",
    ]
    for row in layout.occupied:
        lines.append('  "' + "".join("#" if v else "." for v in row) + '",')
    lines += [
        "]",
        "",
        "[fleet]",
        f"count = {count}",
        f"airspeed_m_s = {AIRSPEED_M_S}",
        "min_separation_m = 1.5",
        "",
    ]
    for i in range(count):
        n, e = layout.starts_m[i]
        lines += [
            f"[[fleet.starts]]  # UAV {i}, A* reference {layout.reference_lengths_m[i]:.2f} m",
            f"pos_ned_m = [{n:.1f}, {e:.1f}]",
            f"heading_deg = {layout.headings_deg[i]:.1f}",
            "",
        ]
    lines += ["[course]", f"checkpoint_timeout_s = {EPISODE_LIMIT_S:.1f}", ""]
    for i in range(count):
        n, e = layout.goals_m[i]
        lines += ["[[course.goals]]", f"pos_ned_m = [{n:.1f}, {e:.1f}]", f"radius_m = {GOAL_RADIUS_M}", ""]
    lines += [
        "[timing]",
        "physics_hz = 10.0",
        "control_hz = 1.0  # one P2D step per second",
        f"episode_limit_s = {EPISODE_LIMIT_S:.1f}",
    ]
    return "\n".join(lines) + "\n"


def write_scenario(path: str | Path, layout: MapLayout, name: str, count: int, *, description: str = "") -> Path:
    """Write :func:`scenario_toml` to path (folders created); returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(scenario_toml(layout, name, count, description=description), encoding="utf-8")
    return p


def paper_map_layout(number: int) -> MapLayout:
    """The layout of paper map ``number`` (1..10), from its recorded seed."""
    spec = PAPER_MAPS[number - 1]
    return generate_map(spec.coverage, spec.seed)


def write_paper_maps(out_dir: str | Path) -> list[Path]:
    """Write every shipped map file, ``mapNN_nK.toml`` for K in :data:`SWARM_SIZES`; returns the paths."""
    out: list[Path] = []
    for spec in PAPER_MAPS:
        layout = paper_map_layout(spec.number)
        for count in SWARM_SIZES:
            name = f"map{spec.number:02d}_n{count}"
            desc = (
                f"P2D base map {spec.number} ({spec.coverage:.0%} obstacle coverage), {count} UAVs, "
                f"west to east across {layout.frame.n_rows} x {layout.frame.n_cols} m"
            )
            out.append(write_scenario(Path(out_dir) / f"{name}.toml", layout, name, count, description=desc))
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m flightsim.envs.p2d_maps [OUT_DIR]``: regenerate the shipped maps (default scenarios/p2d)."""
    ap = argparse.ArgumentParser(description="Regenerate the P2D base maps from their recorded seeds.")
    ap.add_argument("out_dir", nargs="?", default="scenarios/p2d")
    args = ap.parse_args(argv)
    for p in write_paper_maps(args.out_dir):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
