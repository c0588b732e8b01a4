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
from policies.base import check_discrete_ok, load_state, save_state
from policies.buffers import OffPolicyReplay
from policies.config import check_replay
from policies.networks import QEnsemble, SquashedGaussianActor, frozen, optimize, set_requires_grad, soft_update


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
        check_replay(self)
        if min(self.actor_lr, self.critic_lr, self.alpha_lr, self.ent_coef) <= 0:
            raise ValueError("learning rates and ent_coef must be > 0")


class Agent:
    """SAC over a B x N swarm. Shapes: obs (B, N, obs_dim), actions (B, N, act_dim) in [-1, 1]."""

    STATE = ("actor", "critic", "critic_target", "log_alpha", "actor_opt", "critic_opt", "gen")
    """Attributes saved in checkpoints (with the replay's buffer, RNG and counters)."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "sac", allowed=False)
        self.spec, self.cfg = spec, cfg
        torch.manual_seed(seed)
        od, ad = spec.obs_dim, spec.act_dim
        self.actor = SquashedGaussianActor(od, ad, cfg.hidden)
        self.critic = QEnsemble(od + ad, cfg.hidden, k=2)
        self.critic_target = QEnsemble(od + ad, cfg.hidden, k=2)
        self.critic_target.load_state_dict(self.critic.state_dict())
        set_requires_grad(self.critic_target, False)
        self.log_alpha = torch.tensor(math.log(cfg.ent_coef), requires_grad=True)
        self.target_entropy = -cfg.target_entropy_scale * ad
        # log(alpha) is a second parameter group of the actor's optimiser: its loss is backpropagated
        # with the actor's (the two share no parameters), and one fused step updates both
        groups: list[dict[str, Any]] = [
            {"params": list(self.actor.parameters())},
            {"params": [self.log_alpha], "lr": cfg.alpha_lr},
        ]
        self.actor_opt = torch.optim.Adam(groups, lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.replay = OffPolicyReplay(cfg, od, ad, seed)
        self.gen = torch.Generator().manual_seed(seed + 2)  # action and target-action samples

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        return self.replay.act(obs, self.spec, lambda x: self.actor.sample_action_numpy(x, self.gen))

    def observe(
        self, obs: NDArray[np.float32], actions: NDArray[Any], step: BatchStep, next_obs: Any
    ) -> dict[str, float]:
        return self.replay.observe(obs, actions, step, next_obs, self.update)

    def update(self) -> dict[str, float]:
        """One gradient step of critics, actor and temperature on a sampled batch."""
        cfg = self.cfg
        d = self.replay.buffer.sample(cfg.batch_size)
        obs, act = d["obs"], d["act"]
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            a2, logp2 = self.actor.sample(d["next_obs"], self.gen)
            q_next = self.critic_target(torch.cat([d["next_obs"], a2], -1)).min(0).values - alpha * logp2
            y = d["rew"] + cfg.gamma * (1.0 - d["term"]) * q_next
        q = self.critic(torch.cat([obs, act], -1))  # (2, batch)
        critic_loss = 0.5 * (q - y).square().mean(1).sum()
        optimize(self.critic_opt, critic_loss)

        # gradients through the critics' inputs only: their weights are not trained by this loss
        with frozen(self.critic):
            a, logp = self.actor.sample(obs, self.gen)
            q_pi = self.critic(torch.cat([obs, a], -1)).min(0).values
            actor_loss = (alpha * logp - q_pi).mean()
            out = {"loss/critic": critic_loss.item(), "loss/actor": actor_loss.item(), "train/alpha": alpha.item()}
            loss = actor_loss
            if cfg.autotune:
                # the temperature's loss: alpha is a constant in the actor's, logp one in this
                alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
                out["loss/alpha"] = alpha_loss.item()
                loss = actor_loss + alpha_loss
            optimize(self.actor_opt, loss)
        soft_update(self.critic_target, self.critic, cfg.tau)
        return out

    def q_values(self, obs: NDArray[np.float32], act: NDArray[Any], active: NDArray[np.bool_]) -> NDArray[np.float32]:
        """The twin critics' smaller Q of each agent's action (what the actor maximises): obs (B, N,
        obs_dim), act (B, N, act_dim) -> (B, N); a soft value, entropy bonus included
        (:mod:`policies.critic_check`; ``active`` unused)."""
        x = torch.cat([torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(act, dtype=torch.float32)], -1)
        with torch.no_grad():
            q = self.critic(x.reshape(-1, x.shape[-1])).min(0).values
        return np.asarray(q.reshape(obs.shape[:2]).numpy())

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return {**save_state(self, self.STATE), **self.replay.state_dict()}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        load_state(self, self.STATE, s)
        self.replay.load_state_dict(s)
