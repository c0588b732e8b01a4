"""Multi-Agent DDPG (Lowe et al. 2017): decentralised actors, a centralised critic (CTDE).

Execution is decentralised: each UAV's action comes from the actor applied to its own
observation only (one actor shared by the homogeneous swarm, so the exported policy flies any
swarm size). Training is centralised: the critic sees every agent's observation and action,
concatenated in agent order, and outputs one Q value per agent: Q(o_1..o_N, a_1..a_N) -> (N,).
Agent i's actor gradient comes from Q_i with a_i = mu(o_i) and the other agents' actions as
stored (``actor_update = "per_agent"``, the paper's form, batched as N critic passes), or with
every action from the current actor (``"joint"``, one pass; cheaper for large swarms).

The critic's input size is N (obs_dim + act_dim), so a trained run is for one swarm size; train
and evaluate one run per size (6, 10 and 20 UAVs in the study). Continuous actions only.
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
    """MADDPG settings. Defaults: the paper's Table 2 (buffer, batch, gamma, tau, noise); learning rates ours."""

    buffer_size: int = 1_000_000
    """Replay capacity in joint (whole-swarm) transitions (Table 2: 1,000,000)."""
    batch_size: int = 1024
    """Joint transitions per gradient step (Table 2: 1024)."""
    gamma: float = 0.95
    """Discount factor (Table 2: 0.95)."""
    tau: float = 0.01
    """Target-network Polyak rate (Table 2: 0.01)."""
    noise_std: float = 0.2
    """Std of the Gaussian exploration noise per agent (Table 2: 0.2)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (the paper's were lost)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the centralised critic."""
    learning_starts: int = 1000
    """Env steps of uniform random actions before training starts."""
    train_freq: int = 1
    """Batched env steps between training phases."""
    gradient_steps: int = 1
    """Gradient steps per training phase."""
    actor_update: str = "per_agent"
    """'per_agent' (Q_i with only a_i from the actor) or 'joint' (all actions from the actor)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the actor and the critic."""
    num_envs: int = 1
    """Environment copies stepped together."""

    def validate(self) -> None:
        check_replay(self)
        if min(self.actor_lr, self.critic_lr) <= 0 or self.noise_std < 0:
            raise ValueError("learning rates must be > 0 and noise_std >= 0")
        if self.actor_update not in ("per_agent", "joint"):
            raise ValueError(f"actor_update must be 'per_agent' or 'joint', got {self.actor_update!r}")


class Agent:
    """MADDPG over a B x N swarm. Shapes: obs (B, N, obs_dim), actions (B, N, act_dim) in [-1, 1]."""

    STATE = ("actor", "actor_target", "critic", "critic_target", "actor_opt", "critic_opt")
    """Attributes saved in checkpoints (with the replay's buffer, RNG and counters)."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "maddpg", allowed=False)
        self.spec, self.cfg, self.n = spec, cfg, num_agents
        torch.manual_seed(seed)
        od, ad, n = spec.obs_dim, spec.act_dim, num_agents
        self.actor = DeterministicActor(od, ad, cfg.hidden)
        self.actor_target = copy.deepcopy(self.actor)
        # one critic network with N outputs: head i is Q_i
        self.critic = QEnsemble(n * (od + ad), cfg.hidden, k=1, out_dim=n)
        self.critic_target = copy.deepcopy(self.critic)
        set_requires_grad(self.actor_target, False)
        set_requires_grad(self.critic_target, False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.replay = OffPolicyReplay(cfg, od, ad, seed, joint_agents=n)  # joint transitions

    def _q(self, critic: nn.Module, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Centralised Q: obs (M, N, od), act (M, N, ad) -> (M, N)."""
        m = obs.shape[0]
        out: torch.Tensor = critic(torch.cat([obs.reshape(m, -1), act.reshape(m, -1)], -1))
        return out.squeeze(0).reshape(m, self.n)

    def act(self, obs: NDArray[np.float32], active: NDArray[np.bool_]) -> NDArray[Any]:
        return self.replay.act(
            obs, self.spec, lambda x: self.replay.noisy(self.actor.forward_numpy(x), self.cfg.noise_std)
        )

    def observe(
        self, obs: NDArray[np.float32], actions: NDArray[Any], step: BatchStep, next_obs: Any
    ) -> dict[str, float]:
        return self.replay.observe(obs, actions, step, next_obs, self.update)

    def update(self) -> dict[str, float]:
        """One gradient step of the centralised critic and the shared actor, then the targets."""
        cfg, n = self.cfg, self.n
        d = self.replay.buffer.sample(cfg.batch_size)
        obs, act, mask = d["obs"], d["act"], d["active"]
        bs = obs.shape[0]
        denom = mask.sum().clamp_min(1.0)
        with torch.no_grad():
            nxt = d["next_obs"]
            a2 = self.actor_target(nxt.reshape(bs * n, -1)).reshape(bs, n, -1)
            y = d["rew"] + cfg.gamma * (1.0 - d["term"]) * self._q(self.critic_target, nxt, a2)
        q = self._q(self.critic, obs, act)
        critic_loss = ((q - y).square() * mask).sum() / denom
        optimize(self.critic_opt, critic_loss)

        with frozen(self.critic):
            a_pi = self.actor(obs.reshape(bs * n, -1)).reshape(bs, n, -1)
            if cfg.actor_update == "joint":
                q_pi = self._q(self.critic, obs, a_pi)  # (bs, N)
            else:
                # copy i of the joint action has agent i's action from the actor, the rest as stored
                eye = torch.eye(n).view(n, 1, n, 1)
                joint = eye * a_pi.unsqueeze(0) + (1.0 - eye) * act.unsqueeze(0)  # (N, bs, N, ad)
                obs_n = obs.unsqueeze(0).expand(n, *obs.shape).reshape(n * bs, n, -1)
                q_all = self._q(self.critic, obs_n, joint.reshape(n * bs, n, -1))
                q_pi = q_all.view(n, bs, n).diagonal(dim1=0, dim2=2)  # (bs, N): copy i, head i
            actor_loss = -(q_pi * mask).sum() / denom
            optimize(self.actor_opt, actor_loss)

        soft_update(self.critic_target, self.critic, cfg.tau)
        soft_update(self.actor_target, self.actor, cfg.tau)
        return {"loss/critic": critic_loss.item(), "loss/actor": actor_loss.item()}

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return {**save_state(self, self.STATE), **self.replay.state_dict()}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        load_state(self, self.STATE, s)
        self.replay.load_state_dict(s)
