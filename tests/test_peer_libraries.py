"""Our swarm envs meet the ecosystem's conventions: Stable-Baselines3 trains on them through SuperSuit,
TorchRL wraps them and BenchMARL trains MADDPG and MAPPO on them.

The recipes of docs/training.md ("Other libraries"), on short runs: the PettingZoo env from
``flightsim.envs.make`` through SuperSuit's black-death and vector-env wrappers (parameter sharing:
one SB3 policy for every UAV), SB3 PPO learning from it; TorchRL's PettingZooWrapper giving the
env's own observations, rewards and outcome codes; BenchMARL's experiments over bench/_benchmarl.py's
task; each result scored by the same evaluation as our own trainings
(``policies.train.evaluate_policy``).
"""

from __future__ import annotations

import sys
from pathlib import Path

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


def test_torchrl_wraps_p2d_with_its_own_steps() -> None:
    pytest.importorskip("torchrl")
    ss = pytest.importorskip("supersuit")
    import torch
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    raw = envs.make("p2d", scenario=MAP1)
    wrapped = PettingZooWrapper(ss.black_death_v3(envs.make("p2d", scenario=MAP1)), done_on_any=False,
                                use_mask=False)  # fmt: skip
    assert wrapped.group_map == {"uav": list(raw.possible_agents)}
    obs, _ = raw.reset(seed=5)
    td = wrapped.reset(seed=5)
    names = raw.possible_agents
    assert np.array_equal(td["uav", "observation"].numpy(), np.stack([obs[a] for a in names]))
    rng = np.random.default_rng(0)
    ended: set[str] = set()
    for _ in range(400):
        a = rng.uniform(-1, 1, (len(names), 2)).astype(np.float32)
        obs, rew, term, trunc, info = raw.step({x: a[i] for i, x in enumerate(names) if x in raw.agents})
        td["uav", "action"] = torch.as_tensor(a)
        td = wrapped.step(td)["next"]
        for i, x in enumerate(names):
            if x in ended:  # black death: a finished UAV reads zeros and earns nothing
                assert not td["uav", "observation"][i].any() and td["uav", "reward"][i].item() == 0.0
                continue
            assert np.allclose(td["uav", "observation"][i].numpy(), obs[x])
            assert td["uav", "reward"][i].item() == pytest.approx(rew[x], rel=1e-6)
            assert td["uav", "info", "outcome"][i].item() == info[x]["outcome"]
            if term[x] or trunc[x]:
                ended.add(x)
        if not raw.agents:
            break
    assert not raw.agents and not td["done"].item()
    # SuperSuit's black death ends the episode one step after the last UAV finished: its done asks for
    # terminated *and* truncated, which an empty step (no live agent) gives
    td["uav", "action"] = torch.zeros(len(names), 2)
    td = wrapped.step(td)["next"]
    assert td["done"].item() and not td["uav", "observation"].any()


@pytest.mark.parametrize("algo", ["maddpg", "mappo"])
def test_benchmarl_trains_on_p2d(algo: str, tmp_path: Path) -> None:
    pytest.importorskip("benchmarl")
    import torch
    from benchmarl.algorithms import MaddpgConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from _benchmarl import SwarmTask, policy_act

    cfg = ExperimentConfig.get_from_yaml()
    cfg.loggers, cfg.evaluation, cfg.render, cfg.create_json = [], False, False, False
    cfg.save_folder, cfg.checkpoint_interval, cfg.checkpoint_at_end = str(tmp_path), 0, False
    cfg.max_n_frames = 600
    cfg.off_policy_collected_frames_per_batch, cfg.off_policy_n_envs_per_worker = 200, 2
    cfg.off_policy_n_optimizer_steps, cfg.off_policy_init_random_frames = 4, 200
    cfg.on_policy_collected_frames_per_batch, cfg.on_policy_n_envs_per_worker = 300, 2
    cfg.on_policy_n_minibatch_iters, cfg.on_policy_minibatch_size = 1, 100
    model = MlpConfig(num_cells=[32, 32], layer_class=torch.nn.Linear, activation_class=torch.nn.Tanh)
    alg = (MaddpgConfig if algo == "maddpg" else MappoConfig).get_from_yaml()
    exp = Experiment(task=SwarmTask("p2d", {"scenario": MAP1}), algorithm_config=alg, model_config=model,
                     critic_model_config=model, seed=0, config=cfg)  # fmt: skip
    before = [p.detach().clone() for p in exp.policy.parameters()]
    exp.run()
    assert exp.total_frames >= 600
    assert any(not torch.equal(b, p) for b, p in zip(before, exp.policy.parameters(), strict=True))  # it learned
    eval_env = make_env("p2d", 1, MAP1)
    act = policy_act(exp.policy)
    obs = np.zeros((6, eval_env.spec.obs_dim), np.float32)
    a = act(obs)
    assert a.shape == (6, 2) and np.all(np.abs(a) <= 1.0 + 1e-6)
    assert np.array_equal(a, act(obs))  # deterministic: no exploration noise
    row = evaluate_policy(act, eval_env.spec, eval_env, episodes=1, seed=3)
    assert 0.0 <= row["eval/success_rate"] <= 1.0 and 1 <= row["eval/length"] <= 300
