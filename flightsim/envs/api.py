"""The batched array API shared by every environment and used by the training code.

A batched env steps B independent copies of an N-agent swarm at once. Shapes:
obs (B, N, obs_dim) float32; actions (B, N, act_dim) float32 in [-1, 1] (continuous) or
(B, N) int64 (discrete); rewards, terminated, truncated, active (B, N).

Semantics (as Stable-Baselines3's VecEnv): when every agent of copy b has ended, copy b resets
by itself within the same ``step`` call; the returned obs for b are the new episode's first
observations and the last observations of the ended episode are in ``info["final_obs"][b]``.
Agents that ended while others of their copy fly on stay in the arrays with ``active`` False,
reward 0 and frozen observations, so the arrays keep their shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class SpaceSpec:
    """What a policy must know to act in an environment (also written beside exported policies)."""

    env: str
    """Environment name ('p2d', 'course3d', or 'gym:<id>')."""
    obs_dim: int
    """Length of one agent's observation vector."""
    act_dim: int
    """Continuous: action vector length. Discrete: number of action components."""
    discrete: bool
    """True for discrete actions."""
    n_choices: int = 0
    """Discrete only: choices per action component (e.g. 3 for {-1, 0, +1})."""
    obs_names: tuple[str, ...] = ()
    """Name of each observation component, in order (for the exported spec)."""
    act_names: tuple[str, ...] = ()
    """Name of each action component."""


@dataclass(frozen=True)
class BatchStep:
    """What one batched step returns."""

    obs: NDArray[np.float32]
    rewards: NDArray[np.float32]
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]
    active: NDArray[np.bool_]
    """(B, N) agents that acted in this step (False for agents whose episode had already ended)."""
    info: dict[str, Any]


class BatchedEnv(Protocol):
    """B copies x N agents with arrays; see the module docstring."""

    num_envs: int
    num_agents: int
    spec: SpaceSpec

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        """Reset every copy; returns obs (B, N, obs_dim)."""
        ...

    def step(self, actions: NDArray[Any]) -> BatchStep:
        """Step every copy with actions (B, N, act_dim) or (B, N)."""
        ...

    def close(self) -> None: ...
