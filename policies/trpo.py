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
from torch.nn.utils import parameters_to_vector

from flightsim.envs.api import BatchStep, SpaceSpec
from policies.base import check_discrete_ok, load_state, save_state
from policies.buffers import OnPolicyRollout, RolloutBatch, minibatches
from policies.config import check_rollout
from policies.networks import FlatParameters, GaussianActor, actor_critic, std_stats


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
    ent_coef: float = 0.0
    """Entropy bonus in the surrogate the step maximises (0: the plain TRPO surrogate), as PPO's ent_coef."""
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
        check_rollout(self)
        if min(self.cg_iters, self.n_critic_updates, self.critic_minibatch_size) < 1:
            raise ValueError("cg_iters, n_critic_updates and critic_minibatch_size must be >= 1")
        if self.max_kl <= 0 or self.critic_lr <= 0 or self.cg_damping < 0:
            raise ValueError("max_kl and critic_lr must be > 0, cg_damping >= 0")
        if not 0.0 < self.backtrack_coef < 1.0:
            raise ValueError("backtrack_coef must be in (0, 1)")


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


@torch.no_grad()
def set_flat(params: list[nn.Parameter], flat: Tensor) -> None:
    """Copy the vector ``flat`` into ``params`` in place (``vector_to_parameters`` rebinds ``.data``,
    which would leave stale the numpy views that acting reads, see policies.networks)."""
    i = 0
    for p in params:
        p.copy_(flat[i : i + p.numel()].view_as(p))
        i += p.numel()


class Agent:
    """TRPO over a B x N swarm. Shapes: obs (B, N, obs_dim); actions (B, N, act_dim) or (B, N) int."""

    STATE = ("actor", "critic", "critic_opt", "rollout", "gen", "steps", "updates")
    """Attributes saved in checkpoints."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "trpo", allowed=True)
        self.spec, self.cfg = spec, cfg
        torch.manual_seed(seed)
        self.actor, self.critic = actor_critic(spec, cfg)
        self.critic_params = FlatParameters([self.critic])  # one fused Adam step (see FlatParameters)
        self.critic_opt = torch.optim.Adam([self.critic_params.flat], lr=cfg.critic_lr, fused=True)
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

    def _kl(self, obs: Tensor, old: tuple[Tensor, ...]) -> Tensor:
        if isinstance(self.actor, GaussianActor):
            return self.actor.kl(obs, old[0], old[1])
        return self.actor.kl(obs, old[0])

    def update(self, batch: RolloutBatch) -> dict[str, float]:
        """One natural-gradient policy step with line search on a finished rollout, then the value regression."""
        cfg = self.cfg
        obs, act, old_logp, adv, rets = batch
        if cfg.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)

        params = [p for p in self.actor.parameters()]
        with torch.no_grad():
            if isinstance(self.actor, GaussianActor):
                mean, log_std = self.actor.dist_params(obs)
                old: tuple[Tensor, ...] = (mean.clone(), log_std.clone())
            else:
                old = (self.actor.logits(obs).clone(),)

        logp, ent = self.actor.log_prob(obs, act)
        surr = (torch.exp(logp - old_logp) * adv).mean() + cfg.ent_coef * ent.mean()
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
                set_flat(params, old_params + frac * full_step)
                lp, ent_new = self.actor.log_prob(obs, act)
                surr_new = ((torch.exp(lp - old_logp) * adv).mean() + cfg.ent_coef * ent_new.mean()).item()
                kl_new = self._kl(obs, old).item()
                if kl_new <= cfg.max_kl and surr_new > surr_old:
                    accepted = True
                    break
                frac *= cfg.backtrack_coef
            if not accepted:
                set_flat(params, old_params)

        # value regression
        vf_losses = []
        for _ in range(cfg.n_critic_updates):
            for obs_mb, ret_mb in minibatches((obs, rets), cfg.critic_minibatch_size, self.gen):
                vf_loss = (self.critic(obs_mb) - ret_mb).square().mean()
                self.critic_params.optimize(self.critic_opt, vf_loss)
                vf_losses.append(vf_loss.detach())
        # converted once at the end, summed in order as floats (the same mean as per-step .item())
        vf_n = len(vf_losses)
        vf_total = sum(torch.stack(vf_losses).tolist()) if vf_losses else 0.0
        self.updates += 1
        out = {
            "loss/policy": -surr_new if accepted else -surr_old,
            "loss/value": vf_total / max(vf_n, 1),
            "train/kl": kl_new if accepted else 0.0,
            "train/line_search_accepted": float(accepted),
            "train/step_fraction": frac if accepted else 0.0,
        }
        return {**out, **std_stats(self.actor)}

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return save_state(self, self.STATE)

    def load_state_dict(self, s: dict[str, Any]) -> None:
        load_state(self, self.STATE, s)
