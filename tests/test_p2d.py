"""P2D environment: observation and reward on hand-built maps, the PettingZoo / Gymnasium APIs,
seeding, batched-vs-parallel equivalence, trajectories for the metrics, and reward sanity."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import warnings
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from flightsim.envs import make, make_batched
from flightsim.envs import p2d as p2d_mod
from flightsim.envs.p2d import (
    CRASHED,
    DONE,
    TIMEOUT,
    P2DBatched,
    P2DParallelEnv,
    P2DParams,
    default_params,
    discrete_to_turn,
    rollout,
)
from flightsim.envs.single_agent import SingleAgentEnv
from flightsim.metrics import run_metrics
from flightsim.scenario import Scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "scenarios" / "p2d"
# no start jitter; no neighbour slots, so the route stays the observation's last three values
# (test_neighbour_observation checks the preset's neighbour slots); UAVs in the grid at their distance
QUIET: dict[str, Any] = {
    "start_jitter_m": 0.0, "heading_jitter_deg": 0.0, "obs_neighbours": 0, "grid_uav_inflate": False
}
ONLY_TERMINAL: dict[str, Any] = {
    **QUIET, "reward_progress_per_m": 0.0, "reward_clearance": 0.0, "reward_turn": 0.0, "reward_uav_separation": 0.0
}


def tiny(
    rows: list[str],
    starts: list[tuple[float, float, float]],
    goals: list[tuple[float, float]],
    control_hz: float = 1.0,
    airspeed_m_s: float = 0.5,
) -> Scenario:
    """A hand-built map: cells of 1 m, north 0..len(rows), 0.5 m/s, one step per second (by default)."""
    return parse_scenario(
        {
            "name": "tiny",
            "origin": {"lat_deg": 0.0, "lon_deg": 0.0},
            "world": {
                "dimension": 2,
                "north_m": [0.0, float(len(rows))],
                "east_m": [0.0, float(len(rows[0]))],
                "grid": {"cell_m": 1.0, "rows": rows},
            },
            "fleet": {
                "count": len(starts),
                "airspeed_m_s": airspeed_m_s,
                "min_separation_m": 1.0,
                "starts": [{"pos_ned_m": [n, e], "heading_deg": h} for n, e, h in starts],
            },
            "course": {"goals": [{"pos_ned_m": [n, e], "radius_m": 1.0} for n, e in goals]},
            "timing": {"physics_hz": 10.0, "control_hz": control_hz, "episode_limit_s": 100.0},
        }
    )


OPEN9 = ["." * 9] * 9


def act(env: P2DParallelEnv, turn: float = 0.0, dv: float = 0.0) -> dict[str, np.ndarray]:
    """Every live UAV: heading change ``turn`` (and speed change ``dv`` with the speed action)."""
    return {a: np.array([turn, dv][: env.spec.act_dim], dtype=np.float32) for a in env.agents}


# --- parameters ------------------------------------------------------------------------------


def test_preset_loads_and_every_field_is_documented() -> None:
    p = default_params()
    assert p.max_turn_deg > 0 and p.reward_collision < 0 < p.reward_target and p.reward_step < 0
    # every field has an attribute docstring (a string right after it in the class body)
    tree = ast.parse(inspect.getsource(P2DParams))
    body = tree.body[0].body  # type: ignore[attr-defined]
    documented = {
        stmt.target.id
        for stmt, nxt in zip(body[:-1], body[1:], strict=True)
        if isinstance(stmt, ast.AnnAssign)
        and isinstance(stmt.target, ast.Name)
        and isinstance(nxt, ast.Expr)
        and isinstance(nxt.value, ast.Constant)
    }
    assert documented == {f.name for f in dataclasses.fields(P2DParams)}


def test_params_reject_unknown_missing_and_mistyped() -> None:
    d = dataclasses.asdict(default_params())
    with pytest.raises(ValueError, match="unknown"):
        P2DParams.from_mapping({**d, "max_trun_deg": 3.0})
    with pytest.raises(ValueError, match="missing"):
        P2DParams.from_mapping({k: v for k, v in d.items() if k != "reward_step"})
    with pytest.raises(ValueError, match="obs_grid_size"):
        P2DParams.from_mapping({**d, "obs_grid_size": 2.5})
    with pytest.raises(ValueError, match="odd"):
        default_params().replace(obs_grid_size=4)
    with pytest.raises(ValueError, match="no_such_option"):
        make("p2d", scenario=tiny(OPEN9, [(4.5, 4.5, 0.0)], [(8.5, 8.5)]), no_such_option=1)


# --- observation -----------------------------------------------------------------------------


def test_observation_on_a_hand_built_map() -> None:
    rows = list(OPEN9)
    rows[2] = "......#.."  # one obstacle cell: north 6..7, east 6..7
    scn = tiny(rows, [(4.5, 4.5, 0.0), (4.5, 2.5, 90.0)], [(8.5, 8.5), (0.5, 8.5)])
    env = P2DParallelEnv(scn, obs_body_frame=False, **QUIET)  # the paper's frame: north up
    obs, _ = env.reset(seed=0)
    g = env.params.obs_grid_size
    rng_m = env.params.obs_range_m
    assert env.spec.obs_dim == g * g + 4 + 3 == obs["uav_0"].shape[0] and len(env.spec.obs_names) == env.spec.obs_dim
    assert env.spec.obs_names[-3:] == p2d_mod.ROUTE_NAMES and body_names_absent(env)
    o = obs["uav_0"]
    grid = o[: g * g].reshape(g, g)
    c = g // 2
    # the UAV's own cell: 2 m to UAV 1, sqrt(1.5^2 + 1.5^2) = 2.12 m to the obstacle cell's corner
    assert grid[c, c] == pytest.approx(2.0 / rng_m, abs=1e-6)
    assert grid[c, c - 2] == 0.0  # that cell's centre is UAV 1's position
    assert grid[c - 2, c + 2] == 0.0  # centre (6.5, 6.5) lies in the obstacle cell
    # (5.5, 5.5): 0.5 m from the obstacle's corner in both axes -> 0.707 m (the table is good to 0.09 m)
    assert grid[c - 1, c + 1] * rng_m == pytest.approx(math.hypot(0.5, 0.5), abs=0.09)
    # (4.5, 7.5): the obstacle is 1.5 m north of it (north edge 6, east 7 -> dy 1.5, dx 0); world edge 1.5 m east
    assert grid[c, c + 3] * rng_m == pytest.approx(1.5, abs=0.09)
    # (4.5, 8.5): 0.5 m from the world's eastern edge, which counts as an obstacle
    assert grid[c, c + 4] * rng_m == pytest.approx(0.5, abs=0.09)
    assert o[g * g : g * g + 2] == pytest.approx([4.0 / 9.0, 4.0 / 9.0])  # goal - position over the extents
    assert o[g * g + 2 : g * g + 4] == pytest.approx([1.0, 0.0])  # heading north
    # UAV 1 sees UAV 0 2 m east of it; its velocity points east
    o1 = obs["uav_1"]
    assert o1[: g * g].reshape(g, g)[c, c + 2] == 0.0
    assert o1[g * g + 2 : g * g + 4] == pytest.approx([0.0, 1.0], abs=1e-7)
    assert env.observation_space("uav_0").contains(o) and env.observation_space("uav_1").contains(o1)
    # inflated UAVs (the preset's default): UAV 1 reads 2 - (1.0 - 0.3) = 1.3 m from UAV 0's cell
    inflated = P2DParallelEnv(scn, obs_body_frame=False, **{**QUIET, "grid_uav_inflate": True})
    i_obs, _ = inflated.reset(seed=0)
    assert i_obs["uav_0"][: g * g].reshape(g, g)[c, c] == pytest.approx(1.3 / rng_m, abs=1e-6)
    assert i_obs["uav_0"][: g * g].reshape(g, g)[c, c - 2] == 0.0
    assert i_obs["uav_0"][g * g :] == pytest.approx(o[g * g :])  # the rest unchanged
    assert inflated.spec.obs_names[0] == "igrid_r0_c0" and p2d_mod.env_options_for(inflated.spec)["grid_uav_inflate"]
    # in the UAV's own frame (the preset's default) UAV 1, heading east, has UAV 0 2 m dead ahead, its
    # goal (0.5, 8.5) 6 m ahead and 4 m to the right (over the larger extent, 9 m), speed [1, 0]
    body = P2DParallelEnv(scn, **QUIET)
    assert body.spec.obs_names[g * g : g * g + 4] == p2d_mod.BODY_NAMES
    b_obs, _ = body.reset(seed=0)
    b1 = b_obs["uav_1"]
    assert b1[: g * g].reshape(g, g)[c - 2, c] == pytest.approx(0.0, abs=1e-9)
    assert b1[: g * g].reshape(g, g)[c, c - 2] > 0.0  # nothing 2 m to its left (north of it: the world frame's cell)
    assert b1[g * g : g * g + 4] == pytest.approx([6.0 / 9.0, 4.0 / 9.0, 1.0, 0.0], abs=1e-6)
    # UAV 0 heads north: its own frame is the world frame
    assert np.array_equal(b_obs["uav_0"][: g * g + 2], o[: g * g + 2])


def test_neighbour_observation() -> None:
    # UAV 0 at (4.5, 4.5) heading north, UAV 1 at (4.5, 2.5) heading east, UAV 2 at (0.5, 0.5) beyond
    # UAV 0's range; all at 0.5 m/s
    scn = tiny(OPEN9, [(4.5, 4.5, 0.0), (4.5, 2.5, 90.0), (0.5, 0.5, 0.0)], [(8.5, 8.5), (0.5, 8.5), (8.5, 0.5)])
    over = {**QUIET, "obs_neighbours": 2, "neighbour_range_m": 5.0}
    env = P2DParallelEnv(scn, **over)
    k = 2 * p2d_mod.NEIGHBOUR_WIDTH
    assert env.spec.obs_names[-k:] == p2d_mod.neighbour_names(2, True)
    assert env.spec.obs_dim == env.params.obs_grid_size ** 2 + 4 + 3 + k
    obs, _ = env.reset(seed=0)
    n1 = obs["uav_1"][-k:].reshape(2, -1)
    # UAV 1 (heading east) has UAV 0 2 m dead ahead; UAV 0 flies north (to its left) while it flies
    # east: relative velocity (0.5, -0.5) north/east m/s = [-0.5, -0.5] forward/right m/s, over 2 x 0.5;
    # UAV 2 (also flying north) is sqrt(16 + 4) = 4.47 m away, 4 m south and 2 m west: behind and to the
    # right of a UAV heading east, [-2, 4] m forward/right
    assert n1[0] == pytest.approx([2.0 / 5.0, 0.0, -0.5, -0.5, 1.0], abs=1e-6)
    assert n1[1] == pytest.approx([-2.0 / 5.0, 4.0 / 5.0, -0.5, -0.5, 1.0], abs=1e-6)
    # UAV 0 (heading north, its frame is the world's) sees UAV 1 2 m to its left; UAV 2 at 5.66 m is
    # out of range: an empty slot
    n0 = obs["uav_0"][-k:].reshape(2, -1)
    assert n0[0] == pytest.approx([0.0, -2.0 / 5.0, -0.5, 0.5, 1.0], abs=1e-6)
    assert np.all(n0[1] == 0.0)
    assert env.observation_space("uav_0").contains(obs["uav_0"])
    # the world frame: [north, east]
    world = P2DParallelEnv(scn, **over, obs_body_frame=False)
    w_obs, _ = world.reset(seed=0)
    assert world.spec.obs_names[-k:] == p2d_mod.neighbour_names(2, False)
    assert w_obs["uav_1"][-k:][:5] == pytest.approx([0.0, 2.0 / 5.0, 0.5, -0.5, 1.0], abs=1e-6)
    assert p2d_mod.env_options_for(env.spec)["obs_neighbours"] == 2
    assert p2d_mod.env_options_for(P2DParallelEnv(scn, **QUIET).spec)["obs_neighbours"] == 0
    # a UAV that ended leaves the others' slots
    obs, *_ = env.step({"uav_0": np.zeros(2, np.float32), "uav_1": np.zeros(2, np.float32),
                        "uav_2": np.zeros(2, np.float32)})  # fmt: skip
    assert obs["uav_1"][-k:][4] == 1.0


# a wall across the map (north 4..5 m) with a 3-cell gap at its eastern end (east 6..9 m)
WALL9 = ["." * 9] * 4 + ["######..."] + ["." * 9] * 4


def test_route_observation_leads_round_a_wall() -> None:
    # goal straight north of the UAV, behind the wall: the target vector says north, the route east
    scn = tiny(WALL9, [(2.5, 1.5, 0.0)], [(7.5, 1.5)])
    env = P2DParallelEnv(scn, **QUIET)
    obs, _ = env.reset(seed=0)
    o = obs["uav_0"]
    g2 = env.params.obs_grid_size ** 2
    assert o[g2 : g2 + 2] == pytest.approx([5.0 / 9.0, 0.0])  # target: due north
    route_n, route_e, route_dist = o[-3:]
    assert math.hypot(route_n, route_e) == pytest.approx(1.0, abs=1e-6)
    assert route_e > 0.9 and abs(route_n) < 0.45  # along the wall towards the gap
    # route_dist: the geodesic distance over north + east extent (18 m); the path runs east to the
    # gap and back west: more than the 5 m straight line, less than 2 * 6 m east + 5 m north
    geo = env._engine.potential_m(env._engine.pos)[0, 0]
    assert route_dist == pytest.approx(geo / 18.0, rel=1e-6) and 5.0 / 18.0 < route_dist < 17.0 / 18.0
    # a UAV that only steers along the route vector, at full speed, gets through the gap to its goal
    outcome = None
    for _ in range(80):
        err = math.atan2(obs["uav_0"][-2], obs["uav_0"][-3])  # route [forward, right]: the bearing off the nose
        a = max(-1.0, min(1.0, err / math.radians(env.params.max_turn_deg)))
        obs, _, term, trunc, info = env.step({"uav_0": np.array([a, 0.0], np.float32)})
        if term["uav_0"] or trunc["uav_0"]:
            outcome = env.outcome_names[info["uav_0"]["outcome"]]
            break
    assert outcome == "done"


def test_route_observation_at_the_goal_and_off_by_option() -> None:
    # one cell from the goal: the look-ahead reaches the goal's cell, so the vector aims at the goal itself
    env = P2DParallelEnv(tiny(OPEN9, [(4.5, 3.2, 0.0)], [(4.5, 5.0)]), **QUIET)
    obs, _ = env.reset(seed=0)
    assert obs["uav_0"][-3:-1] == pytest.approx([0.0, 1.0], abs=1e-6)
    # the geodesic potential runs through cell centres: 0.3 m to (4.5, 3.5), 2 cells, 0.5 m on to the goal
    assert obs["uav_0"][-1] == pytest.approx(2.8 / 18.0, abs=1e-6)
    plain = P2DParallelEnv(tiny(OPEN9, [(4.5, 3.2, 0.0)], [(4.5, 5.0)]), obs_route=False, **QUIET)
    assert plain.spec.obs_dim == plain.params.obs_grid_size ** 2 + 4 and "route_north" not in plain.spec.obs_names
    o, _ = plain.reset(seed=0)
    assert np.array_equal(o["uav_0"], obs["uav_0"][:-3])  # the paper's observation, unchanged
    assert p2d_mod.env_options_for(plain.spec)["obs_route"] is False
    opts = p2d_mod.env_options_for(env.spec)
    assert opts["obs_route"] is True and opts["obs_body_frame"] is True


def body_names_absent(env: P2DParallelEnv) -> bool:
    return not set(p2d_mod.BODY_NAMES) & set(env.spec.obs_names)


def test_field_of_view_masks_cells_behind() -> None:
    scn = tiny(OPEN9, [(4.5, 4.5, 0.0)], [(8.5, 8.5)])
    full, _ = P2DParallelEnv(scn, **QUIET).reset(seed=0)
    env = P2DParallelEnv(scn, fov_deg=180.0, **QUIET)
    obs, _ = env.reset(seed=0)
    g = env.params.obs_grid_size
    grid = obs["uav_0"][: g * g].reshape(g, g)
    seen = full["uav_0"][: g * g].reshape(g, g)
    assert (seen[-1] < 1.0).all()  # the southern row (north 0.5 m) is near the world's edge...
    assert (grid[g // 2 + 1 :] == 1.0).all()  # ...but lies behind a UAV heading north
    assert np.array_equal(grid[: g // 2], seen[: g // 2])  # the northern half is in view


# --- reward components -----------------------------------------------------------------------


def test_reward_step_and_progress_in_the_open() -> None:
    scn = tiny(OPEN9, [(1.5, 4.5, 0.0)], [(7.5, 4.5)])
    env = P2DParallelEnv(scn, reward_progress_per_m=0.1, progress_geodesic=False, **QUIET)
    env.reset(seed=0)
    p = env.params
    _, rew, term, trunc, _ = env.step(act(env, 0.0))
    # 0.5 m closer along a straight line; clearance stays capped (> 1 m); no turn
    assert rew["uav_0"] == pytest.approx(p.reward_step + 0.1 * 0.5)
    assert not term["uav_0"] and not trunc["uav_0"]
    _, rew, _, _, _ = env.step(act(env, 1.0))  # a full turn costs reward_turn, and the UAV is no closer
    heading = math.radians(p.max_turn_deg)
    closer = 5.5 - math.hypot(5.5 - 0.5 * math.cos(heading), 0.5 * math.sin(heading))
    assert rew["uav_0"] == pytest.approx(p.reward_step - p.reward_turn + 0.1 * closer)


def test_reward_geodesic_progress_matches_the_reference_path() -> None:
    # a wall across the middle: the straight line does not count, the way around does
    rows = [".........", ".........", ".........", ".........", "#######..", ".........", "........."]
    scn = tiny(rows, [(1.5, 1.5, 0.0)], [(5.5, 1.5)])
    env = P2DParallelEnv(scn, **QUIET)
    env.reset(seed=0)
    phi0 = float(env.map.potential_m(env.positions_m[None])[0, 0])
    assert phi0 == pytest.approx(env.reference_path(0)[1], abs=0.2)
    assert phi0 > 6.0  # around the wall's gap in the east, not the 4 m straight through


def test_reward_clearance_potential() -> None:
    rows = list(OPEN9)
    rows[4] = "......#.."  # north 4..5, east 6..7
    scn = tiny(rows, [(4.5, 4.5, 90.0)], [(0.5, 0.5)])
    env = P2DParallelEnv(scn, **{**ONLY_TERMINAL, "reward_clearance": 1.0})
    env.reset(seed=0)
    _, rew, _, _, _ = env.step(act(env))  # east 4.5 -> 5.0: clearance 1.5 -> 1.0, both capped at 1
    assert rew["uav_0"] == pytest.approx(env.params.reward_step)
    _, rew, _, _, _ = env.step(act(env))  # 5.0 -> 5.5: clearance 0.5, normalised 0.5
    assert rew["uav_0"] == pytest.approx(env.params.reward_step - 0.5)


def test_reward_uav_separation_potential() -> None:
    # two UAVs head-on along north 4.5, 5 m apart, closing 1 m per step; safe distance 1 m, cap 1.5 m
    scn = tiny(OPEN9, [(4.5, 2.0, 90.0), (4.5, 7.0, 270.0)], [(0.5, 0.5), (8.5, 8.5)])
    env = P2DParallelEnv(scn, **{**ONLY_TERMINAL, "reward_uav_separation": 3.0, "separation_cap_m": 1.5})
    env.reset(seed=0)
    step = env.params.reward_step
    for _ in range(2):  # 4 m, then 3 m apart: separation (gap - 1) / 1.5 stays capped at 1: nothing
        _, rew, _, _, _ = env.step(act(env))
        assert rew["uav_0"] == pytest.approx(step) and rew["uav_1"] == pytest.approx(step)
    _, rew, term, _, _ = env.step(act(env))  # 2 m apart: separation 2/3 -> 3 x (2/3 - 1) = -1 each
    assert rew["uav_0"] == pytest.approx(step - 1.0) and rew["uav_1"] == pytest.approx(step - 1.0)
    assert not term["uav_0"]
    # flying apart from 1.5 m to 2.5 m: separation 1/3 -> 1, +2 each (potential-based: the way back pays)
    scn = tiny(OPEN9, [(4.5, 3.75, 270.0), (4.5, 5.25, 90.0)], [(0.5, 0.5), (8.5, 8.5)])
    env = P2DParallelEnv(scn, **{**ONLY_TERMINAL, "reward_uav_separation": 3.0, "separation_cap_m": 1.5})
    env.reset(seed=0)
    _, rew, _, _, _ = env.step(act(env))
    assert rew["uav_0"] == pytest.approx(step + 2.0) and rew["uav_1"] == pytest.approx(step + 2.0)


def test_reward_reach_target() -> None:
    scn = tiny(OPEN9, [(4.5, 2.5, 90.0)], [(4.5, 4.2)])
    env = P2DParallelEnv(scn, **ONLY_TERMINAL)
    env.reset(seed=0)
    p = env.params
    _, rew, term, _, info = env.step(act(env))  # 1.2 m left > radius 1
    assert rew["uav_0"] == pytest.approx(p.reward_step) and not term["uav_0"]
    _, rew, term, trunc, info = env.step(act(env))  # 0.7 m left
    assert rew["uav_0"] == pytest.approx(p.reward_step + p.reward_target)
    assert term["uav_0"] and not trunc["uav_0"] and env.outcome_names[info["uav_0"]["outcome"]] == "done"
    assert env.agents == []
    assert env.trajectories()[0].outcome == "done"


def test_reward_collision_with_an_obstacle() -> None:
    rows = list(OPEN9)
    rows[4] = ".....#..."  # north 4..5, east 5..6
    scn = tiny(rows, [(4.5, 4.5, 90.0)], [(0.5, 8.5)])
    env = P2DParallelEnv(scn, **ONLY_TERMINAL)
    env.reset(seed=0)
    _, rew, term, _, info = env.step(act(env))  # ends on the obstacle's face
    assert rew["uav_0"] == pytest.approx(env.params.reward_step + env.params.reward_collision)
    assert term["uav_0"] and env.outcome_names[info["uav_0"]["outcome"]] == "crashed" and env.agents == []


def test_collision_with_the_world_edge_and_between_uavs() -> None:
    env = P2DParallelEnv(tiny(OPEN9, [(8.6, 4.5, 0.0)], [(0.5, 0.5)]), **ONLY_TERMINAL)
    env.reset(seed=0)
    _, _, term, _, info = env.step(act(env))
    assert term["uav_0"] and env.outcome_names[info["uav_0"]["outcome"]] == "crashed"
    assert [t.hit for t in env.trajectories()] == ["obstacle"]  # the map's edge
    # head-on, 4.2 m apart, closing 1 m per step: the safe distance (1 m) is broken in step 4
    scn = tiny(OPEN9, [(4.5, 2.4, 90.0), (4.5, 6.6, -90.0)], [(0.5, 8.5), (0.5, 0.5)])
    env = P2DParallelEnv(scn, **ONLY_TERMINAL)
    env.reset(seed=0)
    for k in range(1, 5):
        _, rew, term, _, info = env.step(act(env))
        assert term["uav_0"] == term["uav_1"] == (k == 4)
    assert rew["uav_0"] == rew["uav_1"] == pytest.approx(env.params.reward_step + env.params.reward_collision)
    assert env.outcome_names[info["uav_1"]["outcome"]] == "crashed"
    assert [(t.hit, t.collisions) for t in env.trajectories()] == [("uav", 1), ("uav", 1)]
    from policies.train import evaluate_policy

    batched = P2DBatched(scn, **ONLY_TERMINAL)
    got = evaluate_policy(lambda o: np.zeros((len(o), batched.spec.act_dim), np.float32), batched.spec, batched, 1, 0)
    assert got["eval/collision_rate"] == got["eval/uav_collision_rate"] == 1.0


def test_time_limit_truncates() -> None:
    env = P2DParallelEnv(tiny(OPEN9, [(4.5, 4.5, 0.0)], [(0.5, 0.5)]), max_steps=5, **QUIET)
    env.reset(seed=0)
    for k in range(5):
        assert env.agents == ["uav_0"], f"ended early, at step {k}"
        _, _, term, trunc, info = env.step(act(env, 1.0))  # circles in place
    assert trunc["uav_0"] and not term["uav_0"] and env.outcome_names[info["uav_0"]["outcome"]] == "timeout"
    assert env.agents == []


# --- the speed action ------------------------------------------------------------------------


def test_speed_change_clamps_at_the_limits_and_the_rate() -> None:
    env = P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)]), **ONLY_TERMINAL)
    p = env.params
    assert env.spec.act_dim == 2 and env.spec.act_names == ("heading_change", "speed_change")
    assert (p.min_speed_m_s, p.max_speed_m_s, p.max_speed_change_m_s) == (0.2, 0.5, 0.1)
    env.reset(seed=0)
    assert env.speeds_m_s[0] == 0.5  # the scenario's airspeed
    seen = []
    for dv in (1.0, -1.0, -1.0, -3.0, -1.0, -1.0, 0.5, 1.0):  # -3 is clipped to -1
        env.step(act(env, 0.0, dv))
        seen.append(float(env.speeds_m_s[0]))
    assert seen == pytest.approx([0.5, 0.4, 0.3, 0.2, 0.2, 0.2, 0.25, 0.35])


def test_distance_per_step_is_speed_over_control_rate() -> None:
    # two decisions per second: a step is speed / 2 metres
    env = P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)], control_hz=2.0), **ONLY_TERMINAL)
    env.reset(seed=0)
    prev = env.positions_m[0]
    for dv, speed in ((0.0, 0.5), (-1.0, 0.4), (-1.0, 0.3)):
        env.step(act(env, 0.0, dv))
        now = env.positions_m[0]
        assert np.linalg.norm(now - prev) == pytest.approx(speed / 2.0)
        prev = now
    trajs = env.trajectories()
    # the metrics' average velocity is the speed flown: (0.25 + 0.2 + 0.15) m over 1.5 s
    assert run_metrics(trajs).uavs[0].av_m_s == pytest.approx(0.6 / 1.5)


def test_observed_velocity_scales_with_speed() -> None:
    env = P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 90.0)], [(8.5, 8.5)]), obs_body_frame=False, **ONLY_TERMINAL)
    obs, _ = env.reset(seed=0)
    assert obs["uav_0"][-5:-3] == pytest.approx([0.0, 1.0], abs=1e-7)  # east at the fastest speed
    obs, *_ = env.step(act(env, 0.0, -1.0))  # 0.4 m/s of 0.5
    assert obs["uav_0"][-5:-3] == pytest.approx([0.0, 0.8], abs=1e-6)
    assert env.observation_space("uav_0").contains(obs["uav_0"])


def test_speed_setpoint_form() -> None:
    # the second action value commands a speed in [0.2, 0.5] m/s, reached at up to 0.1 m/s per step
    opts = {**ONLY_TERMINAL, "speed_setpoint": True, "reward_speed_change": 0.5}
    env = P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)]), **opts)
    env.reset(seed=0)
    speeds = []
    for _ in range(4):
        _, rew, *_ = env.step(act(env, 0.0, -1.0 / 3.0))  # command 0.2 + (2/3) / 2 * 0.3 = 0.3 m/s
        speeds.append(float(env.speeds_m_s[0]))
    assert speeds == pytest.approx([0.4, 0.3, 0.3, 0.3])
    assert rew["uav_0"] == pytest.approx(env.params.reward_step)  # no change flown: no penalty
    env.reset(seed=0)
    _, rew, *_ = env.step(act(env, 0.0, -1.0))  # command 0.2: the largest change, 0.1 m/s, is flown
    assert rew["uav_0"] == pytest.approx(env.params.reward_step - 0.5)


def test_speed_change_penalty() -> None:
    env = P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)]), **{**ONLY_TERMINAL, "reward_speed_change": 0.5})
    env.reset(seed=0)
    _, rew, *_ = env.step(act(env, 0.0, -0.5))
    assert rew["uav_0"] == pytest.approx(env.params.reward_step - 0.5 * 0.25)


def test_heading_only_form_flies_the_scenario_speed() -> None:
    env = P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)], airspeed_m_s=0.3), speed_action=False, **QUIET)
    assert env.spec.act_dim == 1 and env.spec.act_names == ("heading_change",)
    assert env.action_space("uav_0").shape == (1,)
    obs, _ = env.reset(seed=0)
    assert obs["uav_0"][-5:-3] == pytest.approx([1.0, 0.0])  # divided by its only speed
    env.step(act(env, 0.0))
    assert env.positions_m[0] == pytest.approx([1.8, 4.5])
    with pytest.raises(ValueError, match="action of 2 value"):
        env.step({"uav_0": np.zeros(2, np.float32)})
    assert p2d_mod.env_options_for(env.spec) == {
        "discrete": False, "speed_action": False, "obs_route": True, "obs_body_frame": True, "obs_neighbours": 0,
        "grid_uav_inflate": False,
    }
    speed = P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)]), discrete=True, n_choices=3)
    assert p2d_mod.env_options_for(speed.spec) == {
        "discrete": True, "speed_action": True, "obs_route": True, "obs_body_frame": True, "obs_neighbours": 3,
        "grid_uav_inflate": False, "n_choices": 3,
    }
    with pytest.raises(ValueError, match="not a P2D action spec"):
        p2d_mod.env_options_for({"act_dim": 3})


def test_speed_settings_are_checked() -> None:
    scn = tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)], airspeed_m_s=0.6)
    with pytest.raises(ValueError, match=r"scenario 'tiny': fleet.airspeed_m_s 0.6 .* outside"):
        P2DParallelEnv(scn)
    P2DParallelEnv(scn, speed_action=False)  # the heading-only form flies any airspeed...
    with pytest.raises(ValueError, match="could pass through an obstacle"):  # ...that cannot skip a cell
        P2DParallelEnv(tiny(OPEN9, [(1.5, 4.5, 0.0)], [(8.5, 8.5)], airspeed_m_s=1.3), speed_action=False)
    with pytest.raises(ValueError, match="min_speed_m_s <= max_speed_m_s"):
        default_params().replace(min_speed_m_s=0.6)


# --- APIs ------------------------------------------------------------------------------------


@pytest.mark.parametrize("discrete", [False, True])
def test_parallel_api(discrete: bool) -> None:
    env = make("p2d", scenario=MAP / "map02_n6.toml", discrete=discrete, n_choices=3)
    assert isinstance(env, P2DParallelEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports problems as warnings too
        parallel_api_test(env, num_cycles=300)


def test_discrete_choices() -> None:
    assert discrete_to_turn(np.array([0, 1, 2]), 3).tolist() == [-1.0, 0.0, 1.0]
    assert discrete_to_turn(np.array([0, 2, 4]), 5).tolist() == [-1.0, 0.0, 1.0]
    scn = tiny(OPEN9, [(4.5, 4.5, 0.0)], [(0.5, 0.5)])
    env = P2DParallelEnv(scn, discrete=True, n_choices=5, speed_action=False, **QUIET)
    env.reset(seed=0)
    env.step({"uav_0": 4})
    assert env.headings_rad[0] == pytest.approx(math.radians(env.params.max_turn_deg))
    assert env.spec.discrete and env.spec.n_choices == 5 and env.action_space("uav_0") == gymnasium.spaces.Discrete(5)
    # with the speed action: [heading choice, speed choice], each of n_choices
    env = P2DParallelEnv(scn, discrete=True, n_choices=5, **QUIET)
    assert env.action_space("uav_0") == gymnasium.spaces.MultiDiscrete([5, 5]) and env.spec.act_dim == 2
    env.reset(seed=0)
    env.step({"uav_0": np.array([0, 0])})  # full left turn, full slow-down
    p = env.params
    assert env.headings_rad[0] == pytest.approx(-math.radians(p.max_turn_deg))
    assert env.speeds_m_s[0] == pytest.approx(0.5 - p.max_speed_change_m_s)


def run_parallel(env: P2DParallelEnv, seed: int, steps: int, actions: np.ndarray) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    obs, _ = env.reset(seed=seed)
    out.append(("reset", {a: o.tolist() for a, o in obs.items()}))
    for t in range(steps):
        if not env.agents:
            obs, _ = env.reset()
            out.append(("reset", {a: o.tolist() for a, o in obs.items()}))
        acts = {a: actions[t, env.possible_agents.index(a)] for a in env.agents}
        obs, rew, term, trunc, _ = env.step(acts)
        out.append(({a: o.tolist() for a, o in obs.items()}, rew, term, trunc))
    return out


def test_seed_determinism() -> None:
    env = P2DParallelEnv(MAP / "map01_n6.toml", max_steps=40)
    actions = np.random.default_rng(1).uniform(-1, 1, (60, 6, 2)).astype(np.float32)
    a = run_parallel(env, 7, 60, actions)
    b = run_parallel(P2DParallelEnv(MAP / "map01_n6.toml", max_steps=40), 7, 60, actions)
    assert a == b
    c = run_parallel(env, 8, 60, actions)
    assert c[0] != a[0]  # another seed, other start jitter


def test_single_agent_wrapper_passes_check_env() -> None:
    env = SingleAgentEnv(make("p2d", scenario=MAP / "map02_n6.toml", count=1))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*render modes.*")
        check_env(env, skip_render_check=True)
    with pytest.raises(ValueError, match="others_policy"):
        SingleAgentEnv(make("p2d", scenario=MAP / "map02_n6.toml"))
    fixed = SingleAgentEnv(
        make("p2d", scenario=MAP / "map02_n6.toml"), others_policy=lambda agent, obs: np.zeros(2, np.float32)
    )
    check_env(fixed, skip_render_check=True)


def test_batched_shapes_and_auto_reset() -> None:
    be = make_batched("p2d", scenario=MAP / "map01_n6.toml", num_envs=3, max_steps=20)
    assert isinstance(be, P2DBatched) and be.num_envs == 3 and be.num_agents == 6
    obs = be.reset(seed=0)
    assert obs.shape == (3, 6, be.spec.obs_dim) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    saw_reset = False
    prev = obs
    for _ in range(45):
        st = be.step(rng.uniform(-1, 1, (3, 6, 2)).astype(np.float32))
        assert st.rewards.shape == st.terminated.shape == st.truncated.shape == st.active.shape == (3, 6)
        assert st.rewards.dtype == np.float32 and st.active.dtype == np.bool_
        assert (st.rewards[~st.active] == 0.0).all()
        reset = st.info["reset"]
        # agents that had ended keep their observations (copies that restarted aside)
        keep = ~st.active & ~reset[:, None]
        assert np.array_equal(st.obs[keep], prev[keep])
        if reset.any():
            saw_reset = True
            b = int(np.flatnonzero(reset)[0])
            assert set(st.info["outcome"][b].tolist()) <= {DONE, CRASHED, TIMEOUT}
            assert (st.info["episode_length"][b] <= 20).all()
        prev = st.obs
    assert saw_reset
    d = make_batched("p2d", scenario=MAP / "map01_n6.toml", num_envs=2, discrete=True, n_choices=3)
    d.reset(seed=0)
    assert d.step(np.ones((2, 6, 2), dtype=np.int64)).obs.shape == (2, 6, d.spec.obs_dim)
    h = make_batched("p2d", scenario=MAP / "map01_n6.toml", num_envs=2, discrete=True, n_choices=3, speed_action=False)
    h.reset(seed=0)
    assert h.step(np.ones((2, 6), dtype=np.int64)).obs.shape == (2, 6, h.spec.obs_dim)
    with pytest.raises(ValueError, match="expected 2 x 6 x 2 values"):
        d.step(np.ones((2, 6), dtype=np.int64))


@pytest.mark.parametrize("speed_action", [True, False])
def test_batched_equals_parallel(speed_action: bool) -> None:
    steps = 70
    k = 2 if speed_action else 1
    actions = np.random.default_rng(4).uniform(-1, 1, (steps, 6, k)).astype(np.float32)
    env = P2DParallelEnv(MAP / "map03_n6.toml", max_steps=30, speed_action=speed_action)
    ref = run_parallel(env, 11, steps, actions)
    be = P2DBatched(MAP / "map03_n6.toml", num_envs=3, max_steps=30, speed_action=speed_action)
    obs = be.reset(seed=11)
    got: list[tuple[Any, ...]] = [("reset", {a: obs[0, i].tolist() for i, a in enumerate(env.possible_agents)})]
    live = set(env.possible_agents)
    others = [obs[1:].copy()]
    for t in range(steps):
        batch_actions = np.repeat(actions[t][None], 3, axis=0)
        st = be.step(batch_actions)
        names = [a for a in env.possible_agents if a in live]
        final = st.info["final_obs"][0] if st.info["reset"][0] else st.obs[0]
        o = {a: final[env.possible_agents.index(a)].tolist() for a in names}
        r = {a: float(st.rewards[0, env.possible_agents.index(a)]) for a in names}
        te = {a: bool(st.terminated[0, env.possible_agents.index(a)]) for a in names}
        tr = {a: bool(st.truncated[0, env.possible_agents.index(a)]) for a in names}
        got.append((o, r, te, tr))
        live -= {a for a in names if te[a] or tr[a]}
        if st.info["reset"][0]:
            got.append(("reset", {a: st.obs[0, i].tolist() for i, a in enumerate(env.possible_agents)}))
            live = set(env.possible_agents)
        others.append(st.obs[1:].copy())
    # the parallel run resets at its next step, the batched one at once: the same sequence of events
    assert sum(x[0] == "reset" for x in got) >= 3
    assert got[: len(ref)] == ref and len(got) - len(ref) in (0, 1)
    assert not np.array_equal(others[0][0], others[0][1])  # each copy draws its own start jitter


# --- trajectories, metrics and reward sanity -------------------------------------------------


def greedy(env: P2DParallelEnv, horizon: int = 4) -> Any:
    """A scripted pilot: try 9 turns held for 2 steps then straight, keep the one that gets nearest the
    goal along the shortest path without coming within 0.45 m of an obstacle (ignores other UAVs)."""
    m = env.map
    cands = np.linspace(-1.0, 1.0, 9)

    def policy(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        pos, hd = env.positions_m, env.headings_rad
        out = {}
        for a in obs:
            i = env.possible_agents.index(a)
            p = np.repeat(pos[i][None], len(cands), 0)
            h = np.repeat(hd[i], len(cands))
            worst = np.full(len(cands), np.inf)
            for k in range(horizon):
                h = h + (cands if k < 2 else 0.0) * math.radians(m.params.max_turn_deg)
                p = p + m.speed_m * np.stack([np.cos(h), np.sin(h)], -1)
                worst = np.minimum(worst, m.clearance_m(p))
            full = np.repeat(pos[None], len(cands), 0)
            full[:, i] = p
            score = -m.potential_m(full)[:, i] - 5.0 * (worst < 0.45) - 0.1 * cands**2
            out[a] = np.array([cands[int(np.argmax(score))], 0.0][: env.spec.act_dim], dtype=np.float32)
        return out

    return policy


def test_trajectories_feed_the_metrics() -> None:
    env = P2DParallelEnv(MAP / "map02_n6.toml", count=1)
    trajs, returns = rollout(env, greedy(env), seed=3)
    tr = trajs[0]
    assert tr.outcome == "done" and returns["uav_0"] > 10.0  # the scripted pilot arrives: target + progress
    t = len(tr.time_s)
    assert tr.pos_m.shape == (t, 2) and tr.segment.shape == (t,) and not tr.segment.any()
    assert tr.ray_dist_m is not None and tr.ray_dist_m.shape == (t, env.params.ray_count)
    assert (tr.ray_dist_m > 0).all() and (tr.ray_dist_m <= env.params.ray_range_m).all()
    pts, length = env.reference_path(0)
    assert pts.shape[1] == 2 and tr.reference_length_m == length
    m = run_metrics(trajs)
    u = m.uavs[0]
    assert u.completion_time_s == pytest.approx(t - 1) and u.dtg_m <= 1.0 and u.ohp is not None
    assert u.av_m_s == pytest.approx(0.5) and u.path_over_reference is not None and u.path_over_reference >= 0.9
    assert m.completed == 1 and m.crashed == 0


def test_reward_signs_make_sense() -> None:
    """Arriving beats flying around, which beats crashing early (scripted, random and circling pilots)."""
    env = P2DParallelEnv(MAP / "map01_n6.toml")
    scripted = []
    for i in range(3):
        solo = P2DParallelEnv(MAP / "map01_n6.toml", count=i + 1)
        solo_trajs, solo_returns = rollout(solo, _only(greedy(solo), f"uav_{i}"), seed=0)
        assert solo_trajs[i].outcome == "done"
        scripted.append(solo_returns[f"uav_{i}"])
    rng = np.random.default_rng(0)
    rand_trajs, rand = rollout(env, lambda obs: {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in obs}, seed=0)
    env_c = P2DParallelEnv(MAP / "map01_n6.toml", max_steps=300)
    _, circle = rollout(env_c, lambda obs: {a: np.array([1.0, 0.0], np.float32) for a in obs}, seed=0)
    assert min(scripted) > 10.0
    assert np.mean(list(rand.values())) < -5.0 and sum(t.outcome == "crashed" for t in rand_trajs) >= 4
    assert max(circle.values()) < 0.0 < min(scripted)


def _only(policy: Any, agent: str) -> Any:
    """Fly `agent` with policy and park the others' actions at straight (they are not in the test)."""

    def f(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        acts = policy({agent: obs[agent]} if agent in obs else {})
        return {a: acts.get(a, np.zeros(2, np.float32)) for a in obs}

    return f


def test_default_scenario_is_map01_n6() -> None:
    env = P2DParallelEnv()
    ship = P2DParallelEnv(MAP / "map01_n6.toml")
    assert np.array_equal(env.map.occupied, ship.map.occupied)
    assert np.array_equal(env.map.starts_m, ship.map.starts_m)
    assert p2d_mod.PRESET_PATH.exists()


def test_params_pickled_before_a_field_existed_resume_without_it() -> None:
    import pickle

    p = default_params().replace(grid_uav_inflate=True, obs_neighbours=2)
    state = dict(p.__dict__)
    del state["grid_uav_inflate"], state["obs_neighbours"]  # a checkpoint from before those fields
    old = P2DParams.__new__(P2DParams)
    old.__setstate__(state)
    assert old.grid_uav_inflate is False and old.obs_neighbours == 0  # the behaviour of then
    assert old.reward_collision == p.reward_collision
    assert pickle.loads(pickle.dumps(p)) == p
