"""BenchMARL (and TorchRL) on our swarm envs: a BenchMARL task over ``flightsim.envs.make``.

    from benchmarl.algorithms import MaddpgConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from _benchmarl import SwarmTask          # bench/ on sys.path

    task = SwarmTask("p2d", {"scenario": "scenarios/p2d/map01_n6.toml"})
    exp = Experiment(task=task, algorithm_config=MaddpgConfig.get_from_yaml(),
                     model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                     seed=0, config=ExperimentConfig.get_from_yaml())
    exp.run()

The env goes to TorchRL's ``PettingZooWrapper`` (one group ``uav`` of every UAV slot) behind
SuperSuit's ``black_death_v3``: TorchRL refuses agents that leave a parallel env unless it masks
them, which BenchMARL does not read, so a UAV that reached its goal or crashed goes on as a zero
observation with zero reward, as for Stable-Baselines3 (docs/training.md). The infos hold numbers
only (``info["outcome"]`` codes): TorchRL makes a tensor of every info value.

:func:`policy_act` turns an experiment's policy into the ``act(obs) -> actions`` that
``policies.train.evaluate_policy`` scores, so a BenchMARL policy is judged by exactly our evaluation.
Used by bench/time_to_success.py (the MADDPG and MAPPO peers) and tests/test_peer_libraries.py.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
from benchmarl.environments.common import TaskClass
from benchmarl.experiment import Callback
from torchrl.data import Composite
from torchrl.envs import EnvBase
from torchrl.envs.libs.pettingzoo import PettingZooWrapper


class SwarmTask(TaskClass):  # type: ignore[misc]
    """A BenchMARL task: ``name`` the env (``p2d`` or ``course3d``), ``config`` the keyword arguments
    of ``flightsim.envs.make`` (``scenario``, ``worlds``, env options)."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:  # fmt: skip
        import supersuit as ss

        from flightsim import envs

        config = copy.deepcopy(self.config)

        def make() -> EnvBase:
            penv = envs.make(self.name, **config)
            return PettingZooWrapper(ss.black_death_v3(penv), categorical_actions=True, device=device,
                                     seed=seed, done_on_any=False, use_mask=False)  # fmt: skip

        return make

    def supports_continuous_actions(self) -> bool:
        return not self.config.get("discrete", False)

    def supports_discrete_actions(self) -> bool:
        return bool(self.config.get("discrete", False))

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        from flightsim import envs

        return int(envs.make(self.name, **self.config).max_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return dict(env.group_map)

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._only(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._only(env, "info")

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "uavswarm"

    def _only(self, env: EnvBase, key: str) -> Composite:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            for k in list(spec[group].keys()):
                if k != key:
                    del spec[group][k]
        return spec


def policy_act(policy: Any, group: str = "uav") -> Callable[[np.ndarray], np.ndarray]:
    """An experiment's policy as ``act((rows, obs_dim) float32) -> (rows, act_dim)``, deterministic.

    Rows are the UAVs of the evaluation env's copies in order (``evaluate_policy`` flattens (B, N));
    they are fed as one group of ``rows`` agents, which a parameter-shared actor takes whatever N.
    """
    import torch
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    def act(obs: np.ndarray) -> np.ndarray:
        td = TensorDict({group: TensorDict({"observation": torch.as_tensor(obs)}, batch_size=[obs.shape[0]])},
                        batch_size=[])  # fmt: skip
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = policy(td)
        return out.get((group, "action")).numpy()

    return act


class EvaluateEvery(Callback):  # type: ignore[misc]
    """Score the experiment's policy with ``policies.train.evaluate_policy`` every ``every`` frames
    (env steps summed over copies, as ours count), on a one-copy env of the same task, and print
    ``EVAL <wall s since setup> <success rate> <frames>`` (bench/time_to_success.py reads it).

    Plain data only: BenchMARL pickles its callbacks with the experiment's config."""

    def __init__(self, env_name: str, scenario: str, every: int, episodes: int, seed: int) -> None:
        super().__init__()
        self.env_name, self.scenario, self.every, self.episodes, self.seed = env_name, scenario, every, episodes, seed
        self.next_eval = every
        self.t0 = 0.0

    def on_setup(self) -> None:
        import time

        self.t0 = time.perf_counter()

    def on_batch_collected(self, batch: Any) -> None:
        import time

        from policies.train import evaluate_policy, make_env

        frames = int(self.experiment.total_frames)
        if frames < self.next_eval:
            return
        while self.next_eval <= frames:
            self.next_eval += self.every
        env = make_env(self.env_name, 1, self.scenario)
        row = evaluate_policy(policy_act(self.experiment.policy), env.spec, env, self.episodes, self.seed)
        t_s, success = time.perf_counter() - self.t0, float(row.get("eval/success_rate", 0.0))
        print(f"EVAL {t_s:.3f} {success:.6f} {frames}", flush=True)
