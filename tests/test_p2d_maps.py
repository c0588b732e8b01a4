"""P2D maps: A* on hand-made grids, the map generator, and the ten shipped base maps."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from flightsim.envs.astar import astar, distance_field, inflate, octile, path_length_cells
from flightsim.envs.p2d_maps import (
    PAPER_MAPS,
    SWARM_SIZES,
    GridFrame,
    generate_map,
    reference_path,
    scenario_toml,
    write_paper_maps,
)
from flightsim.scenario import coverage, goals, load_scenario, parse_scenario, start_poses

ROOT = Path(__file__).resolve().parents[1]
P2D = ROOT / "scenarios" / "p2d"
SHIPPED = sorted(P2D.glob("map*_n*.toml"))


def grid(*rows: str) -> np.ndarray:
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


# --- A* against hand-computed paths ----------------------------------------------------------


def test_astar_straight_line() -> None:
    path = astar(grid("....."), (0, 0), (0, 4))
    assert path == [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)]
    assert path_length_cells(path) == 4.0


def test_astar_diagonal_is_sqrt2() -> None:
    path = astar(grid("..", ".."), (0, 0), (1, 1))
    assert path == [(0, 0), (1, 1)]
    assert path_length_cells(path) == pytest.approx(math.sqrt(2.0))


def test_astar_octile_on_empty_grid() -> None:
    path = astar(grid(".....", ".....", "....."), (0, 0), (2, 4))
    assert path is not None
    # 2 diagonal moves and 2 straight ones
    assert path_length_cells(path) == pytest.approx(2.0 + 2.0 * math.sqrt(2.0))
    assert octile((0, 0), (2, 4)) == pytest.approx(2.0 + 2.0 * math.sqrt(2.0))


def test_astar_detour_around_a_wall_without_corner_cutting() -> None:
    occ = grid(".....", ".###.", ".....")
    path = astar(occ, (1, 0), (1, 4))
    assert path is not None
    # up, 4 along the top row, down: diagonals past the wall's ends would cut its corners
    assert path_length_cells(path) == pytest.approx(6.0)
    assert path[0] == (1, 0) and path[-1] == (1, 4)
    assert all(not occ[c] for c in path)


def test_astar_no_squeezing_between_touching_corners() -> None:
    assert astar(grid(".#", "#."), (0, 0), (1, 1)) is None
    one_side = astar(grid("..", "#."), (0, 0), (1, 1))  # one blocked side is enough to forbid the diagonal
    assert one_side == [(0, 0), (0, 1), (1, 1)] and path_length_cells(one_side) == 2.0
    assert astar(grid("..#", "###", "..."), (0, 0), (2, 2)) is None  # walled off


def test_astar_four_connected() -> None:
    path = astar(grid("..", ".."), (0, 0), (1, 1), diagonal=False)
    assert path is not None and path_length_cells(path) == 2.0


def test_distance_field_matches_astar() -> None:
    rng = np.random.default_rng(3)
    occ = rng.random((15, 15)) < 0.3
    occ[0, 0] = occ[14, 14] = False
    field = distance_field(occ, (14, 14))
    for start in [(0, 0), (3, 7), (10, 2), (7, 7)]:
        if occ[start]:
            continue
        path = astar(occ, start, (14, 14))
        if path is None:
            assert math.isinf(field[start])
        else:
            assert field[start] == pytest.approx(path_length_cells(path))


def test_inflate() -> None:
    occ = grid(".....", ".....", "..#..", ".....", ".....")
    assert inflate(occ, 1).sum() == 5  # the cell and its 4 edge neighbours
    assert inflate(occ, 0).sum() == 1


def test_reference_path_world_coordinates() -> None:
    occ = grid(".....", ".###.", ".....")
    frame = GridFrame(north_max_m=3.0, east_min_m=0.0, cell_m=1.0, n_rows=3, n_cols=5)
    pts, length = reference_path(occ, frame, np.array([1.5, 0.5]), np.array([1.5, 4.5]))
    assert pts[0].tolist() == [1.5, 0.5] and pts[-1].tolist() == [1.5, 4.5]
    assert pts[1].tolist() == [2.5, 0.5]  # row 0 is the northern row
    assert length == pytest.approx(6.0)
    with pytest.raises(ValueError, match="no path"):
        reference_path(grid(".#."), GridFrame(1.0, 0.0, 1.0, 1, 3), np.array([0.5, 0.5]), np.array([0.5, 2.5]))


# --- the generator ---------------------------------------------------------------------------


@pytest.mark.parametrize("cov", [0.0, 0.33, 0.6])
def test_generate_map_exact_coverage_and_solvable(cov: float) -> None:
    lay = generate_map(cov, seed=5, size_cells=(24, 24), n_uavs=4, band_cells=4)
    assert lay.occupied.sum() == round(cov * 24 * 24)
    for s, g, ref in zip(lay.starts_m, lay.goals_m, lay.reference_lengths_m, strict=True):
        _, length = reference_path(lay.occupied, lay.frame, s, g)
        assert length == pytest.approx(ref)
    again = generate_map(cov, seed=5, size_cells=(24, 24), n_uavs=4, band_cells=4)
    assert np.array_equal(again.occupied, lay.occupied) and np.array_equal(again.starts_m, lay.starts_m)
    other = generate_map(cov, seed=6, size_cells=(24, 24), n_uavs=4, band_cells=4)
    assert not np.array_equal(other.starts_m, lay.starts_m)


def test_generated_scenario_validates(tmp_path: Path) -> None:
    lay = generate_map(0.5, seed=9, size_cells=(20, 30), n_uavs=3, band_cells=4)
    scn = parse_scenario(tomllib.loads(scenario_toml(lay, "t", 2)))
    assert scn.dim == 2 and scn.fleet.count == 2
    assert coverage(scn) == pytest.approx(lay.coverage)
    assert [p.pos_ned_m for p in start_poses(scn)] == lay.starts_m[:2].tolist()
    with pytest.raises(ValueError):
        scenario_toml(lay, "t", 4)


# --- the shipped maps ------------------------------------------------------------------------


def test_every_map_and_swarm_size_is_shipped() -> None:
    names = {p.stem for p in SHIPPED}
    assert names == {f"map{m.number:02d}_n{n}" for m in PAPER_MAPS for n in SWARM_SIZES}
    assert [m.coverage for m in PAPER_MAPS] == [0.40, 0.25, 0.40, 0.70, 0.65, 0.55, 0.45, 0.65, 0.60, 0.30]


@pytest.mark.parametrize("spec", PAPER_MAPS, ids=[f"map{m.number:02d}" for m in PAPER_MAPS])
def test_shipped_map_coverage_sizes_and_solvability(spec: object) -> None:
    number, cov = spec.number, spec.coverage  # type: ignore[attr-defined]
    scns = {n: load_scenario(P2D / f"map{number:02d}_n{n}.toml") for n in SWARM_SIZES}
    big = scns[max(SWARM_SIZES)]
    assert big.world.grid is not None
    occ = big.world.grid.occupancy()
    assert abs(float(occ.mean()) - cov) <= 0.01
    assert coverage(big) == pytest.approx(float(occ.mean()))
    for n, scn in scns.items():
        assert scn.fleet.count == n
        assert scn.world.grid == big.world.grid  # one map, three swarm sizes: the first n UAVs of the 20
        assert start_poses(scn) == start_poses(big)[:n]
        assert goals(scn) == goals(big)[:n]
    frame = GridFrame.of(big)
    for s, g in zip(start_poses(big), goals(big), strict=True):
        _, length = reference_path(occ, frame, np.array(s.pos_ned_m), np.array(g.pos_ned_m))
        assert length >= math.dist(s.pos_ned_m, g.pos_ned_m) - 1e-9


def test_shipped_maps_regenerate_identically(tmp_path: Path) -> None:
    written = write_paper_maps(tmp_path)
    assert len(written) == len(SHIPPED)
    for p in written:
        assert p.read_bytes() == (P2D / p.name).read_bytes(), f"{p.name} differs from the shipped file"
