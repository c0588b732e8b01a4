"""Soft Actor-Critic (Haarnoja et al. 2018, with automatic entropy tuning), one policy for the swarm.

Every UAV acts with the same squashed-Gaussian actor on its own observation (decentralised
execution); every active agent's transition goes into one shared replay buffer. Twin Q critics
with Polyak-averaged targets; the temperature alpha is tuned towards a target entropy.
Continuous actions only (a discrete SAC variant is not implemented).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from flightsim.envs.api import BatchStep, SpaceSpec
from policies.base import check_discrete_ok, to_env_actions
from policies.buffers import ReplayBuffer
from policies.networks import QEnsemble, SquashedGaussianActor, set_requires_grad, soft_update


@dataclass
class Config:
    """SAC settings. Defaults: the paper's Table 2 (buffer, batch, gamma, tau); learning rates ours."""

    buffer_size: int = 20_480
    """Replay capacity in agent transitions (Table 2: 20,480)."""
    batch_size: int = 2048
    """Agent transitions per gradient step (Table 2: 2048)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    tau: float = 0.005
    """Target-network Polyak rate (Table 2)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor (the paper's values were lost; a lower actor rate as it says)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log(alpha)."""
    ent_coef: float = 1.0
    """Initial temperature alpha (the fixed one when ``autotune`` is false)."""
    autotune: bool = True
    """Tune alpha so that the policy entropy tracks ``-target_entropy_scale * act_dim``."""
    target_entropy_scale: float = 1.0
    """Target entropy per action dimension, negated."""
    learning_starts: int = 1000
    """Env steps of uniform random actions before training starts."""
    train_freq: int = 1
    """Batched env steps between training phases."""
    gradient_steps: int = 1
    """Gradient steps per training phase."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critics."""
    num_envs: int = 1
    """Environment copies stepped together."""

    def validate(self) -> None:
        if self.buffer_size < 1 or self.batch_size < 1:
            raise ValueError("buffer_size and batch_size must be >= 1")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError("gamma must be in [0, 1] and tau in (0, 1]")
        if min(self.actor_lr, self.critic_lr, self.alpha_lr, self.ent_coef) <= 0:
            raise ValueError("learning rates and ent_coef must be > 0")
        if self.train_freq < 1 or self.gradient_steps < 0 or self.learning_starts < 0 or self.num_envs < 1:
            raise ValueError("train_freq, num_envs >= 1; gradient_steps, learning_starts >= 0")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError("hidden needs at least one layer width >= 1")


class Agent:
    """SAC over a B x N swarm. Shapes: obs (B, N, obs_dim), actions (B, N, act_dim) in [-1, 1]."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "sac", allowed=False)
        self.spec, self.cfg, self.b, self.n = spec, cfg, num_envs, num_agents
        torch.manual_seed(seed)
        od, ad = spec.obs_dim, spec.act_dim
        self.actor = SquashedGaussianActor(od, ad, cfg.hidden)
        self.critic = QEnsemble(od + ad, cfg.hidden, k=2)
        self.critic_target = QEnsemble(od + ad, cfg.hidden, k=2)
        self.critic_target.load_state_dict(self.critic.state_dict())
        set_requires_grad(self.critic_target, False)
        self.log_alpha = torch.tensor(math.log(cfg.ent_coef), requires_grad=True)
        self.target_entropy = -cfg.target_entropy_scale * ad
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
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
        self.gen = torch.Generator().manual_seed(seed + 2)
        self.np_rng = np.random.default_rng(seed + 3)
        self.steps = 0  # env steps (B per batched step)
        self.calls = 0  # batched steps

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        b, n = obs.shape[:2]
        if self.steps < self.cfg.learning_starts:
            a = self.np_rng.uniform(-1.0, 1.0, (b * n, self.spec.act_dim))
        else:
            with torch.no_grad():
                a = self.actor.sample(torch.from_numpy(obs.reshape(b * n, -1)), self.gen)[0].numpy()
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
        """One gradient step of critics, actor and temperature on a sampled batch."""
        cfg = self.cfg
        d = self.buffer.sample(cfg.batch_size)
        obs, act = d["obs"], d["act"]
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            a2, logp2 = self.actor.sample(d["next_obs"], self.gen)
            q_next = self.critic_target(torch.cat([d["next_obs"], a2], -1)).min(0).values - alpha * logp2
            y = d["rew"] + cfg.gamma * (1.0 - d["term"]) * q_next
        q = self.critic(torch.cat([obs, act], -1))  # (2, batch)
        critic_loss = 0.5 * (q - y).square().mean(1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        # gradients through the critics' inputs only: their weights are not trained by this loss
        set_requires_grad(self.critic, False)
        a, logp = self.actor.sample(obs, self.gen)
        q_pi = self.critic(torch.cat([obs, a], -1)).min(0).values
        actor_loss = (alpha * logp - q_pi).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        set_requires_grad(self.critic, True)

        out = {"loss/critic": critic_loss.item(), "loss/actor": actor_loss.item(), "train/alpha": alpha.item()}
        if cfg.autotune:
            alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_opt.step()
            out["loss/alpha"] = alpha_loss.item()
        soft_update(self.critic_target, self.critic, cfg.tau)
        return out

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "buffer": self.buffer.state_dict(),
            "gen": self.gen.get_state(),
            "np_rng": self.np_rng.bit_generator.state,
            "steps": self.steps,
            "calls": self.calls,
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.actor.load_state_dict(s["actor"])
        self.critic.load_state_dict(s["critic"])
        self.critic_target.load_state_dict(s["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(s["log_alpha"])
        self.actor_opt.load_state_dict(s["actor_opt"])
        self.critic_opt.load_state_dict(s["critic_opt"])
        self.alpha_opt.load_state_dict(s["alpha_opt"])
        self.buffer.load_state_dict(s["buffer"])
        self.gen.set_state(s["gen"])
        self.np_rng.bit_generator.state = s["np_rng"]
        self.steps, self.calls = int(s["steps"]), int(s["calls"])
