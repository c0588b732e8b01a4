"""Procedural P2D worlds: solvable, deterministic, within their coverage range, never a test map;
the compiled grid kernels against the pure-Python ones; the procedural env (batched and PettingZoo)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightsim.envs import p2d_worlds as pw
from flightsim.envs.astar import astar, distance_field
from flightsim.envs.grid_kernels import (
    clearance,
    descend_path,
    distance_field_fast,
    distance_table_fast,
    geodesic_potential,
    route_next,
)
from flightsim.envs.p2d import P2DBatched, P2DParallelEnv, _distance_table
from flightsim.envs.p2d_maps import paper_map_layout
from flightsim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
HELDOUT = ROOT / "scenarios" / "p2d" / "heldout"
LIMIT = pw.HELDOUT_SEED_LIMIT


# --- the compiled kernels --------------------------------------------------------------------


def _clearance_numpy(occ_pad: np.ndarray, sel: Any, north_max_m: float, east_min_m: float, cell_m: float, pad: int,
                     pos_m: np.ndarray) -> np.ndarray:  # fmt: skip
    """The clearance in numpy, vectorised (what p2d._clearance_m computed before the compiled kernel)."""
    rows = (north_max_m - pos_m[..., 0]) / cell_m + pad
    cols = (pos_m[..., 1] - east_min_m) / cell_m + pad
    hp, wp = occ_pad.shape[1:]
    r0 = np.clip(np.floor(rows).astype(np.int64), 1, hp - 2)
    c0 = np.clip(np.floor(cols).astype(np.int64), 1, wp - 2)
    best = np.ones(rows.shape)
    for dr in (-1, 0, 1):
        r = r0 + dr
        dy = np.maximum(np.abs(rows - (r + 0.5)) - 0.5, 0.0)
        for dc in (-1, 0, 1):
            c = c0 + dc
            dx = np.maximum(np.abs(cols - (c + 0.5)) - 0.5, 0.0)
            d = np.sqrt(dx * dx + dy * dy)
            best = np.where(occ_pad[sel, r, c], np.minimum(best, d), best)
    return np.asarray(np.minimum(best, 1.0) * cell_m)


def test_clearance_kernel_equals_the_numpy_definition_and_known_distances() -> None:
    occ = np.pad(paper_map_layout(4).occupied, 2, constant_values=True)  # padded by 2 cells, 1 m cells
    occ2 = np.stack([occ, np.zeros_like(occ)])  # world 1: no obstacles at all
    rng = np.random.default_rng(7)
    pts = rng.uniform(-0.5, 48.5, (3000, 2))
    world = rng.integers(0, 2, 3000)
    got = clearance(occ2, world, pts, 48.0, 0.0, 1.0, 2)
    want = _clearance_numpy(occ2, world, 48.0, 0.0, 1.0, 2, pts)
    assert np.allclose(got, want, rtol=0, atol=1e-12)
    assert np.all(got[world == 1] == 1.0)  # nothing within a cell: capped at one cell
    # by hand on an open world with one obstacle cell (north 6..7, east 6..7) and its edge
    one = np.zeros((1, 13, 13), bool)
    one[0, 2 + 2, 2 + 6] = True  # frame north_max 9 m: north 6..7 is row 9 - 7 = 2, east 6..7 column 6; + pad 2
    pos = np.array([[5.5, 6.5], [6.5, 5.2], [5.0, 5.0], [8.0, 8.0]])
    d = clearance(one, np.zeros(4, np.int64), pos, 9.0, 0.0, 1.0, 2)
    assert d == pytest.approx([0.5, 0.8, 1.0, 1.0])  # below it, west of it, corner sqrt(2) > 1 capped, NE


def test_fast_kernels_equal_the_reference_ones() -> None:
    occ = paper_map_layout(3).occupied
    for goal in [(10, 45), (30, 44), (24, 2)]:
        if occ[goal]:
            continue
        ref = distance_field(occ, goal)
        fast = distance_field_fast(occ, goal)
        assert np.allclose(ref, fast, rtol=0, atol=1e-9, equal_nan=False) and (np.isinf(ref) == np.isinf(fast)).all()
        # stopped at a start: every cell at most that far from the goal is exact
        start = (20, 2)
        stopped = distance_field_fast(occ, goal, stop=start)
        near = ref <= ref[start]
        assert np.allclose(stopped[near], ref[near], atol=1e-9)
        path = descend_path(stopped, occ, start)
        assert tuple(path[0]) == start and tuple(path[-1]) == goal
        length = float(np.hypot(*np.diff(path, axis=0).T).sum())
        assert length == pytest.approx(ref[start]) and len(path) == len(astar(occ, start, goal) or [])
    padded = np.pad(occ, 10, constant_values=True)
    ref_t = _distance_table.__wrapped__(padded.tobytes(), padded.shape, 4)
    assert np.allclose(distance_table_fast(padded, 8, 4), ref_t, atol=1e-6)


def test_potential_and_route_kernels() -> None:
    occ = paper_map_layout(3).occupied
    h, w = occ.shape
    goal = (30, 44)
    field = distance_field_fast(occ, goal)
    geo = np.pad(field, 1, constant_values=np.inf)[None, None]  # (1 world, 1 UAV, H + 2, W + 2), 1 m cells
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1.0, 49.0, (200, 1, 2))
    got = geodesic_potential(geo, np.zeros(200, np.int64), pts, 48.0, 0.0, 1.0)[:, 0]
    # the definition, by hand: min over the 3 x 3 cells (clipped to the padded grid) of field + distance to centre
    for (pn, pe), g in zip(pts[:, 0], got, strict=True):
        r0, c0 = min(max(int(np.floor(48.0 - pn)), -1), h), min(max(int(np.floor(pe)), -1), w)
        want = min(
            geo[0, 0, r + 1, c + 1] + np.hypot(pn - (48.0 - (r + 0.5)), pe - (c + 0.5))
            for r in {min(max(r0 + d, -1), h) for d in (-1, 0, 1)}
            for c in {min(max(c0 + d, -1), w) for d in (-1, 0, 1)}
        )
        assert g == pytest.approx(want, abs=1e-12) or (np.isinf(g) and np.isinf(want))
    # one move at a time down the field: each a neighbour, the field strictly lower, ending at the goal
    one = route_next(occ, field, np.ones(occ.shape), 1)
    cur, seen = (20 + 1) * (w + 2) + 2 + 1, 0
    while True:
        nxt = int(one[cur])
        if nxt == cur:
            break
        (r, c), (rn, cn) = divmod(cur, w + 2), divmod(nxt, w + 2)
        assert max(abs(rn - r), abs(cn - c)) == 1 and field[rn - 1, cn - 1] < field[r - 1, c - 1]
        cur, seen = nxt, seen + 1
    assert divmod(cur, w + 2) == (goal[0] + 1, goal[1] + 1) and seen <= field[20, 2] + 1
    # k moves at once equal k single moves
    three = route_next(occ, field, np.ones(occ.shape), 3)
    assert np.array_equal(three, one[one[one]])
    blocked = np.flatnonzero(np.pad(occ, 1, constant_values=True).reshape(-1))  # padding and obstacle cells
    assert np.array_equal(one[blocked], blocked)


# --- worlds ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stream_worlds() -> list[Any]:
    s = pw.WorldStream(pw.default_world_params(), seed=3, copy=0)
    return [s.next_world() for _ in range(30)]


def test_every_start_reaches_its_goal_in_every_style() -> None:
    p = pw.default_world_params()
    for k, style in enumerate(pw.STYLES):
        for cov in (0.3, 0.7):
            w = pw.generate_world(LIMIT + 100 + k, style=style, coverage=cov, n_uavs=12)
            assert w.style == style and len(w.starts_m) == 12
            cells = w.frame.cell_of(np.concatenate([w.starts_m, w.goals_m]))
            assert not w.occupied[cells[:, 0], cells[:, 1]].any()
            s_cells, g_cells = cells[:12], cells[12:]
            for s, g in zip(s_cells, g_cells, strict=True):
                path = astar(w.occupied, (int(s[0]), int(s[1])), (int(g[0]), int(g[1])))
                assert path is not None
            # starts (and goals) keep their separation
            for c in (s_cells, g_cells):
                d = np.hypot(*(c[:, None] - c[None]).transpose(2, 0, 1))
                assert (d[~np.eye(12, dtype=bool)] >= p.min_sep_cells).all()


def test_same_seed_same_world_other_seed_other_world() -> None:
    a, b = pw.generate_world(LIMIT + 7), pw.generate_world(LIMIT + 7)
    assert np.array_equal(a.occupied, b.occupied) and np.array_equal(a.starts_m, b.starts_m)
    assert np.array_equal(a.goals_m, b.goals_m) and a.style == b.style
    c = pw.generate_world(LIMIT + 8)
    assert not np.array_equal(a.occupied, c.occupied)
    s1 = pw.WorldStream(pw.default_world_params(), 5, 2)
    s2 = pw.WorldStream(pw.default_world_params(), 5, 2)
    assert [s1.next_seed() for _ in range(5)] == [s2.next_seed() for _ in range(5)]


def test_coverage_swarm_sizes_and_styles_cover_their_ranges(stream_worlds: list[Any]) -> None:
    p = pw.default_world_params()
    cells = p.size_cells**2
    for w in stream_worlds:
        assert p.coverage_min <= w.target_coverage <= p.coverage_max
        # exact to a cell, or (when 20 UAVs' corridors leave too little room) every other cell filled
        assert w.coverage <= w.target_coverage + 0.5 / cells and w.coverage >= p.coverage_min - 0.5 / cells
        if w.attempts < p.max_attempts:
            assert w.coverage == pytest.approx(round(w.target_coverage * cells) / cells)
        assert len(w.starts_m) in p.swarm_sizes
    assert {w.style for w in stream_worlds} == set(pw.STYLES)
    assert min(w.coverage for w in stream_worlds) < 0.3 and max(w.coverage for w in stream_worlds) > 0.6


def test_training_never_draws_a_reserved_seed_or_a_test_map() -> None:
    s = pw.WorldStream(pw.default_world_params(), seed=0, copy=0)
    assert min(s.next_seed() for _ in range(2000)) >= LIMIT
    assert all(seed < LIMIT for seed in pw.HELDOUT_SEEDS)
    with pytest.raises(ValueError, match="reserved for test maps"):
        pw.generate_world(pw.HELDOUT_SEEDS[0], training=True)
    # the digests name the paper's maps and the held-out ones
    for k in (1, 4, 10):
        assert pw.test_map_name(paper_map_layout(k).occupied) == f"paper map {k}"
    assert pw.test_map_name(pw.generate_world(LIMIT + 1).occupied) is None
    assert len(pw.TEST_MAP_DIGESTS) == 20


def test_shipped_heldout_maps_are_the_generator_output(tmp_path: Path) -> None:
    written = pw.write_heldout_maps(tmp_path)
    assert len(written) == 2 * len(pw.HELDOUT_SEEDS)
    for path in written:
        assert path.read_text() == (HELDOUT / path.name).read_text(), path.name
    for k in range(1, len(pw.HELDOUT_SEEDS) + 1):
        scn = load_scenario(HELDOUT / f"held{k:02d}_n6.toml")
        assert scn.world.grid is not None
        assert pw.test_map_name(scn.world.grid.occupancy()) == f"held-out map {k}"


def test_world_params_are_checked() -> None:
    p = pw.default_world_params()
    with pytest.raises(ValueError, match="colour: unknown key"):
        pw.WorldParams.from_mapping({**p.__dict__, "colour": 1})
    with pytest.raises(ValueError, match=r"swarm_sizes\[0\]: expected an integer"):
        p.replace(swarm_sizes=[6.5])
    with pytest.raises(ValueError, match="swarm_sizes must be positive"):
        p.replace(swarm_sizes=[])
    with pytest.raises(ValueError, match="coverage_min <= coverage_max"):
        p.replace(coverage_min=0.8)


# --- the procedural environment --------------------------------------------------------------------


def test_procedural_batched_env_draws_a_world_per_episode_and_masks_absent_uavs() -> None:
    be = P2DBatched(worlds="procedural", num_envs=3, swarm_sizes=[3, 5], max_steps=15)
    assert be.num_agents == 5 and be.spec.act_dim == 2
    obs = be.reset(seed=1)
    present = be.present
    assert set(present.sum(axis=1).tolist()) <= {3, 5}
    assert (obs[~present] == 0.0).all()
    first = [m.seed for m in be._engine.maps]
    assert min(first) >= LIMIT and len(set(first)) == 3  # every copy its own world
    rng = np.random.default_rng(0)
    seen_reset = False
    for _ in range(40):
        before = be.present
        st = be.step(rng.uniform(-1, 1, (3, 5, 2)).astype(np.float32))
        assert not st.active[~before].any() and (st.rewards[~before] == 0.0).all()
        if st.info["reset"].any():
            seen_reset = True
            b = int(np.flatnonzero(st.info["reset"])[0])
            assert (st.info["outcome"][b][~before[b]] == 0).all()  # never flew
            assert (st.info["outcome"][b][before[b]] > 0).all()
    assert seen_reset
    assert [m.seed for m in be._engine.maps] != first  # new worlds after the resets
    again = P2DBatched(worlds="procedural", num_envs=3, swarm_sizes=[3, 5], max_steps=15)
    again.reset(seed=1)
    assert [m.seed for m in again._engine.maps] == first  # deterministic for a seed


def test_procedural_parallel_env_replays_batched_copy_zero() -> None:
    opts: dict[str, Any] = {"worlds": "procedural", "swarm_sizes": [4], "max_steps": 12}
    env = P2DParallelEnv(**opts)
    be = P2DBatched(num_envs=2, **opts)
    obs, _ = env.reset(seed=9)
    bobs = be.reset(seed=9)
    assert env.agents == [f"uav_{i}" for i in range(4)]
    assert np.array_equal(np.stack([obs[a] for a in env.agents]), bobs[0])
    rng = np.random.default_rng(2)
    for _ in range(12):
        a = rng.uniform(-1, 1, (2, 4, 2)).astype(np.float32)
        live = list(env.agents)
        o, r, *_ = env.step({x: a[0, env.possible_agents.index(x)] for x in live})
        st = be.step(a)
        final = st.info["final_obs"][0] if st.info["reset"][0] else st.obs[0]
        for x in live:
            i = env.possible_agents.index(x)
            assert np.array_equal(o[x], final[i]) and r[x] == st.rewards[0, i]
        if not env.agents:
            break
    assert len(env.trajectories()) == 4


def test_procedural_options_are_checked() -> None:
    with pytest.raises(ValueError, match="pass no scenario"):
        P2DBatched(ROOT / "scenarios" / "p2d" / "map01_n6.toml", worlds="procedural")
    with pytest.raises(ValueError, match="set swarm_sizes instead of count"):
        P2DBatched(worlds="procedural", count=3)
    with pytest.raises(ValueError, match="need worlds='procedural'"):
        P2DBatched(swarm_sizes=[6])
    with pytest.raises(ValueError, match="worlds must be one of"):
        P2DBatched(worlds="random")
