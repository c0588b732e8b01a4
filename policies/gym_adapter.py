"""B copies of a Gymnasium env as a :class:`flightsim.envs.api.BatchedEnv` with N = 1 agent.

Lets every algorithm be checked on tasks with known answers (``gym:Pendulum-v1``). Continuous
(Box) actions are exchanged in [-1, 1] and rescaled to the env's bounds here, as the swarm envs
expect; ``Discrete(n)`` becomes one component of n choices and ``MultiDiscrete`` with equal
sizes several. Observations are flattened to float32.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from flightsim.envs.api import BatchStep, SpaceSpec


class GymBatched:
    """``num_envs`` copies of ``gym.make(env_id)`` with SB3 VecEnv auto-reset semantics."""

    num_agents = 1

    def __init__(self, env_id: str, num_envs: int = 1, **make_kwargs: Any) -> None:
        self.env_id = env_id
        self.num_envs = num_envs
        self.envs = [gym.make(env_id, **make_kwargs) for _ in range(num_envs)]
        e = self.envs[0]
        obs_space, act_space = e.observation_space, e.action_space
        if not isinstance(obs_space, gym.spaces.Box):
            raise ValueError(f"gym:{env_id}: only Box observation spaces are supported, got {obs_space}")
        obs_dim = int(np.prod(obs_space.shape))
        if isinstance(act_space, gym.spaces.Box):
            self._low = act_space.low.astype(np.float64).ravel()
            self._high = act_space.high.astype(np.float64).ravel()
            if not (np.all(np.isfinite(self._low)) and np.all(np.isfinite(self._high))):
                raise ValueError(f"gym:{env_id}: unbounded Box actions are not supported")
            self.spec = SpaceSpec(env=f"gym:{env_id}", obs_dim=obs_dim, act_dim=int(self._low.size), discrete=False)
            self._kind = "box"
        elif isinstance(act_space, gym.spaces.Discrete):
            self.spec = SpaceSpec(
                env=f"gym:{env_id}", obs_dim=obs_dim, act_dim=1, discrete=True, n_choices=int(act_space.n)
            )
            self._kind = "discrete"
        elif isinstance(act_space, gym.spaces.MultiDiscrete) and len(set(act_space.nvec.ravel().tolist())) == 1:
            self.spec = SpaceSpec(
                env=f"gym:{env_id}",
                obs_dim=obs_dim,
                act_dim=int(act_space.nvec.size),
                discrete=True,
                n_choices=int(act_space.nvec.ravel()[0]),
            )
            self._kind = "multidiscrete"
        else:
            raise ValueError(f"gym:{env_id}: unsupported action space {act_space}")
        self._obs = np.zeros((num_envs, 1, obs_dim), np.float32)

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        """Reset every copy (copy i seeded ``seed + i``); obs (B, 1, obs_dim)."""
        for i, e in enumerate(self.envs):
            o, _ = e.reset(seed=None if seed is None else seed + i)
            if seed is not None:
                e.action_space.seed(seed + i)
            self._obs[i, 0] = np.asarray(o, np.float32).ravel()
        return self._obs.copy()

    def _to_gym(self, a: NDArray[Any]) -> Any:
        if self._kind == "box":
            a = np.clip(np.asarray(a, np.float64).ravel(), -1.0, 1.0)
            return (self._low + (a + 1.0) * 0.5 * (self._high - self._low)).astype(np.float32)
        if self._kind == "discrete":
            return int(np.asarray(a).ravel()[0])
        return np.asarray(a, np.int64).ravel()

    def step(self, actions: NDArray[Any]) -> BatchStep:
        """actions (B, 1, act_dim) float in [-1, 1], or (B, 1) / (B, 1, act_dim) int64."""
        b = self.num_envs
        rew = np.zeros((b, 1), np.float32)
        term = np.zeros((b, 1), bool)
        trunc = np.zeros((b, 1), bool)
        final: list[NDArray[np.float32] | None] = [None] * b
        for i, e in enumerate(self.envs):
            o, r, te, tr, _ = e.step(self._to_gym(actions[i]))
            o = np.asarray(o, np.float32).ravel()
            rew[i, 0], term[i, 0], trunc[i, 0] = r, te, tr
            if te or tr:
                final[i] = o[None, :].copy()
                o, _ = e.reset()
                o = np.asarray(o, np.float32).ravel()
            self._obs[i, 0] = o
        return BatchStep(
            obs=self._obs.copy(),
            rewards=rew,
            terminated=term,
            truncated=trunc,
            active=np.ones((b, 1), bool),
            info={"final_obs": final},
        )

    def close(self) -> None:
        for e in self.envs:
            e.close()
