"""Deep Deterministic Policy Gradient (Lillicrap et al. 2016), one policy for the swarm.

Every UAV acts with the same deterministic tanh actor on its own observation plus Gaussian
exploration noise; every active agent's transition goes into one shared replay buffer. One Q
critic; actor and critic have Polyak-averaged targets. Continuous actions only.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from flightsim.envs.api import BatchStep, SpaceSpec
from policies.base import check_discrete_ok, load_state, save_state
from policies.buffers import OffPolicyReplay
from policies.config import check_replay
from policies.networks import DeterministicActor, QEnsemble, frozen, optimize, set_requires_grad, soft_update


@dataclass
class Config:
    """DDPG settings. Defaults: the paper's Table 2 (buffer, batch, gamma, tau, noise); learning rates ours."""

    buffer_size: int = 100_000
    """Replay capacity in agent transitions (Table 2: 100,000)."""
    batch_size: int = 256
    """Agent transitions per gradient step (Table 2: 256)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    tau: float = 0.005
    """Target-network Polyak rate (Table 2)."""
    noise_std: float = 0.2
    """Std of the Gaussian exploration noise on actions in [-1, 1] (Table 2: 0.2)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (the paper's were lost; it found 1e-2 diverges, 1e-3 works)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic."""
    learning_starts: int = 1000
    """Env steps of uniform random actions before training starts."""
    train_freq: int = 1
    """Batched env steps between training phases."""
    gradient_steps: int = 1
    """Gradient steps per training phase."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critic."""
    num_envs: int = 1
    """Environment copies stepped together."""

    def validate(self) -> None:
        check_replay(self)
        if min(self.actor_lr, self.critic_lr) <= 0 or self.noise_std < 0:
            raise ValueError("learning rates must be > 0 and noise_std >= 0")


class Agent:
    """DDPG over a B x N swarm. Shapes: obs (B, N, obs_dim), actions (B, N, act_dim) in [-1, 1]."""

    STATE = ("actor", "actor_target", "critic", "critic_target", "actor_opt", "critic_opt")
    """Attributes saved in checkpoints (with the replay's buffer, RNG and counters)."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "ddpg", allowed=False)
        self.spec, self.cfg = spec, cfg
        torch.manual_seed(seed)
        od, ad = spec.obs_dim, spec.act_dim
        self.actor = DeterministicActor(od, ad, cfg.hidden)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic = QEnsemble(od + ad, cfg.hidden, k=1)
        self.critic_target = copy.deepcopy(self.critic)
        set_requires_grad(self.actor_target, False)
        set_requires_grad(self.critic_target, False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.replay = OffPolicyReplay(cfg, od, ad, seed)

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        return self.replay.act(
            obs, self.spec, lambda x: self.replay.noisy(self.actor.forward_numpy(x), self.cfg.noise_std)
        )

    def observe(
        self, obs: NDArray[np.float32], actions: NDArray[Any], step: BatchStep, next_obs: Any
    ) -> dict[str, float]:
        return self.replay.observe(obs, actions, step, next_obs, self.update)

    def update(self) -> dict[str, float]:
        """One gradient step of critic and actor, then the target updates."""
        cfg = self.cfg
        d = self.replay.buffer.sample(cfg.batch_size)
        obs = d["obs"]
        with torch.no_grad():
            q_next = self.critic_target(torch.cat([d["next_obs"], self.actor_target(d["next_obs"])], -1))[0]
            y = d["rew"] + cfg.gamma * (1.0 - d["term"]) * q_next
        q = self.critic(torch.cat([obs, d["act"]], -1))[0]
        critic_loss = (q - y).square().mean()
        optimize(self.critic_opt, critic_loss)

        with frozen(self.critic):  # the actor loss trains the actor only
            actor_loss = -self.critic(torch.cat([obs, self.actor(obs)], -1))[0].mean()
            optimize(self.actor_opt, actor_loss)

        soft_update(self.critic_target, self.critic, cfg.tau)
        soft_update(self.actor_target, self.actor, cfg.tau)
        return {"loss/critic": critic_loss.item(), "loss/actor": actor_loss.item()}

    def q_values(self, obs: NDArray[np.float32], act: NDArray[Any], active: NDArray[np.bool_]) -> NDArray[np.float32]:
        """The critic's Q of each agent's action: obs (B, N, obs_dim), act (B, N, act_dim) -> (B, N)
        (``active`` unused: each agent's value is its own; :mod:`policies.critic_check`)."""
        x = torch.cat([torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(act, dtype=torch.float32)], -1)
        with torch.no_grad():
            return np.asarray(self.critic(x.reshape(-1, x.shape[-1]))[0].reshape(obs.shape[:2]).numpy())

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return {**save_state(self, self.STATE), **self.replay.state_dict()}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        load_state(self, self.STATE, s)
        self.replay.load_state_dict(s)
