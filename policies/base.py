"""What the training loop needs from an algorithm (a Protocol, not a base class), and small helpers.

Every algorithm module (``ddpg``, ``sac``, ``ppo``, ``trpo``, ``maddpg``) defines a ``Config``
dataclass and an agent class ``Agent(spec, num_envs, num_agents, cfg, seed)`` with these methods.
Steps are counted as SB3 does: one batched ``env.step`` adds ``num_envs`` steps (each of which
carries ``num_agents`` agent transitions).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from torch import nn

from flightsim.envs.api import BatchStep, SpaceSpec


class Agent(Protocol):
    spec: SpaceSpec
    cfg: Any

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        """Exploration actions for obs (B, N, obs_dim), in the env's format."""
        ...

    def observe(
        self, obs: NDArray[np.float32], actions: NDArray[Any], step: BatchStep, next_obs: Any
    ) -> dict[str, float]:
        """Record the transition (obs, actions) -> step (``next_obs`` (B, N, obs_dim) the true next obs,
        final obs for copies that reset); train when due. Returns losses ({} when no update ran)."""
        ...

    def export_module(self) -> nn.Module:
        """The deterministic actor: obs (M, obs_dim) float32 -> action (M, act_dim) (float32 or int64)."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


ALGOS = ("ddpg", "sac", "ppo", "trpo", "maddpg")


def algo_module(name: str) -> Any:
    """The module of algorithm ``name`` (imports torch)."""
    import importlib

    if name not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}; expected one of: {', '.join(ALGOS)}")
    return importlib.import_module(f"policies.{name}")


def to_env_actions(actions: NDArray[Any], spec: SpaceSpec, b: int, n: int) -> NDArray[Any]:
    """Flat (B*N, act_dim) actions -> the env's shape: (B, N, act_dim) float32, or (B, N) int64 when
    discrete with one component ((B, N, act_dim) int64 with several)."""
    if spec.discrete:
        a = actions.astype(np.int64).reshape(b, n, spec.act_dim)
        return a[..., 0] if spec.act_dim == 1 else a
    return actions.astype(np.float32).reshape(b, n, spec.act_dim)


def from_env_actions(actions: NDArray[Any], spec: SpaceSpec) -> NDArray[Any]:
    """The env-shaped actions back to (B, N, act_dim)."""
    a = np.asarray(actions)
    if spec.discrete and a.ndim == 2:
        a = a[..., None]
    return a


def rng_state() -> dict[str, Any]:
    """The global torch RNG state (for checkpoints)."""
    import torch

    return {"torch": torch.get_rng_state()}


def check_discrete_ok(spec: SpaceSpec, algo: str, allowed: bool) -> None:
    if spec.discrete and not allowed:
        raise ValueError(
            f"{algo} needs continuous actions but {spec.env} has discrete ones; use ppo or trpo "
            "(or a continuous-action variant of the environment)"
        )
    if spec.discrete and spec.n_choices < 2:
        raise ValueError(f"{spec.env}: discrete actions need n_choices >= 2, got {spec.n_choices}")


def save_state(owner: object, names: Sequence[str]) -> dict[str, Any]:
    """``{name: state of owner.<name>}`` for a checkpoint.

    Modules, optimisers and buffers give their ``state_dict()``, tensors a detached clone, torch
    generators ``get_state()``, numpy generators their bit-generator state, ints themselves.
    """
    import torch

    out: dict[str, Any] = {}
    for name in names:
        obj = getattr(owner, name)
        if isinstance(obj, torch.Generator):
            out[name] = obj.get_state()
        elif isinstance(obj, np.random.Generator):
            out[name] = obj.bit_generator.state
        elif isinstance(obj, torch.Tensor):
            out[name] = obj.detach().clone()
        elif isinstance(obj, int):
            out[name] = obj
        else:
            out[name] = obj.state_dict()
    return out


def load_state(owner: object, names: Sequence[str], state: dict[str, Any]) -> None:
    """Restore what :func:`save_state` saved, in place (ints are set, tensors copied into)."""
    import torch

    for name in names:
        obj, value = getattr(owner, name), state[name]
        if isinstance(obj, torch.Generator):
            obj.set_state(value)
        elif isinstance(obj, np.random.Generator):
            obj.bit_generator.state = value
        elif isinstance(obj, torch.Tensor):
            with torch.no_grad():
                obj.copy_(value)
        elif isinstance(obj, int):
            setattr(owner, name, int(value))
        else:
            obj.load_state_dict(value)
