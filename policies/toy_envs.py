"""Tiny batched environments with known optima, for fast learning tests of every algorithm.

All implement :class:`flightsim.envs.api.BatchedEnv` (B copies x N agents, auto-reset).

* ``toy:bandit`` -- one-step continuous contextual bandit. obs x ~ U[-1, 1]^2, action a in
  [-1, 1]^2, reward -|a - 0.8 x|^2. Optimum 0; a uniform random policy scores about -1.09.
* ``toy:bandit-discrete`` -- one-step: obs is a one-hot of a state s in 0..3, reward 1 when the
  action equals s. Optimum 1, random 0.25.
* ``toy:signal`` -- cooperative speaker/listener pairs (N even). Episodes have two steps. The
  speaker sees a goal g ~ U[-1, 1]; the listener sees nothing at step 0 and, at step 1, the
  speaker's step-0 action (the message). Both get the shared reward -(a_listener - g)^2 at step 1.
  The speaker's own next observation does not depend on its message, so a critic of its own
  observation and action cannot tell good messages from bad ones; a centralised critic over the
  pair can. Optimum 0; a listener that ignores the message scores -1/3, a random one -2/3.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightsim.envs.api import BatchStep, SpaceSpec


class BanditEnv:
    """Continuous (or discrete) one-step contextual bandit; see the module docstring."""

    def __init__(self, num_envs: int = 1, num_agents: int = 1, discrete: bool = False) -> None:
        self.num_envs, self.num_agents, self.discrete = num_envs, num_agents, discrete
        if discrete:
            self.spec = SpaceSpec(env="toy:bandit-discrete", obs_dim=4, act_dim=1, discrete=True, n_choices=4)
        else:
            self.spec = SpaceSpec(env="toy:bandit", obs_dim=2, act_dim=2, discrete=False)
        self.rng = np.random.default_rng(0)
        self._state = np.zeros((num_envs, num_agents), np.int64)
        self._x = np.zeros((num_envs, num_agents, 2), np.float32)

    def _draw(self) -> NDArray[np.float32]:
        b, n = self.num_envs, self.num_agents
        if self.discrete:
            self._state = self.rng.integers(0, 4, (b, n))
            return np.eye(4, dtype=np.float32)[self._state]
        self._x = self.rng.uniform(-1, 1, (b, n, 2)).astype(np.float32)
        return self._x.copy()

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        return self._draw()

    def step(self, actions: NDArray[Any]) -> BatchStep:
        b, n = self.num_envs, self.num_agents
        if self.discrete:
            a = np.asarray(actions).reshape(b, n)
            rew = (a == self._state).astype(np.float32)
            last = np.eye(4, dtype=np.float32)[self._state]
        else:
            a = np.clip(np.asarray(actions, np.float32), -1, 1)
            rew = -np.square(a - 0.8 * self._x).sum(-1).astype(np.float32)
            last = self._x.copy()
        obs = self._draw()
        done = np.ones((b, n), bool)
        return BatchStep(obs, rew, done, np.zeros((b, n), bool), np.ones((b, n), bool), {"final_obs": last})

    def close(self) -> None:
        pass


class SignalEnv:
    """Speaker/listener pairs with a shared reward (N = 2, 4, 6, ...); see the module docstring."""

    def __init__(self, num_envs: int = 1, num_agents: int = 2) -> None:
        if num_agents < 2 or num_agents % 2:
            raise ValueError(f"toy:signal needs an even number of agents >= 2, got {num_agents}")
        self.num_envs, self.num_agents = num_envs, num_agents
        self.spec = SpaceSpec(
            env="toy:signal",
            obs_dim=4,
            act_dim=1,
            discrete=False,
            obs_names=("is_speaker", "is_listener", "value", "phase"),
            act_names=("out",),
        )
        self.rng = np.random.default_rng(0)
        self.goal = np.zeros((num_envs, num_agents // 2), np.float32)
        self.phase = 0
        self.msg = np.zeros_like(self.goal)

    def _obs(self) -> NDArray[np.float32]:
        b, n = self.num_envs, self.num_agents
        o = np.zeros((b, n, 4), np.float32)
        o[:, 0::2, 0] = 1.0
        o[:, 1::2, 1] = 1.0
        o[:, 0::2, 2] = self.goal
        o[:, 1::2, 2] = self.msg if self.phase == 1 else 0.0
        o[:, :, 3] = self.phase
        return o

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.goal = self.rng.uniform(-1, 1, self.goal.shape).astype(np.float32)
        self.phase = 0
        self.msg = np.zeros_like(self.goal)
        return self._obs()

    def step(self, actions: NDArray[Any]) -> BatchStep:
        b, n = self.num_envs, self.num_agents
        a = np.clip(np.asarray(actions, np.float32).reshape(b, n), -1, 1)
        off = np.zeros((b, n), bool)
        if self.phase == 0:
            self.msg = a[:, 0::2].copy()
            self.phase = 1
            return BatchStep(self._obs(), np.zeros((b, n), np.float32), off, off, ~off, {})
        r_pair = -np.square(a[:, 1::2] - self.goal)
        rew = np.repeat(r_pair, 2, axis=1).astype(np.float32)
        final = self._obs()
        obs = self.reset()
        return BatchStep(obs, rew, ~off, off, ~off, {"final_obs": final})

    def close(self) -> None:
        pass


TOY_ENVS = ("toy:bandit", "toy:bandit-discrete", "toy:signal")


def make_toy(name: str, num_envs: int, **options: Any) -> Any:
    """A toy env by name (``num_agents`` option for the agent count)."""
    n = int(options.pop("num_agents", 2 if name == "toy:signal" else 1))
    if options:
        raise ValueError(f"{name}: unknown options {sorted(options)}")
    if name == "toy:bandit":
        return BanditEnv(num_envs, n)
    if name == "toy:bandit-discrete":
        return BanditEnv(num_envs, n, discrete=True)
    if name == "toy:signal":
        return SignalEnv(num_envs, n)
    raise ValueError(f"unknown toy env {name!r}; expected one of: {', '.join(TOY_ENVS)}")
