"""Course3D on the JSBSim swarm: PettingZoo conformance, determinism, the batched API, rewards, flight."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from flightsim.envs import make, make_batched
from flightsim.envs.course3d import (
    DEFAULT_PRESET,
    OUTCOME_NAMES,
    Course3DBatched,
    Course3DCore,
    Course3DParallelEnv,
    Course3DPreset,
    PresetError,
    load_preset,
)
from flightsim.scenario import Scenario, parse_scenario, start_poses

G = 9.80665
TP = Course3DPreset().reward.time_penalty
# the paper's reward terms only (no progress shaping): the known answers below are per term
PAPER = dataclasses.replace(Course3DPreset(), reward=dataclasses.replace(Course3DPreset().reward, progress_per_m=0.0))


def corridor(
    obstacles: list[dict[str, Any]] | None = None,
    checkpoints: list[float] | None = None,
    east_m: tuple[float, ...] = (0.0,),
    min_separation_m: float = 10.0,
) -> Scenario:
    """UAVs at 100 m heading north from (0, east); checkpoints (the last one the goal) at the given north distances."""
    starts = [{"pos_ned_m": [0.0, e, -100.0], "heading_deg": 0.0} for e in east_m]
    cps = [{"pos_ned_m": [n, 0.0, -100.0], "radius_m": 10.0} for n in (checkpoints or [])]
    return parse_scenario(
        {
            "name": "corridor",
            "origin": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 400.0},
            "world": {"north_m": [-500.0, 2000.0], "east_m": [-500.0, 500.0], "ceiling_m": 400.0},
            "obstacles": obstacles or [],
            "fleet": {"count": len(starts), "starts": starts, "min_separation_m": min_separation_m},
            "course": {
                "checkpoints": cps[:-1],
                "goal": cps[-1] if cps else {"pos_ned_m": [1900.0, 0.0, -100.0], "radius_m": 10.0},
            },
        }
    )


def fly(core: Course3DCore, action: list[float], steps: int) -> list[tuple[float, ...]]:
    """Steps with one constant action for every agent; records (t, N, E, D, roll, pitch, yaw, airspeed) of UAV 0."""
    rec = []
    for _ in range(steps):
        core.step(np.tile(np.asarray(action, dtype=float), (core.n, 1)))
        t = core.last_step.truth
        rec.append((t.time_s, *t.pos_ned_m[0], *t.euler_rad[0], float(t.airspeed_m_s[0])))
    return rec


# --- API -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("discrete", [False, True])
def test_parallel_api(discrete: bool) -> None:
    env = Course3DParallelEnv(discrete=discrete, episode_limit_s=2.0)
    parallel_api_test(env, num_cycles=25)
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents) == {f"uav{i}" for i in range(6)}
    for agent, o in obs.items():
        assert o.shape == (54,) and o.dtype == np.float32 and env.observation_space(agent).contains(o)
    assert env.state().shape == (6 * 54,) and env.state_space.contains(env.state())


def test_registry_and_spec() -> None:
    env = make("course3d", count=2)
    assert isinstance(env, Course3DParallelEnv) and env.possible_agents == ["uav0", "uav1"]
    spec = env.spec
    assert (spec.env, spec.obs_dim, spec.act_dim, spec.discrete, spec.n_choices) == ("course3d", 54, 2, False, 0)
    assert len(spec.obs_names) == 54 and spec.act_names == ("yaw_cmd", "pitch_cmd")
    batched = make_batched("course3d", num_envs=2, count=2, discrete=True)
    assert isinstance(batched, Course3DBatched) and batched.spec.discrete and batched.spec.n_choices == 3
    assert batched.reset(seed=0).shape == (2, 2, 54)


def test_shipped_preset_matches_the_documented_defaults(tmp_path: Path) -> None:
    assert load_preset(DEFAULT_PRESET) == Course3DPreset()
    bad = tmp_path / "bad.toml"
    bad.write_text("[reward]\ncheckpont = 0.5\n")
    with pytest.raises(PresetError, match=r"bad.toml: reward.checkpont: unknown key \(did you mean 'checkpoint'\?\)"):
        load_preset(bad)
    bad.write_text('[command]\nbank_limit_deg = "45"\n')
    with pytest.raises(PresetError, match="command.bank_limit_deg: expected a number"):
        load_preset(bad)


# --- determinism and the batched API -------------------------------------------------------------


def random_actions(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, (b, n, 2))


def test_same_seed_same_actions_give_bitwise_equal_observations() -> None:
    # noisy sensors make the seed matter
    envs = [Course3DParallelEnv(count=3, seed=11, obs_source="sensors") for _ in range(2)]
    other = Course3DParallelEnv(count=3, seed=12, obs_source="sensors")
    outs = [e.reset(seed=11)[0] for e in envs]
    other.reset(seed=12)
    rng = np.random.default_rng(0)
    differs = False
    for _ in range(15):
        a = random_actions(rng, 1, 3)[0]
        acts = {f"uav{i}": a[i] for i in range(3)}
        outs = [e.step(acts)[0] for e in envs]
        o2 = other.step(acts)[0]
        for agent in outs[0]:
            np.testing.assert_array_equal(outs[0][agent], outs[1][agent])
            differs |= not np.array_equal(outs[0][agent], o2[agent])
    assert differs, "a different seed should give different noisy observations"


def test_batched_copy_matches_the_parallel_env() -> None:
    n = 3
    batched = Course3DBatched(num_envs=2, count=n, seed=5)
    single = [Course3DParallelEnv(count=n, seed=5), Course3DParallelEnv(count=n, seed=6)]
    obs = batched.reset()
    for b, env in enumerate(single):
        o, _ = env.reset()
        np.testing.assert_array_equal(obs[b], np.stack([o[a] for a in env.possible_agents]))
    rng = np.random.default_rng(1)
    for _ in range(10):
        a = random_actions(rng, 2, n).astype(np.float32)
        step = batched.step(a)
        assert step.obs.shape == (2, n, 54) and step.rewards.shape == (2, n) and step.active.all()
        for b, env in enumerate(single):
            o, r, te, tr, _ = env.step({f"uav{i}": a[b, i] for i in range(n)})
            np.testing.assert_array_equal(step.obs[b], np.stack([o[x] for x in env.possible_agents]))
            np.testing.assert_array_equal(step.rewards[b], np.array([r[x] for x in env.possible_agents], np.float32))
            assert not (te["uav0"] or tr["uav0"] or step.terminated.any() or step.truncated.any())


def test_batched_copies_reset_by_themselves_at_the_episode_limit() -> None:
    batched = Course3DBatched(num_envs=2, count=2, seed=0, episode_limit_s=0.5, preset=PAPER)
    first = batched.reset()
    zero = np.zeros((2, 2, 2), dtype=np.float32)
    for k in range(5):
        step = batched.step(zero)
        if k < 4:
            assert not step.info["reset"].any() and not step.truncated.any() and "final_obs" not in step.info
    assert step.truncated.all() and step.active.all() and step.info["reset"].all()
    np.testing.assert_array_equal(step.obs, first)  # the new episode's first observations (seeded as before)
    assert not np.array_equal(step.info["final_obs"], first)
    np.testing.assert_allclose(step.info["episode_return"], -5 * TP, rtol=1e-5)
    assert (step.info["episode_length"] == 5).all()
    assert all(OUTCOME_NAMES[c] == "episode_limit" for c in step.info["outcome"].ravel())


def test_copies_in_worker_processes_step_as_the_in_process_copies() -> None:
    """workers = 2: copies 2..3 in a worker process give what all four give in one process, resets included."""
    kw: dict[str, Any] = dict(num_envs=4, count=2, seed=3, episode_limit_s=1.0, preset=PAPER, worlds="procedural")
    here, split_env = Course3DBatched(**kw), Course3DBatched(**kw, workers=2)
    try:
        assert len(split_env.cores) == 2 and split_env.num_envs == 4
        np.testing.assert_array_equal(split_env.reset(), here.reset())
        acts = np.random.default_rng(0).uniform(-1.0, 1.0, (12, 4, 2, 2)).astype(np.float32)
        resets = 0
        for a in acts:  # 12 steps of 0.1 s: every copy ends at 1 s and restarts
            x, y = here.step(a), split_env.step(a)
            for f in ("obs", "rewards", "terminated", "truncated", "active"):
                np.testing.assert_array_equal(getattr(y, f), getattr(x, f))
            assert x.info.keys() == y.info.keys()
            for key in x.info:
                np.testing.assert_array_equal(y.info[key], x.info[key])
            resets += int(x.info["reset"].sum())
        assert resets == 4
    finally:
        split_env.close()
        split_env.close()  # twice is harmless
    with pytest.raises(ValueError, match="workers must be in 1..num_envs"):
        Course3DBatched(num_envs=2, count=2, workers=3)


def test_batched_discrete_actions_shape() -> None:
    batched = Course3DBatched(num_envs=1, count=2, discrete=True)
    batched.reset()
    assert batched.step(np.ones((1, 2, 2), dtype=np.int64)).obs.shape == (1, 2, 54)
    with pytest.raises(ValueError, match="integers"):
        batched.step(np.zeros((1, 2, 2), dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        batched.step(np.ones((1, 2), dtype=np.int64))


# --- rewards on hand-made situations -------------------------------------------------------------


def test_reaching_a_checkpoint_gives_its_reward_in_that_step_and_the_goal_ends_the_uav() -> None:
    env = Course3DParallelEnv(corridor(checkpoints=[60.0, 120.0]), preset=PAPER)  # a checkpoint, then the goal
    env.reset()
    rewards, infos = [], []
    for _ in range(80):
        _, r, te, tr, info = env.step({"uav0": np.zeros(2)})
        rewards.append(r["uav0"])
        infos.append(info["uav0"])
        if te["uav0"] or tr["uav0"]:
            break
    k_cp = next(i for i, inf in enumerate(infos) if inf["next_checkpoint"] == 1)
    # 50 m to the 10 m sphere at 23 m/s: reached after ~2.2 s
    assert 18 <= k_cp <= 26
    assert rewards[k_cp] == pytest.approx(0.5 - TP)
    assert env.outcome_names[infos[-1]["outcome"]] == "goal" and te["uav0"] and env.agents == []
    assert rewards[-1] == pytest.approx(0.5 - TP)
    others = [r for i, r in enumerate(rewards) if i not in (k_cp, len(rewards) - 1)]
    np.testing.assert_allclose(others, -TP)  # no obstacles, ground 200 m down the lowest rays


def test_hitting_an_obstacle_gives_minus_one_and_ends_the_uav_with_near_misses_before() -> None:
    wall = {"shape": "box", "center_ned_m": [80.0, 0.0, -100.0], "size_m": [10.0, 60.0, 60.0]}
    env = Course3DParallelEnv(corridor([wall]), preset=PAPER)
    env.reset()
    rew = env.core.preset.reward
    rewards, expected = [], []
    for _ in range(60):
        _, r, te, tr, info = env.step({"uav0": np.zeros(2)})
        rewards.append(r["uav0"])
        rays = env.core.last_step.rays
        d = float(rays.distance_m[0][rays.hit_kind[0] != 0].min())
        expected.append(-TP - (rew.near_miss_scale_m * (1 / max(d, 1.0) - 1 / 50.0) if d < 50.0 else 0.0))
        if te["uav0"] or tr["uav0"]:
            break
    assert te["uav0"] and not tr["uav0"] and env.agents == []
    assert env.outcome_names[info["uav0"]["outcome"]] == "collision"
    assert rewards[-1] == pytest.approx(-1.0 - TP)
    np.testing.assert_allclose(rewards[:-1], expected[:-1], rtol=1e-9)
    near = [r for r in rewards[:-1] if r < -TP - 1e-12]
    assert len(near) >= 10 and near == sorted(near, reverse=True), "near-miss penalty grows as the wall nears"


def test_checkpoint_timeout_gives_minus_half_and_truncates() -> None:
    scn = corridor(checkpoints=[1900.0])
    scn = scn.model_copy(update={"course": scn.course.model_copy(update={"checkpoint_timeout_s": 1.0})})
    env = Course3DParallelEnv(scn, preset=PAPER)
    env.reset()
    for _ in range(15):
        _, r, te, tr, info = env.step({"uav0": np.zeros(2)})
        if tr["uav0"]:
            break
    assert tr["uav0"] and not te["uav0"] and env.outcome_names[info["uav0"]["outcome"]] == "timeout"
    assert r["uav0"] == pytest.approx(-0.5 - TP)


def test_progress_reward_is_k_times_the_distance_gained_and_restarts_at_each_checkpoint() -> None:
    k = 0.01
    only = dataclasses.replace(
        PAPER, reward=dataclasses.replace(PAPER.reward, progress_per_m=k, checkpoint=0.0, time_penalty=0.0)
    )
    env = Course3DParallelEnv(corridor(checkpoints=[200.0, 400.0], east_m=(5.0,)), preset=only)
    env.reset()
    core = env.core
    pos0 = core.last_step.truth.pos_ned_m[0].copy()
    total, k_cp = 0.0, None
    for i in range(150):
        _, r, te, tr, info = env.step({"uav0": np.zeros(2)})
        total += r["uav0"]
        if k_cp is None and info["uav0"]["next_checkpoint"] == 1:
            k_cp, pos_cp = i, core.last_step.truth.pos_ned_m[0].copy()
        if te["uav0"] or tr["uav0"]:
            break
    assert k_cp is not None and not (te["uav0"] or tr["uav0"])
    # telescoping: k (d0 - d(at reach)) to the first checkpoint, then k (d(at reach) - d_now) to the second
    cp1, cp2 = np.array([200.0, 0.0, -100.0]), np.array([400.0, 0.0, -100.0])
    pos = core.last_step.truth.pos_ned_m[0]
    expected = k * (np.linalg.norm(cp1 - pos0) - np.linalg.norm(cp1 - pos_cp)) + k * (
        np.linalg.norm(cp2 - pos_cp) - np.linalg.norm(cp2 - pos)
    )
    assert total == pytest.approx(expected, rel=1e-9)
    assert total > k * 250.0  # flew ~345 m straight down the course


# --- flight --------------------------------------------------------------------------------------


def calm_core() -> Course3DCore:
    """One UAV on the shipped course with its turbulence removed: these are known answers of calm air."""
    from flightsim.scenario import Wind, load_scenario

    scn = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "course3d.toml")
    assert scn.wind.turbulence_severity > 0  # the shipped course is turbulent; calm is this test's choice
    return Course3DCore(scn.model_copy(update={"wind": Wind()}), count=1)


def test_zero_action_holds_roughly_level_flight() -> None:
    core = calm_core()
    rec = np.array(fly(core, [0.0, 0.0], 200))  # 20 s
    alt = -rec[:, 3]
    assert np.abs(alt - 100.0).max() < 3.0
    assert np.degrees(np.abs(rec[50:, 4])).max() < 2.0  # wings level after the start transient
    assert abs(math.degrees(rec[-1, 6] - rec[0, 6])) < 3.0
    assert np.abs(rec[:, 7] - 23.0).max() < 1.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_full_yaw_turns_at_the_coordinated_turn_rate(sign: float) -> None:
    core = calm_core()
    rec = np.array(fly(core, [sign, 0.0], 160))  # 16 s; the last 8 s are the steady turn
    steady = rec[80:]
    rate = float(np.polyfit(steady[:, 0], np.unwrap(steady[:, 6]), 1)[0])
    bank_limit = math.radians(core.preset.command.bank_limit_deg)
    commanded = sign * G * math.tan(bank_limit) / core.preset.command.airspeed_cmd_m_s
    assert rate == pytest.approx(commanded, rel=0.05)
    assert math.degrees(float(steady[:, 4].mean())) == pytest.approx(sign * 45.0, abs=2.0)
    phi, v = float(steady[:, 4].mean()), float(steady[:, 7].mean())
    assert rate == pytest.approx(G * math.tan(phi) / v, rel=0.05)


def test_pitch_command_moves_the_pitch_attitude_by_the_integrated_amount() -> None:
    core = calm_core()
    fly(core, [0.0, 1.0], 5)  # +15 deg on the 4.4 deg trim
    rec = np.array(fly(core, [0.0, 0.0], 30))
    target = math.degrees(float(core.commander.pitch_target_rad[0]))
    assert target == pytest.approx(4.4 + 15.0)
    assert math.degrees(float(rec[-10:, 5].mean())) == pytest.approx(target, abs=2.5)
    assert -rec[-1, 3] > -rec[0, 3] + 5.0  # climbing


def test_noisy_observations_differ_from_truth_only_in_position_and_velocity() -> None:
    truth = Course3DCore(count=2, seed=3)
    noisy = Course3DCore(count=2, seed=3, obs_source="sensors")
    for core in (truth, noisy):
        fly(core, [0.3, 0.0], 5)
    assert not np.array_equal(truth.obs[:, :9], noisy.obs[:, :9])
    np.testing.assert_array_equal(truth.obs[:, 9:], noisy.obs[:, 9:])  # rays and attitude stay true
    np.testing.assert_allclose(truth.obs[:, :3], noisy.obs[:, :3], atol=0.1)  # GPS: 0.1 m/s, 0.1 s late


def test_ended_agents_stay_frozen_inactive_and_unrewarded() -> None:
    wall = {"shape": "box", "center_ned_m": [80.0, 0.0, -100.0], "size_m": [10.0, 60.0, 60.0]}
    core = Course3DCore(corridor([wall], east_m=(0.0, 200.0)))  # UAV 1 flies past the wall
    core.reset()
    for _ in range(60):
        obs, r, te, tr, active = core.step(np.zeros((2, 2)))
        if te[0]:
            break
    assert te[0] and core.ended[0] and not core.ended[1]
    frozen = obs[0].copy()
    obs, r, te, tr, active = core.step(np.ones((2, 2)))
    assert not active[0] and active[1] and r[0] == 0.0 and not te[0] and not tr[0]
    np.testing.assert_array_equal(obs[0], frozen)


def test_single_agent_wrapper_passes_check_env_on_course3d() -> None:
    import warnings

    from gymnasium.utils.env_checker import check_env

    from flightsim.envs import make
    from flightsim.envs.single_agent import SingleAgentEnv

    env = SingleAgentEnv(make("course3d", scenario="scenarios/course3d.toml", count=1, episode_limit_s=5.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)


# --- procedural courses --------------------------------------------------------------------------


def test_procedural_copies_fly_their_own_course_and_a_new_one_every_episode() -> None:
    from flightsim.course_gen import HELDOUT_SEED_LIMIT, generate_course, training_seed

    env = make_batched("course3d", num_envs=2, count=2, seed=3, worlds="procedural", episode_limit_s=0.3)
    env.reset(seed=40)
    seeds = [c.course_seed for c in env.cores]
    assert seeds == [training_seed(40), training_seed(41)]
    assert env.cores[0].scenario == generate_course(training_seed(40))  # the same seed, the same course
    assert env.cores[0].swarm.scenario is env.cores[0].scenario
    # the swarm starts where the drawn course puts it
    starts = np.array([p.pos_ned_m for p in start_poses(env.cores[0].scenario)[:2]])
    np.testing.assert_allclose(env.cores[0].last_step.truth.pos_ned_m, starts, atol=0.01)
    drawn = set(seeds)
    for _ in range(3 * 3):  # 3 steps per episode: three resets per copy
        step = env.step(np.zeros((2, 2, 2)))
        if step.info["reset"].any():
            drawn |= {c.course_seed for c in env.cores}
    assert len(drawn) == 2 + 2 * 3
    assert min(drawn) >= HELDOUT_SEED_LIMIT  # the test courses' seeds are never drawn


def test_procedural_options_are_checked() -> None:
    with pytest.raises(ValueError, match="worlds must be one of scenario, procedural, got 'random'"):
        Course3DCore(count=1, worlds="random")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="world_params needs worlds='procedural'"):
        Course3DCore(count=1, world_params="x.toml")


def test_a_swarm_takes_a_new_course_only_with_the_same_rays_and_rates() -> None:
    from flightsim.course_gen import generate_course
    from flightsim.swarm import Swarm

    course = generate_course(7_000_000)
    swarm = Swarm(course, count=2)
    other = generate_course(7_000_001)
    swarm.reset(scenario=other)
    assert swarm.scenario is other and len(swarm.world.obstacles) == len(other.obstacles)
    three = other.sensors.rays.model_copy(update={"per_plane": 3})
    rays = other.model_copy(update={"sensors": other.sensors.model_copy(update={"rays": three})})
    with pytest.raises(ValueError, match="must keep the ray layout"):
        swarm.reset(scenario=rays)


# --- traffic slots --------------------------------------------------------------------------------


def test_traffic_slots_observe_the_other_uavs_and_charge_near_misses_below_their_distance() -> None:
    """Four UAVs abreast heading north at 0 / 6 / 60 / 400 m east, zero actions: the traffic slots hold
    the others in range nearest first; the only reward difference to the blind env is the UAV near-miss
    penalty of the two 6 m apart (the third is 54 m from its nearest, beyond 8 m)."""
    scn = corridor(east_m=(0.0, 6.0, 60.0, 400.0), min_separation_m=5.0)
    blind = Course3DCore(scn, preset=PAPER, seed=1)
    seeing = Course3DCore(scn, preset=PAPER, seed=1, traffic_slots=2)
    assert seeing.spec.obs_dim == 54 + 14 and seeing.spec.obs_names[-1] == "nbr1_seen"
    o_blind, o = blind.reset(seed=1), seeing.reset(seed=1)
    np.testing.assert_array_equal(o[:, :54], o_blind)
    slots = o[:, 54:].reshape(4, 2, 7)
    # heading north, level: x north, y east; UAV 0 sees UAV 1 6 m right, then UAV 2 60 m right
    np.testing.assert_allclose(slots[0, :, :3], [[0, 6 / 150, 0], [0, 60 / 150, 0]], atol=2e-3)
    np.testing.assert_allclose(slots[1, :, :3], [[0, -6 / 150, 0], [0, 54 / 150, 0]], atol=2e-3)
    np.testing.assert_array_equal(slots[:3, :, 6], 1.0)
    np.testing.assert_array_equal(slots[3], 0.0)  # 340 m from the nearest: nobody in range
    k, d_max = PAPER.reward.near_miss_scale_m, PAPER.reward.near_miss_uav_distance_m
    for _ in range(5):
        _, r_blind, *_ = blind.step(np.zeros((4, 2)))
        _, r, *_ = seeing.step(np.zeros((4, 2)))
        p = seeing.last_step.truth.pos_ned_m
        d01 = float(np.linalg.norm(p[0] - p[1]))
        assert 5.0 < d01 < 7.0
        expected = np.array([k * (1 / d01 - 1 / d_max)] * 2 + [0.0, 0.0])
        np.testing.assert_allclose(r_blind - r, expected, rtol=1e-9, atol=1e-12)


def test_a_crashed_uav_leaves_the_traffic() -> None:
    wall = {"shape": "box", "center_ned_m": [60.0, 40.0, -100.0], "size_m": [10.0, 20.0, 60.0]}
    core = Course3DCore(corridor([wall], east_m=(0.0, 40.0)), preset=PAPER, traffic_slots=1)
    obs = core.reset()
    assert obs[0, 54 + 6] == 1.0 and obs[0, 54 + 1] == pytest.approx(40 / 150, abs=2e-3)
    for _ in range(60):
        obs, *_ = core.step(np.zeros((2, 2)))
        if not core.last_step.truth.alive[1]:
            break
    assert not core.last_step.truth.alive[1] and core.last_step.truth.alive[0]
    np.testing.assert_array_equal(obs[0, 54:], 0.0)


def test_evaluation_records_what_each_crashed_uav_hit() -> None:
    """Known answers: a wall ahead of UAV 0, two UAVs head on at the same height 200 m apart beside it;
    swarm evaluate's per-UAV rows say obstacle, uav, uav, and the table cell counts the mid-air pair."""
    from experiments.evaluation import csv_rows, evaluate
    from experiments.table import cell_of
    from flightsim.episode import collision_kind

    wall = {"shape": "box", "center_ned_m": [80.0, 0.0, -100.0], "size_m": [10.0, 30.0, 60.0]}
    scn = parse_scenario({
        "name": "head_on",
        "origin": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 400.0},
        "world": {"north_m": [-500.0, 2000.0], "east_m": [-500.0, 500.0], "ceiling_m": 400.0},
        "obstacles": [wall],
        "fleet": {"count": 3, "starts": [{"pos_ned_m": [0.0, 0.0, -100.0], "heading_deg": 0.0},
                                         {"pos_ned_m": [0.0, 150.0, -100.0], "heading_deg": 0.0},
                                         {"pos_ned_m": [200.0, 150.0, -100.0], "heading_deg": 180.0}]},
        "course": {"goal": {"pos_ned_m": [1900.0, 0.0, -100.0], "radius_m": 10.0}},
    })  # fmt: skip
    zero = Course3DCore(scn).spec

    class Straight:
        spec = {k: list(v) if isinstance(v, tuple) else v for k, v in zero.__dict__.items()}

        def __call__(self, obs: np.ndarray) -> np.ndarray:
            return np.zeros((len(obs), 2), dtype=np.float32)

    ev = evaluate("course3d", scn, Straight(), 1, 0, episode_limit_s=20.0)
    uavs = ev.episodes[0].metrics.uavs
    assert [(u.outcome, u.hit) for u in uavs] == [("crashed", "obstacle"), ("crashed", "uav"), ("crashed", "uav")]
    assert ev.episodes[0].metrics.hits == {"obstacle": 1, "uav": 2}
    assert [row[-1] for row in csv_rows(ev)] == ["obstacle", "uav", "uav"]
    cell = cell_of("straight", ev)
    assert cell.collision_rate == 1.0 and cell.uav_collision_rate == pytest.approx(2 / 3)
    # the batched env's info and the periodic evaluation say the same
    from flightsim.envs.api import SpaceSpec
    from policies.train import evaluate_policy

    env = Course3DBatched(scn, num_envs=1, episode_limit_s=20.0)
    got = evaluate_policy(lambda o: np.zeros((len(o), 2), np.float32), env.spec, env, 1, 0)
    assert isinstance(env.spec, SpaceSpec) and got["eval/collision_rate"] == 1.0
    assert got["eval/uav_collision_rate"] == pytest.approx(2 / 3)
    words = ("obstacle 3 (box)", "ground", "UAV 2: crashed")
    assert [collision_kind(d) for d in words] == ["obstacle", "ground", "uav"]
    with pytest.raises(ValueError, match="not a collision"):
        collision_kind("geofence")
