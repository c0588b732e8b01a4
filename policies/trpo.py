"""Trust Region Policy Optimization (Schulman et al. 2015), one policy for the swarm.

Every UAV acts with the same stochastic actor; the rollout pools all active agents' steps.
The policy takes one natural-gradient step per rollout: conjugate gradient on Fisher-vector
products (Hessian of the mean KL), scaled to the KL radius ``max_kl``, then a backtracking line
search that keeps KL <= max_kl and improves the surrogate. The value network is fitted with
Adam minibatches. Continuous (Gaussian) or discrete (categorical / multi-discrete) actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from flightsim.envs.api import BatchStep, SpaceSpec
from policies.base import check_discrete_ok, to_env_actions
from policies.buffers import OnPolicyRollout
from policies.networks import CategoricalActor, GaussianActor, VCritic


@dataclass
class Config:
    """TRPO settings. Defaults: the paper's Table 2 (batch 5000, gamma, KL radius 0.01, GAE 0.97); rest ours."""

    rollout_size: int = 5000
    """Agent transitions per policy update (Table 2 'batch size' 5000)."""
    max_kl: float = 0.01
    """Trust-region radius: mean KL(old || new) per update (Table 2's 0.01)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    gae_lambda: float = 0.97
    """GAE lambda (Table 2)."""
    cg_iters: int = 15
    """Conjugate-gradient iterations."""
    cg_damping: float = 0.1
    """Damping added to the Fisher matrix."""
    backtrack_coef: float = 0.8
    """Step shrink factor of the line search."""
    backtrack_iters: int = 10
    """Line-search tries before the update is rejected."""
    critic_lr: float = 1e-3
    """Adam learning rate of the value network (the paper's was lost)."""
    n_critic_updates: int = 10
    """Passes of value regression over each rollout."""
    critic_minibatch_size: int = 128
    """Agent transitions per value gradient step."""
    normalize_advantage: bool = True
    """Standardise advantages over the rollout."""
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

    def validate(self) -> None:
        if min(self.rollout_size, self.cg_iters, self.n_critic_updates, self.critic_minibatch_size, self.num_envs) < 1:
            raise ValueError("rollout_size, cg_iters, n_critic_updates, critic_minibatch_size, num_envs must be >= 1")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("gamma and gae_lambda must be in [0, 1]")
        if self.max_kl <= 0 or self.critic_lr <= 0 or self.cg_damping < 0:
            raise ValueError("max_kl and critic_lr must be > 0, cg_damping >= 0")
        if not 0.0 < self.backtrack_coef < 1.0:
            raise ValueError("backtrack_coef must be in (0, 1)")
        if self.activation not in ("tanh", "relu", "elu"):
            raise ValueError(f"activation must be 'tanh', 'relu' or 'elu', got {self.activation!r}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError("hidden needs at least one layer width >= 1")


def conjugate_gradient(fvp: Any, b: Tensor, iters: int, tol: float = 1e-10) -> Tensor:
    """Solve F x = b for x with ``iters`` CG steps, F given as the product ``fvp(v)``."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    for _ in range(iters):
        fp = fvp(p)
        alpha = rr / (p @ fp + 1e-12)
        x += alpha * p
        r -= alpha * fp
        rr_new = r @ r
        if rr_new < tol:
            break
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


class Agent:
    """TRPO over a B x N swarm. Shapes: obs (B, N, obs_dim); actions (B, N, act_dim) or (B, N) int."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "trpo", allowed=True)
        self.spec, self.cfg = spec, cfg
        torch.manual_seed(seed)
        od, ad = spec.obs_dim, spec.act_dim
        self.actor: GaussianActor | CategoricalActor
        if spec.discrete:
            self.actor = CategoricalActor(od, ad, spec.n_choices, cfg.hidden, cfg.activation, cfg.obs_norm)
        else:
            self.actor = GaussianActor(od, ad, cfg.hidden, cfg.activation, cfg.log_std_init, cfg.obs_norm)
        self.critic = VCritic(od, cfg.hidden, cfg.activation, obs_norm=self.actor.norm)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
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
            self._raw = a_np.reshape(b, n, -1)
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

    def _kl(self, obs: Tensor, old: tuple[Tensor, ...]) -> Tensor:
        if isinstance(self.actor, GaussianActor):
            return self.actor.kl(obs, old[0], old[1])
        return self.actor.kl(obs, old[0])

    def update(self, last_values: NDArray[np.float32]) -> dict[str, float]:
        """One natural-gradient policy step with line search, then the value regression."""
        cfg, buf = self.cfg, self.rollout.buf
        adv_np, ret_np = buf.finish(last_values, cfg.gamma, cfg.gae_lambda)
        m = buf.active
        obs = torch.from_numpy(buf.obs[m])
        act = torch.from_numpy(buf.actions[m])
        old_logp = torch.from_numpy(buf.logp[m])
        adv = torch.from_numpy(adv_np[m])
        rets = torch.from_numpy(ret_np[m])
        buf.ptr = 0
        if cfg.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)

        params = [p for p in self.actor.parameters()]
        with torch.no_grad():
            if isinstance(self.actor, GaussianActor):
                mean, log_std = self.actor.dist_params(obs)
                old: tuple[Tensor, ...] = (mean.clone(), log_std.clone())
            else:
                old = (self.actor.logits(obs).clone(),)

        logp, _ = self.actor.log_prob(obs, act)
        surr = (torch.exp(logp - old_logp) * adv).mean()
        g = parameters_to_vector(torch.autograd.grad(surr, params))

        kl0 = self._kl(obs, old)
        grad_kl = parameters_to_vector(torch.autograd.grad(kl0, params, create_graph=True))

        def fvp(v: Tensor) -> Tensor:
            hv = torch.autograd.grad(grad_kl @ v, params, retain_graph=True)
            return parameters_to_vector(hv) + cfg.cg_damping * v

        step_dir = conjugate_gradient(fvp, g, cfg.cg_iters)
        shs = 0.5 * (step_dir @ fvp(step_dir))
        full_step = step_dir * torch.sqrt(2.0 * cfg.max_kl / (2.0 * shs + 1e-12))
        old_params = parameters_to_vector(params).detach()
        surr_old = surr.item()
        accepted, kl_new, surr_new, frac = False, 0.0, surr_old, 1.0
        with torch.no_grad():
            for _ in range(cfg.backtrack_iters):
                vector_to_parameters(old_params + frac * full_step, params)
                lp, _ = self.actor.log_prob(obs, act)
                surr_new = (torch.exp(lp - old_logp) * adv).mean().item()
                kl_new = self._kl(obs, old).item()
                if kl_new <= cfg.max_kl and surr_new > surr_old:
                    accepted = True
                    break
                frac *= cfg.backtrack_coef
            if not accepted:
                vector_to_parameters(old_params, params)

        # value regression
        rows = obs.shape[0]
        vf_total, vf_n = 0.0, 0
        for _ in range(cfg.n_critic_updates):
            perm = torch.randperm(rows, generator=self.gen)
            for start in range(0, rows, cfg.critic_minibatch_size):
                idx = perm[start : start + cfg.critic_minibatch_size]
                vf_loss = (self.critic(obs[idx]) - rets[idx]).square().mean()
                self.critic_opt.zero_grad(set_to_none=True)
                vf_loss.backward()
                self.critic_opt.step()
                vf_total += vf_loss.item()
                vf_n += 1
        self.updates += 1
        out = {
            "loss/policy": -surr_new if accepted else -surr_old,
            "loss/value": vf_total / max(vf_n, 1),
            "train/kl": kl_new if accepted else 0.0,
            "train/line_search_accepted": float(accepted),
            "train/step_fraction": frac if accepted else 0.0,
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
            "critic_opt": self.critic_opt.state_dict(),
            "rollout": self.rollout.state_dict(),
            "gen": self.gen.get_state(),
            "steps": self.steps,
            "updates": self.updates,
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.actor.load_state_dict(s["actor"])
        self.critic.load_state_dict(s["critic"])
        self.critic_opt.load_state_dict(s["critic_opt"])
        self.rollout.load_state_dict(s["rollout"])
        self.gen.set_state(s["gen"])
        self.steps, self.updates = int(s["steps"]), int(s["updates"])
