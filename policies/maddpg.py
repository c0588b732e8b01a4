"""Multi-Agent DDPG (Lowe et al. 2017): decentralised actors, a centralised critic (CTDE).

Execution is decentralised: each UAV's action comes from the actor applied to its own
observation only (one actor shared by the homogeneous swarm, so the exported policy flies any
swarm size). Training is centralised: the critic sees every agent's observation and action,
and gives one Q value per agent, Q_i(o_1..o_N, a_1..a_N). Two forms (``critic``):

- ``"heads"``: one network over the joint input in agent order with N outputs, head i = Q_i.
- ``"shared"``: one network with one output, applied per agent to the joint input rotated so
  that agent i's own observation and action come first (then i+1, ..., i-1):
  Q_i = Q(o_i, o_i+1, ..., a_i, a_i+1, ...). Every agent's row trains the same weights (as the
  parameter-shared actor is trained), so each joint sample gives N targets to one function
  instead of one target to each of N heads. On P2D Map 1 (6 UAVs) it reached 0.6 success at 100k
  env steps, where the heads form (batch 256, joint actor update) was at 0 with 80% collisions.
- ``"pooled"``: :class:`policies.networks.PooledQ`, Q_i = head(o_i, a_i, mean over the other agents
  present of enc(o_j, a_j)): one function for any swarm size (agents absent from a world or ended
  are masked out of the pool), at a cost linear in N. One run trains on procedural worlds of 6 to
  20 UAVs, as the parameter-shared algorithms do.

Agent i's actor gradient comes from Q_i with a_i = mu(o_i) and the other agents' actions as
stored (``actor_update = "per_agent"``, the paper's form), or with every action from the current
actor (``"joint"``). With ``"heads"`` the per-agent form costs N critic passes, with ``"shared"``
one (agent i's own action is slot 0 of its own row).

With ``heads`` and ``shared`` the critic's input size is N (obs_dim + act_dim), so a run is for one
swarm size: train one run per size (6, 10 and 20 UAVs in the study); ``pooled`` takes any. Continuous
actions only.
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
from policies.networks import (
    DeterministicActor,
    PooledQ,
    QEnsemble,
    frozen,
    optimize,
    set_requires_grad,
    soft_update,
)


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
    critic: str = "heads"
    """'heads' (one output per agent over the joint input in agent order), 'shared' (one output,
    the joint input rotated to put each agent first) or 'pooled' (own input plus the mean of the
    others' embeddings: any swarm size); see the module docstring."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the actor and the critic."""
    num_envs: int = 1
    """Environment copies stepped together."""
    grad_clip: float = 0.0
    """Global gradient-norm clip of the actor's and the critic's steps (0: none; the authors' code,
    openai/maddpg, clips both at 0.5)."""
    actor_reg: float = 0.0
    """Weight of the mean squared pre-tanh action in the actor's loss, which keeps the actor off tanh's
    flat ends (0: none; the authors' code adds 1e-3 x the mean squared action parameters)."""

    def validate(self) -> None:
        check_replay(self)
        if min(self.actor_lr, self.critic_lr) <= 0 or self.noise_std < 0:
            raise ValueError("learning rates must be > 0 and noise_std >= 0")
        if self.grad_clip < 0 or self.actor_reg < 0:
            raise ValueError("grad_clip and actor_reg must be >= 0")
        if self.actor_update not in ("per_agent", "joint"):
            raise ValueError(f"actor_update must be 'per_agent' or 'joint', got {self.actor_update!r}")
        if self.critic not in ("heads", "shared", "pooled"):
            raise ValueError(f"critic must be 'heads', 'shared' or 'pooled', got {self.critic!r}")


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
        # 'heads': one network with N outputs, head i is Q_i; 'shared': one output, per rotated row
        self.shared, self.pooled = cfg.critic == "shared", cfg.critic == "pooled"
        self.critic: nn.Module
        if self.pooled:
            self.critic = PooledQ(od, ad, cfg.hidden)
        else:
            self.critic = QEnsemble(n * (od + ad), cfg.hidden, k=1, out_dim=1 if self.shared else n)
        # row i of rot: agent i first, then i+1, ..., i-1 (agent indices into the joint sample)
        self.rot = (torch.arange(n)[:, None] + torch.arange(n)[None, :]) % n
        self.critic_target = copy.deepcopy(self.critic)
        set_requires_grad(self.actor_target, False)
        set_requires_grad(self.critic_target, False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.replay = OffPolicyReplay(cfg, od, ad, seed, joint_agents=n)  # joint transitions

    def _q(self, critic: nn.Module, obs: torch.Tensor, act: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        """Centralised Q: obs (M, N, od), act (M, N, ad) -> (M, N) in agent order; ``present`` (M, N)
        0/1 marks the agents in the world (the pooled critic pools over those; the joint-input forms
        see an absent agent as its zero observation).

        For the shared critic ``act`` may also be (M, N, N, ad), already rotated (row i: agent i's
        view of the joint action), as the per-agent actor update builds it."""
        m, n = obs.shape[0], self.n
        if self.pooled:
            q_pool: torch.Tensor = critic(obs, act, present)
            return q_pool
        if not self.shared:
            out: torch.Tensor = critic(torch.cat([obs.reshape(m, -1), act.reshape(m, -1)], -1))
            return out.squeeze(0).reshape(m, n)
        act_rot = act if act.dim() == 4 else act[:, self.rot]
        x = torch.cat([obs[:, self.rot].reshape(m * n, -1), act_rot.reshape(m * n, -1)], -1)
        q: torch.Tensor = critic(x)
        return q.reshape(m, n)

    def _q_pi(self, obs: torch.Tensor, act: torch.Tensor, a_pi: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        """The actor loss's Q_i (bs, N): obs (bs, N, od), stored act and actor actions a_pi (bs, N, ad).

        'per_agent': Q_i sees a_pi for agent i only (the stored actions for the others), so column i
        depends on a_pi[:, i] alone; 'joint': every action from a_pi."""
        cfg, n, bs = self.cfg, self.n, obs.shape[0]
        if cfg.actor_update == "joint":
            return self._q(self.critic, obs, a_pi, present)
        if self.pooled:  # own action from the actor in each head, the others' pooled as stored
            q_own: torch.Tensor = self.critic(obs, act, present, own_act=a_pi)
            return q_own
        if self.shared:
            # row i: agent i's own action (slot 0) from the actor, the others' as stored
            rot = act[:, self.rot]  # (bs, N, N, ad)
            return self._q(self.critic, obs, torch.cat([a_pi.unsqueeze(2), rot[:, :, 1:]], 2), present)
        # copy i of the joint action has agent i's action from the actor, the rest as stored
        eye = torch.eye(n).view(n, 1, n, 1)
        joint = eye * a_pi.unsqueeze(0) + (1.0 - eye) * act.unsqueeze(0)  # (N, bs, N, ad)
        obs_n = obs.unsqueeze(0).expand(n, *obs.shape).reshape(n * bs, n, -1)
        q_all = self._q(self.critic, obs_n, joint.reshape(n * bs, n, -1), present.repeat(n, 1))
        return q_all.view(n, bs, n).diagonal(dim1=0, dim2=2)  # (bs, N): copy i, head i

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
            # next state: the agents still flying (one that ended in this step has left the world)
            present_next = mask * (1.0 - d["term"])
            y = d["rew"] + cfg.gamma * (1.0 - d["term"]) * self._q(self.critic_target, nxt, a2, present_next)
        q = self._q(self.critic, obs, act, mask)
        critic_loss = ((q - y).square() * mask).sum() / denom
        optimize(self.critic_opt, critic_loss, cfg.grad_clip, self.critic.parameters())

        with frozen(self.critic):
            pre = self.actor.net(obs.reshape(bs * n, -1)).reshape(bs, n, -1)  # before the actor's tanh
            a_pi = torch.tanh(pre)
            q_pi = self._q_pi(obs, act, a_pi, mask)
            actor_loss = -(q_pi * mask).sum() / denom
            if cfg.actor_reg > 0:
                actor_loss = actor_loss + cfg.actor_reg * (pre.square().mean(-1) * mask).sum() / denom
            optimize(self.actor_opt, actor_loss, cfg.grad_clip, self.actor.parameters())

        soft_update(self.critic_target, self.critic, cfg.tau)
        soft_update(self.actor_target, self.actor, cfg.tau)
        out = {"loss/critic": critic_loss.item(), "loss/actor": actor_loss.item()}
        if cfg.actor_reg > 0:  # loss/actor is no longer -Q alone
            out["train/q_pi"] = ((q_pi.detach() * mask).sum() / denom).item()
        return out

    def q_values(self, obs: NDArray[np.float32], act: NDArray[Any], active: NDArray[np.bool_]) -> NDArray[np.float32]:
        """The centralised critic's Q_i of the joint action: obs (B, N, obs_dim), act (B, N, act_dim),
        active (B, N) (the agents present) -> (B, N) (:mod:`policies.critic_check`)."""
        o = torch.as_tensor(obs, dtype=torch.float32)
        a = torch.as_tensor(act, dtype=torch.float32)
        with torch.no_grad():
            q = self._q(self.critic, o, a, torch.as_tensor(active, dtype=torch.float32))
        return np.asarray(q.numpy())

    def export_module(self) -> nn.Module:
        return self.actor

    def state_dict(self) -> dict[str, Any]:
        return {**save_state(self, self.STATE), **self.replay.state_dict()}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        load_state(self, self.STATE, s)
        self.replay.load_state_dict(s)
