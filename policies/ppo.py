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
from policies.base import check_discrete_ok, to_env_actions
from policies.buffers import OnPolicyRollout
from policies.networks import CategoricalActor, GaussianActor, VCritic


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
        if min(self.rollout_size, self.minibatch_size, self.n_epochs, self.num_envs) < 1:
            raise ValueError("rollout_size, minibatch_size, n_epochs and num_envs must be >= 1")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("gamma and gae_lambda must be in [0, 1]")
        if self.clip_range <= 0 or self.lr <= 0 or self.max_grad_norm <= 0:
            raise ValueError("clip_range, lr and max_grad_norm must be > 0")
        if self.activation not in ("tanh", "relu", "elu"):
            raise ValueError(f"activation must be 'tanh', 'relu' or 'elu', got {self.activation!r}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError("hidden needs at least one layer width >= 1")


class Agent:
    """PPO over a B x N swarm. Shapes: obs (B, N, obs_dim); actions (B, N, act_dim) or (B, N) int."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "ppo", allowed=True)
        self.spec, self.cfg, self.b, self.n = spec, cfg, num_envs, num_agents
        torch.manual_seed(seed)
        od, ad = spec.obs_dim, spec.act_dim
        self.actor: GaussianActor | CategoricalActor
        if spec.discrete:
            self.actor = CategoricalActor(od, ad, spec.n_choices, cfg.hidden, cfg.activation, cfg.obs_norm)
        else:
            self.actor = GaussianActor(od, ad, cfg.hidden, cfg.activation, cfg.log_std_init, cfg.obs_norm)
        self.critic = VCritic(od, cfg.hidden, cfg.activation, obs_norm=self.actor.norm)
        self.opt = torch.optim.Adam([*self.actor.parameters(), *self.critic.parameters()], lr=cfg.lr, eps=1e-5)
        self.t = max(1, cfg.rollout_size // (num_envs * num_agents))
        act_dtype = np.int64 if spec.discrete else np.float32
        self.rollout = OnPolicyRollout(self.t, num_envs, num_agents, od, (ad,), act_dtype, cfg.gamma, cfg.scale_rewards)
        self.gen = torch.Generator().manual_seed(seed + 2)
        self.steps = 0
        self.updates = 0
        self._pending: tuple[NDArray[Any], NDArray[Any]] | None = None

    def _values(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            return self.critic(torch.from_numpy(obs)).numpy()

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        b, n = obs.shape[:2]
        flat = torch.from_numpy(obs.reshape(b * n, -1))
        self.actor.norm.update(flat)
        with torch.no_grad():
            a, logp = self.actor.sample(flat, self.gen)
            v = self.critic(flat)
        self._pending = (logp.numpy().reshape(b, n), v.numpy().reshape(b, n))
        a_np = a.numpy()
        if not self.spec.discrete:
            self._raw = a_np.reshape(b, n, -1)  # the unclipped sample is what the log-prob is of
            a_np = np.clip(a_np, -1.0, 1.0)
        return to_env_actions(a_np, self.spec, b, n)

    def observe(
        self, obs: NDArray[np.float32], actions: NDArray[Any], step: BatchStep, next_obs: Any
    ) -> dict[str, float]:
        assert self._pending is not None, "act() must come before observe()"
        logp, values = self._pending
        stored = actions if self.spec.discrete else self._raw
        self.rollout.record(obs, stored, logp, values, step, next_obs, self._values)
        self.steps += obs.shape[0]
        if not self.rollout.buf.full:
            return {}
        b, n = obs.shape[:2]
        last_v = self._values(step.obs.reshape(b * n, -1)).reshape(b, n)
        return self.update(last_v)

    def update(self, last_values: NDArray[np.float32]) -> dict[str, float]:
        """Clipped-surrogate epochs over the full rollout; empties it."""
        cfg, buf = self.cfg, self.rollout.buf
        adv, ret = buf.finish(last_values, cfg.gamma, cfg.gae_lambda)
        m = buf.active
        obs = torch.from_numpy(buf.obs[m])
        act = torch.from_numpy(buf.actions[m])
        old_logp = torch.from_numpy(buf.logp[m])
        advs = torch.from_numpy(adv[m])
        rets = torch.from_numpy(ret[m])
        buf.ptr = 0
        if cfg.anneal_lr and cfg.total_steps > 0:
            for g in self.opt.param_groups:
                g["lr"] = cfg.lr * max(0.0, 1.0 - self.steps / cfg.total_steps)
        rows = obs.shape[0]
        params = [p for g in self.opt.param_groups for p in g["params"]]
        stats = {"pg": 0.0, "vf": 0.0, "ent": 0.0, "kl": 0.0, "clipfrac": 0.0}
        count = 0
        for _epoch in range(cfg.n_epochs):
            perm = torch.randperm(rows, generator=self.gen)
            kl_epoch = 0.0
            for start in range(0, rows, cfg.minibatch_size):
                idx = perm[start : start + cfg.minibatch_size]
                a_mb = adv_mb = advs[idx]
                if cfg.normalize_advantage and idx.numel() > 1:
                    adv_mb = (a_mb - a_mb.mean()) / (a_mb.std() + 1e-8)
                logp, ent = self.actor.log_prob(obs[idx], act[idx])
                log_ratio = logp - old_logp[idx]
                ratio = log_ratio.exp()
                pg_loss = -torch.min(
                    adv_mb * ratio, adv_mb * ratio.clamp(1 - cfg.clip_range, 1 + cfg.clip_range)
                ).mean()
                vf_loss = (self.critic(obs[idx]) - rets[idx]).square().mean()
                ent_mean = ent.mean()
                loss = pg_loss + cfg.vf_coef * vf_loss - cfg.ent_coef * ent_mean
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, cfg.max_grad_norm, foreach=True)
                self.opt.step()
                with torch.no_grad():
                    kl = ((ratio - 1) - log_ratio).mean().item()
                    stats["clipfrac"] += ((ratio - 1).abs() > cfg.clip_range).float().mean().item()
                stats["pg"] += pg_loss.item()
                stats["vf"] += vf_loss.item()
                stats["ent"] += ent_mean.item()
                stats["kl"] += kl
                kl_epoch = kl
                count += 1
            if cfg.target_kl > 0 and kl_epoch > 1.5 * cfg.target_kl:
                break
        self.updates += 1
        c = max(count, 1)
        out = {
            "loss/policy": stats["pg"] / c,
            "loss/value": stats["vf"] / c,
            "loss/entropy": stats["ent"] / c,
            "train/approx_kl": stats["kl"] / c,
            "train/clip_fraction": stats["clipfrac"] / c,
        }
        if isinstance(self.actor, GaussianActor):
            out["train/std"] = float(self.actor.log_std.detach().exp().mean())
        return out

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "opt": self.opt.state_dict(),
            "rollout": self.rollout.state_dict(),
            "gen": self.gen.get_state(),
            "steps": self.steps,
            "updates": self.updates,
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.actor.load_state_dict(s["actor"])
        self.critic.load_state_dict(s["critic"])
        self.opt.load_state_dict(s["opt"])
        self.rollout.load_state_dict(s["rollout"])
        self.gen.set_state(s["gen"])
        self.steps, self.updates = int(s["steps"]), int(s["updates"])
