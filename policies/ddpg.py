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
from policies.base import check_discrete_ok, to_env_actions
from policies.buffers import ReplayBuffer
from policies.networks import DeterministicActor, QEnsemble, set_requires_grad, soft_update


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
        if self.buffer_size < 1 or self.batch_size < 1:
            raise ValueError("buffer_size and batch_size must be >= 1")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError("gamma must be in [0, 1] and tau in (0, 1]")
        if min(self.actor_lr, self.critic_lr) <= 0 or self.noise_std < 0:
            raise ValueError("learning rates must be > 0 and noise_std >= 0")
        if self.train_freq < 1 or self.gradient_steps < 0 or self.learning_starts < 0 or self.num_envs < 1:
            raise ValueError("train_freq, num_envs >= 1; gradient_steps, learning_starts >= 0")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError("hidden needs at least one layer width >= 1")


class Agent:
    """DDPG over a B x N swarm. Shapes: obs (B, N, obs_dim), actions (B, N, act_dim) in [-1, 1]."""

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
        self.buffer = ReplayBuffer(
            cfg.buffer_size,
            {
                "obs": ((od,), torch.float32),
                "act": ((ad,), torch.float32),
                "rew": ((), torch.float32),
                "next_obs": ((od,), torch.float32),
                "term": ((), torch.float32),
            },
            seed=seed + 1,
        )
        self.np_rng = np.random.default_rng(seed + 3)
        self.steps = 0
        self.calls = 0

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        b, n = obs.shape[:2]
        shape = (b * n, self.spec.act_dim)
        if self.steps < self.cfg.learning_starts:
            a = self.np_rng.uniform(-1.0, 1.0, shape)
        else:
            with torch.no_grad():
                a = self.actor(torch.from_numpy(obs.reshape(b * n, -1))).numpy()
            a = np.clip(a + self.cfg.noise_std * self.np_rng.standard_normal(shape), -1.0, 1.0)
        return to_env_actions(a, self.spec, b, n)

    def observe(
        self, obs: NDArray[np.float32], actions: NDArray[Any], step: BatchStep, next_obs: Any
    ) -> dict[str, float]:
        m = step.active
        self.buffer.add(
            obs=obs[m],
            act=actions[m],
            rew=step.rewards[m],
            next_obs=next_obs[m],
            term=step.terminated[m].astype(np.float32),
        )
        self.steps += obs.shape[0]
        self.calls += 1
        if self.steps < self.cfg.learning_starts or self.calls % self.cfg.train_freq:
            return {}
        out: dict[str, float] = {}
        for _ in range(self.cfg.gradient_steps):
            out = self.update()
        return out

    def update(self) -> dict[str, float]:
        """One gradient step of critic and actor, then the target updates."""
        cfg = self.cfg
        d = self.buffer.sample(cfg.batch_size)
        obs = d["obs"]
        with torch.no_grad():
            q_next = self.critic_target(torch.cat([d["next_obs"], self.actor_target(d["next_obs"])], -1))[0]
            y = d["rew"] + cfg.gamma * (1.0 - d["term"]) * q_next
        q = self.critic(torch.cat([obs, d["act"]], -1))[0]
        critic_loss = (q - y).square().mean()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        set_requires_grad(self.critic, False)  # the actor loss trains the actor only
        actor_loss = -self.critic(torch.cat([obs, self.actor(obs)], -1))[0].mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        set_requires_grad(self.critic, True)

        soft_update(self.critic_target, self.critic, cfg.tau)
        soft_update(self.actor_target, self.actor, cfg.tau)
        return {"loss/critic": critic_loss.item(), "loss/actor": actor_loss.item()}

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "buffer": self.buffer.state_dict(),
            "np_rng": self.np_rng.bit_generator.state,
            "steps": self.steps,
            "calls": self.calls,
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        for name in ("actor", "actor_target", "critic", "critic_target", "actor_opt", "critic_opt", "buffer"):
            getattr(self, name).load_state_dict(s[name])
        self.np_rng.bit_generator.state = s["np_rng"]
        self.steps, self.calls = int(s["steps"]), int(s["calls"])
