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
from policies.base import check_discrete_ok, to_env_actions
from policies.buffers import ReplayBuffer
from policies.networks import DeterministicActor, QEnsemble, set_requires_grad, soft_update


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
        if self.buffer_size < 1 or self.batch_size < 1:
            raise ValueError("buffer_size and batch_size must be >= 1")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError("gamma must be in [0, 1] and tau in (0, 1]")
        if min(self.actor_lr, self.critic_lr) <= 0 or self.noise_std < 0:
            raise ValueError("learning rates must be > 0 and noise_std >= 0")
        if self.actor_update not in ("per_agent", "joint"):
            raise ValueError(f"actor_update must be 'per_agent' or 'joint', got {self.actor_update!r}")
        if self.train_freq < 1 or self.gradient_steps < 0 or self.learning_starts < 0 or self.num_envs < 1:
            raise ValueError("train_freq, num_envs >= 1; gradient_steps, learning_starts >= 0")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError("hidden needs at least one layer width >= 1")


class Agent:
    """MADDPG over a B x N swarm. Shapes: obs (B, N, obs_dim), actions (B, N, act_dim) in [-1, 1]."""

    def __init__(self, spec: SpaceSpec, num_envs: int, num_agents: int, cfg: Config, seed: int = 0) -> None:
        check_discrete_ok(spec, "maddpg", allowed=False)
        self.spec, self.cfg, self.n = spec, cfg, num_agents
        torch.manual_seed(seed)
        od, ad, n = spec.obs_dim, spec.act_dim, num_agents
        self.actor = DeterministicActor(od, ad, cfg.hidden)
        self.actor_target = copy.deepcopy(self.actor)
        # one critic network with N outputs: head i is Q_i
        self.critic = QEnsemble(n * (od + ad), cfg.hidden, k=1)
        self.critic.weights[-1] = nn.Parameter(self.critic.weights[-1].detach().repeat(1, 1, n))
        self.critic.biases[-1] = nn.Parameter(self.critic.biases[-1].detach().repeat(1, 1, n))
        self.critic_target = copy.deepcopy(self.critic)
        set_requires_grad(self.actor_target, False)
        set_requires_grad(self.critic_target, False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.buffer = ReplayBuffer(
            cfg.buffer_size,
            {
                "obs": ((n, od), torch.float32),
                "act": ((n, ad), torch.float32),
                "rew": ((n,), torch.float32),
                "next_obs": ((n, od), torch.float32),
                "term": ((n,), torch.float32),
                "active": ((n,), torch.float32),
            },
            seed=seed + 1,
        )
        self.np_rng = np.random.default_rng(seed + 3)
        self.steps = 0
        self.calls = 0

    def _q(self, critic: nn.Module, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Centralised Q: obs (M, N, od), act (M, N, ad) -> (M, N)."""
        m = obs.shape[0]
        out: torch.Tensor = critic(torch.cat([obs.reshape(m, -1), act.reshape(m, -1)], -1))
        return out.squeeze(0).reshape(m, self.n)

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
        keep = step.active.any(axis=1)  # joint transitions of copies with anyone flying
        self.buffer.add(
            obs=obs[keep],
            act=actions[keep],
            rew=step.rewards[keep],
            next_obs=next_obs[keep],
            term=step.terminated[keep].astype(np.float32),
            active=step.active[keep].astype(np.float32),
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
        """One gradient step of the centralised critic and the shared actor, then the targets."""
        cfg, n = self.cfg, self.n
        d = self.buffer.sample(cfg.batch_size)
        obs, act, mask = d["obs"], d["act"], d["active"]
        bs = obs.shape[0]
        denom = mask.sum().clamp_min(1.0)
        with torch.no_grad():
            nxt = d["next_obs"]
            a2 = self.actor_target(nxt.reshape(bs * n, -1)).reshape(bs, n, -1)
            y = d["rew"] + cfg.gamma * (1.0 - d["term"]) * self._q(self.critic_target, nxt, a2)
        q = self._q(self.critic, obs, act)
        critic_loss = ((q - y).square() * mask).sum() / denom
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        set_requires_grad(self.critic, False)
        a_pi = self.actor(obs.reshape(bs * n, -1)).reshape(bs, n, -1)
        if cfg.actor_update == "joint":
            q_pi = self._q(self.critic, obs, a_pi)  # (bs, N)
        else:
            # copy i of the joint action has agent i's action from the actor, the rest as stored
            eye = torch.eye(n).view(n, 1, n, 1)
            joint = eye * a_pi.unsqueeze(0) + (1.0 - eye) * act.unsqueeze(0)  # (N, bs, N, ad)
            q_all = self._q(
                self.critic, obs.unsqueeze(0).expand(n, *obs.shape).reshape(n * bs, n, -1), joint.reshape(n * bs, n, -1)
            )
            q_pi = q_all.view(n, bs, n).diagonal(dim1=0, dim2=2)  # (bs, N): copy i, head i
        actor_loss = -(q_pi * mask).sum() / denom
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
