"""Our swarm envs meet the ecosystem's conventions: Stable-Baselines3 trains on them through SuperSuit.

The recipe of docs/training.md ("Other libraries"), on a short run: the PettingZoo env from
``flightsim.envs.make`` through SuperSuit's black-death and vector-env wrappers (parameter sharing:
one SB3 policy for every UAV), SB3 PPO learning from it, and the result scored by the same
evaluation as our own trainings (``policies.train.evaluate_policy``).
"""

from __future__ import annotations

import numpy as np
import pytest

from flightsim import envs
from policies.train import evaluate_policy, make_env
from tests.conftest import SCENARIOS

MAP1 = str(SCENARIOS / "p2d" / "map01_n6.toml")


def test_sb3_ppo_trains_on_p2d_through_supersuit() -> None:
    ss = pytest.importorskip("supersuit")
    sb3 = pytest.importorskip("stable_baselines3")
    penv = envs.make("p2d", scenario=MAP1)
    n_agents = len(penv.possible_agents)
    venv = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(penv))
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    # one slot per UAV and copy: SB3 sees 2 x 6 parallel envs sharing one policy
    assert venv.num_envs == 2 * n_agents
    assert venv.observation_space.shape == penv.observation_space("uav_0").shape
    model = sb3.PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, device="cpu", verbose=0)
    model.learn(total_timesteps=2 * 32 * venv.num_envs)
    assert model.num_timesteps == 2 * 32 * venv.num_envs
    eval_env = make_env("p2d", 1, MAP1)

    def act(obs: np.ndarray) -> np.ndarray:
        assert obs.shape == (n_agents, penv.observation_space("uav_0").shape[0])
        return np.asarray(model.predict(obs, deterministic=True)[0])

    row = evaluate_policy(act, eval_env.spec, eval_env, episodes=1, seed=3)
    assert 0.0 <= row["eval/success_rate"] <= 1.0 and 0.0 <= row["eval/collision_rate"] <= 1.0
    assert row["eval/success_rate"] + row["eval/collision_rate"] <= 1.0 + 1e-9
    assert 1 <= row["eval/length"] <= 300  # the map's time limit: 300 steps
