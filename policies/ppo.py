"""Proximal Policy Optimization (Schulman et al. 2017, clipped objective), one policy for the swarm.

Every UAV acts with the same stochastic actor on its own observation; the rollout pools all
active agents' steps. GAE(lambda) advantages, clipped surrogate, separate value network trained
with the same Adam optimiser. Continuous (Gaussian) or discrete (categorical / multi-discrete)
actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from flightsim.envs.api import BatchStep, SpaceSpec
from policies.base import check_discrete_ok, load_state, save_state
from policies.buffers import OnPolicyRollout, RolloutBatch, minibatches
from policies.config import check_rollout
from policies.networks import FlatParameters, actor_critic, std_stats


@dataclass
class Config:
    """PPO settings. Defaults: the paper's Table 2 (batch, gamma, clip, GAE lambda); the rest ours/SB3's."""

    rollout_size: int = 2048
    """Agent transitions per policy update (Table 2 'batch size' 2048); steps per copy = this / (B N)."""
    minibatch_size: int = 64
    """Agent transitions per gradient step."""
    n_epochs: int = 10
    """Passes over each rollout."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    gae_lambda: float = 0.95
    """GAE lambda (Table 2)."""
    clip_range: float = 0.2
    """Clip epsilon of the probability ratio (Table 2; the paper found 0.3 worse)."""
    ent_coef: float = 0.0
    """Entropy bonus weight (the paper's value was lost)."""
    vf_coef: float = 0.5
    """Value-loss weight."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    lr: float = 3e-4
    """Adam learning rate of actor and critic (the paper's was lost)."""
    anneal_lr: bool = False
    """Decay the learning rate linearly to 0 over the run's steps."""
    target_kl: float = 0.0
    """Stop an update's epochs early when the approximate KL exceeds this (0: never)."""
    normalize_advantage: bool = True
    """Standardise advantages per minibatch."""
    obs_norm: bool = False
    """Running observation normalisation (baked into the exported actor)."""
    scale_rewards: bool = False
    """Divide rewards by the running std of the discounted return."""
    log_std_init: float = 0.0
    """Initial log std of the Gaussian (continuous actions)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of actor and critic."""
    activation: str = "tanh"
    """'tanh', 'relu' or 'elu'."""
    num_envs: int = 1
    """Environment copies stepped together."""
    total_steps: int = 0
    """Run length in env steps, for ``anneal_lr`` (set by the training loop)."""

    def validate(self) -> None:
        check_rollout(self)
        if min(self.minibatch_size, self.n_epochs) < 1:
            raise ValueError("minibatch_size and n_epochs must be >= 1")
        if self.clip_range <= 0 or self.lr <= 0 or self.max_grad_norm <= 0:
            raise ValueError("clip_range, lr and max_grad_norm must be > 0")


class Agent:
    """PPO over a B x N swarm. Shapes: obs (B, N, obs_dim); actions (B, N, act_dim) or (B, N) int."""

    STATE = ("actor", "critic", "opt", "rollout", "gen", "steps", "updates")
    """Attributes saved in checkpoints."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "ppo", allowed=True)
        self.spec, self.cfg = spec, cfg
        torch.manual_seed(seed)
        self.actor, self.critic = actor_critic(spec, cfg)
        # one fused Adam step over all of actor and critic, held as one flat tensor (see FlatParameters)
        self.params = FlatParameters([self.actor, self.critic])
        self.opt = torch.optim.Adam([self.params.flat], lr=cfg.lr, eps=1e-5, fused=True)
        self.rollout = OnPolicyRollout(spec, num_envs, num_agents, cfg)
        self.gen = torch.Generator().manual_seed(seed + 2)  # action samples and minibatch shuffles
        self.steps = 0
        self.updates = 0

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        return self.rollout.act(self.actor, self.critic, obs, self.gen)

    def observe(
        self, obs: NDArray[np.float32], actions: NDArray[Any], step: BatchStep, next_obs: Any
    ) -> dict[str, float]:
        batch = self.rollout.observe(obs, actions, step, next_obs, self.critic)
        self.steps += obs.shape[0]
        return {} if batch is None else self.update(batch)

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        """Clipped-surrogate epochs over a finished rollout."""
        cfg = self.cfg
        obs, act, old_logp, advs, rets = batch
        if cfg.anneal_lr and cfg.total_steps > 0:
            for g in self.opt.param_groups:
                g["lr"] = cfg.lr * max(0.0, 1.0 - self.steps / cfg.total_steps)
        # per-minibatch statistics stay tensors until the end (one conversion instead of five per step);
        # summed in the same order as floats, so the logged means are the same numbers
        logs: list[list[torch.Tensor]] = []
        for _epoch in range(cfg.n_epochs):
            kl = torch.zeros(())
            for obs_mb, act_mb, old_logp_mb, adv_mb, ret_mb in minibatches(
                (obs, act, old_logp, advs, rets), cfg.minibatch_size, self.gen
            ):
                if cfg.normalize_advantage and adv_mb.shape[0] > 1:
                    adv_mb = (adv_mb - adv_mb.mean()) / (adv_mb.std() + 1e-8)
                logp, ent = self.actor.log_prob(obs_mb, act_mb)
                log_ratio = logp - old_logp_mb
                ratio = log_ratio.exp()
                pg_loss = -torch.min(
                    adv_mb * ratio, adv_mb * ratio.clamp(1 - cfg.clip_range, 1 + cfg.clip_range)
                ).mean()
                vf_loss = (self.critic(obs_mb) - ret_mb).square().mean()
                ent_mean = ent.mean()
                loss = pg_loss + cfg.vf_coef * vf_loss
                if cfg.ent_coef:
                    loss = loss - cfg.ent_coef * ent_mean
                self.params.optimize(self.opt, loss, cfg.max_grad_norm)
                with torch.no_grad():
                    kl = ((ratio - 1) - log_ratio).mean()
                    clipfrac = ((ratio - 1).abs() > cfg.clip_range).float().mean()
                logs.append([pg_loss.detach(), vf_loss.detach(), ent_mean.detach(), kl, clipfrac])
            if cfg.target_kl > 0 and kl.item() > 1.5 * cfg.target_kl:
                break
        stats = {"pg": 0.0, "vf": 0.0, "ent": 0.0, "kl": 0.0, "clipfrac": 0.0}
        count = len(logs)
        if logs:
            for row in torch.stack([t for r in logs for t in r]).view(count, 5).tolist():
                for key, v in zip(stats, row, strict=True):
                    stats[key] += v
        self.updates += 1
        c = max(count, 1)
        out = {
            "loss/policy": stats["pg"] / c,
            "loss/value": stats["vf"] / c,
            "loss/entropy": stats["ent"] / c,
            "train/approx_kl": stats["kl"] / c,
            "train/clip_fraction": stats["clipfrac"] / c,
        }
        return {**out, **std_stats(self.actor)}

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return save_state(self, self.STATE)

    def load_state_dict(self, s: dict[str, Any]) -> None:
        load_state(self, self.STATE, s)
