"""Replay and rollout storage shared by the algorithms, GAE, and the batched-step bookkeeping.

The training loop steps B copies x N agents (see :mod:`flightsim.envs.api`). Off-policy methods
pool every active agent's transition into one :class:`ReplayBuffer` (parameter sharing);
MADDPG stores joint transitions (N agents at once). On-policy methods keep (T, B, N) arrays in a
:class:`RolloutBuffer` and mask out agents that were not active.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from flightsim.envs.api import BatchStep, SpaceSpec
from policies.base import to_env_actions


def true_next_obs(obs: NDArray[np.float32], info: dict[str, Any], reset: NDArray[np.bool_]) -> NDArray[np.float32]:
    """Next observations (B, N, obs_dim) of the transitions just made.

    Copies that reset inside ``step`` return the new episode's first obs; their last obs are in
    ``info["final_obs"]`` (an array (B, N, obs_dim), or a per-copy list with None for copies that
    did not reset). ``reset`` (B,) marks the copies that reset.
    """
    if not reset.any():
        return obs
    final = info.get("final_obs")
    if final is None:
        return obs
    out = obs.copy()
    for b in np.flatnonzero(reset):
        fb = final[b]
        if fb is not None:
            out[b] = np.asarray(fb, dtype=np.float32)
    return out


def copies_reset(terminated: NDArray[np.bool_], truncated: NDArray[np.bool_], active: NDArray[np.bool_]) -> Any:
    """(B,) True where every agent of the copy has ended, i.e. the copy reset within this step."""
    return np.all(terminated | truncated | ~active, axis=1) & np.any(active, axis=1)


class ReplayBuffer:
    """A ring buffer of named fields, stored side by side in the rows of one preallocated CPU tensor.

    ``fields`` maps a name to (shape of one row, dtype); all fields share one dtype. Row i of the
    storage (capacity, width) holds transition i's fields flattened one after the other, so
    ``add`` is one copy and ``sample`` one gather of whole rows; the fields it returns are views
    (batch, *shape) of the gathered rows. ``data[name]`` is the same view of the whole storage.
    Rows are drawn uniformly with the buffer's own generator (reproducible and resumable).
    """

    def __init__(self, capacity: int, fields: dict[str, tuple[tuple[int, ...], torch.dtype]], seed: int = 0) -> None:
        dtypes = {dt for _, dt in fields.values()}
        if len(dtypes) != 1:
            raise ValueError(f"ReplayBuffer fields must share one dtype, got {sorted(map(str, dtypes))}")
        self.dtype = dtypes.pop()
        self._np_dtype = torch.empty((), dtype=self.dtype).numpy().dtype
        self.shapes = {k: tuple(shape) for k, (shape, _) in fields.items()}
        self.columns: dict[str, tuple[int, int]] = {}
        width = 0
        for k, shape in self.shapes.items():
            self.columns[k] = (width, width + math.prod(shape))
            width += math.prod(shape)
        self.width = width
        self.capacity = int(capacity)
        # storage grows geometrically up to capacity: a 1M-row swarm buffer is gigabytes, so only
        # what is filled gets allocated
        self._alloc = min(self.capacity, 4096)
        self.storage = torch.zeros((self._alloc, width), dtype=self.dtype)
        self.pos = 0
        self.size = 0
        self.gen = torch.Generator().manual_seed(seed)

    def _fields(self, rows: Tensor) -> dict[str, Tensor]:
        """The per-field views (len(rows), *shape) of storage rows (len(rows), width)."""
        return {k: rows[:, a:b].view(rows.shape[0], *self.shapes[k]) for k, (a, b) in self.columns.items()}

    @property
    def data(self) -> dict[str, Tensor]:
        """Every allocated row, per field (views of the storage)."""
        return self._fields(self.storage)

    def add(self, **rows: NDArray[Any]) -> None:
        """Append k rows per field (every field must be given, each with the same k)."""
        if set(rows) != set(self.columns):
            raise ValueError(f"ReplayBuffer.add needs the fields {sorted(self.columns)}, got {sorted(rows)}")
        k = len(rows[next(iter(self.columns))])
        if k == 0:
            return
        block = np.concatenate([np.asarray(rows[name]).reshape(k, -1) for name in self.columns], axis=1)
        t = torch.from_numpy(block.astype(self._np_dtype, copy=False))
        if k > self.capacity:  # keep only the newest rows
            t = t[-self.capacity :]
            k = self.capacity
        end = self.pos + k
        if end > self._alloc and self._alloc < self.capacity:
            self._grow(min(self.capacity, max(2 * self._alloc, end)))
        if end <= self.capacity:
            self.storage[self.pos : end] = t
        else:
            first = self.capacity - self.pos
            self.storage[self.pos :] = t[:first]
            self.storage[: k - first] = t[first:]
        self.pos = end % self.capacity
        self.size = min(self.size + k, self.capacity)

    def _grow(self, rows: int) -> None:
        bigger = torch.zeros((rows, self.width), dtype=self.dtype)
        bigger[: self._alloc] = self.storage
        self.storage = bigger
        self._alloc = rows

    def sample(self, batch_size: int) -> dict[str, Tensor]:
        idx = torch.randint(0, self.size, (batch_size,), generator=self.gen)
        return self._fields(self.storage[idx])

    def state_dict(self) -> dict[str, Any]:
        return {
            "data": {k: v[: self.size].clone() for k, v in self.data.items()},
            "pos": self.pos,
            "size": self.size,
            "gen": self.gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.pos, self.size = int(state["pos"]), int(state["size"])
        if self.size > self._alloc:
            self._grow(self.size if self.size < self.capacity else self.capacity)
        data = self.data
        for k, v in state["data"].items():
            data[k][: self.size] = v
        self.gen.set_state(state["gen"])


class RolloutBuffer:
    """On-policy storage of T steps x B copies x N agents, flattened to rows for minibatches.

    Per step it keeps obs, actions, log-probs, values, rewards, whether the agent was active,
    whether its episode terminated / ended, and V(true next obs) for ended agents (the bootstrap
    on truncation). ``finish`` computes GAE advantages and returns.
    """

    def __init__(self, t: int, b: int, n: int, obs_dim: int, act_shape: tuple[int, ...], act_dtype: Any) -> None:
        self.t, self.b, self.n = t, b, n
        self.obs = np.zeros((t, b, n, obs_dim), np.float32)
        self.actions = np.zeros((t, b, n, *act_shape), act_dtype)
        self.logp = np.zeros((t, b, n), np.float32)
        self.values = np.zeros((t, b, n), np.float32)
        self.rewards = np.zeros((t, b, n), np.float32)
        self.active = np.zeros((t, b, n), bool)
        self.terminated = np.zeros((t, b, n), bool)
        self.ended = np.zeros((t, b, n), bool)
        self.next_values = np.zeros((t, b, n), np.float32)
        self.ptr = 0

    @property
    def full(self) -> bool:
        return self.ptr >= self.t

    def finish(self, last_values: NDArray[np.float32], gamma: float, lam: float) -> tuple[NDArray[Any], NDArray[Any]]:
        """GAE(gamma, lam) -> (advantages, returns), each (T, B, N).

        ``last_values`` (B, N) is V(obs after the last step). Where an agent's episode ended at t,
        ``next_values[t]`` (set by the loop) is V(its final obs) if truncated, ignored if terminated.
        Inactive steps are cut off the chain (their ``ended`` is True) and masked out later.
        """
        nv = np.empty_like(self.values)
        nv[:-1] = self.values[1:]
        nv[-1] = last_values
        nv = np.where(self.ended, self.next_values, nv)
        return gae(self.rewards, self.values, nv, self.terminated, self.ended, gamma, lam)


def gae(
    rewards: NDArray[Any],
    values: NDArray[Any],
    next_values: NDArray[Any],
    terminated: NDArray[Any],
    ended: NDArray[Any],
    gamma: float,
    lam: float,
) -> tuple[NDArray[Any], NDArray[Any]]:
    """Generalised advantage estimation over a leading time axis.

    delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t);
    A_t = delta_t + gamma lam (1 - ended_t) A_{t+1}. Returns (advantages, advantages + values).
    """
    t_len = rewards.shape[0]
    adv = np.zeros_like(values, dtype=np.float32)
    not_term = 1.0 - terminated.astype(np.float32)
    not_end = 1.0 - ended.astype(np.float32)
    deltas = rewards + gamma * not_term * next_values - values
    last = np.zeros_like(values[0], dtype=np.float32)
    for t in range(t_len - 1, -1, -1):
        last = deltas[t] + gamma * lam * not_end[t] * last
        adv[t] = last
    return adv, adv + values


class RunningReturnScale:
    """Divides rewards by the running std of the discounted return (SB3 VecNormalize's reward part).

    Per (B, N) stream; the return accumulator resets where an episode ended.
    """

    def __init__(self, shape: tuple[int, ...], gamma: float, clip: float = 10.0) -> None:
        self.ret = np.zeros(shape, np.float64)
        self.gamma, self.clip = gamma, clip
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def __call__(self, rewards: NDArray[Any], ended: NDArray[Any], active: NDArray[Any]) -> NDArray[np.float32]:
        self.ret = self.ret * self.gamma + rewards
        x = self.ret[active]
        if x.size:
            bm, bv, n = float(x.mean()), float(x.var()), x.size
            tot = self.count + n
            delta = bm - self.mean
            self.mean += delta * n / tot
            self.var = (self.var * self.count + bv * n + delta**2 * self.count * n / tot) / tot
            self.count = tot
        self.ret[ended] = 0.0
        return np.clip(rewards / np.sqrt(self.var + 1e-8), -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"ret": self.ret.copy(), "mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.ret = np.array(s["ret"])
        self.mean, self.var, self.count = s["mean"], s["var"], s["count"]


class ReplayConfig(Protocol):
    """The config fields that :class:`OffPolicyReplay` reads (SAC, DDPG and MADDPG all have them)."""

    buffer_size: int
    learning_starts: int
    train_freq: int
    gradient_steps: int


class OffPolicyReplay:
    """The act/observe plumbing of the off-policy agents: replay buffer, warm-up and when to train.

    Per-agent mode (SAC, DDPG) pools every active agent's transition as one row: fields obs
    (obs_dim,), act (act_dim,), rew (), next_obs (obs_dim,), term () float 0/1. Joint mode
    (``joint_agents=N``, MADDPG) stores one row per copy with anyone active: obs (N, obs_dim),
    act (N, act_dim), rew (N,), next_obs (N, obs_dim), term (N,) and active (N,) float 0/1.
    ``steps`` counts env steps (B per batched step), ``calls`` batched steps. Random draws: the
    buffer's generator is seeded ``seed + 1``, the numpy generator (warm-up actions, exploration
    noise) ``seed + 3``.
    """

    def __init__(
        self, cfg: ReplayConfig, obs_dim: int, act_dim: int, seed: int, joint_agents: int | None = None
    ) -> None:
        self.cfg, self.joint = cfg, joint_agents is not None
        lead: tuple[int, ...] = () if joint_agents is None else (joint_agents,)
        fields = {
            "obs": ((*lead, obs_dim), torch.float32),
            "act": ((*lead, act_dim), torch.float32),
            "rew": (lead, torch.float32),
            "next_obs": ((*lead, obs_dim), torch.float32),
            "term": (lead, torch.float32),
        }
        if self.joint:
            fields["active"] = (lead, torch.float32)
        self.buffer = ReplayBuffer(cfg.buffer_size, fields, seed=seed + 1)
        self.np_rng = np.random.default_rng(seed + 3)
        self.steps = 0
        self.calls = 0

    @property
    def warming_up(self) -> bool:
        """True for the first ``learning_starts`` env steps (uniform random actions, no training)."""
        return self.steps < self.cfg.learning_starts

    def act(
        self, obs: NDArray[np.float32], spec: SpaceSpec, policy: Callable[[NDArray[np.float32]], NDArray[Any]]
    ) -> NDArray[Any]:
        """Env actions for ``obs`` (B, N, obs_dim): uniform in [-1, 1] while warming up, else
        ``policy(flat obs (B*N, obs_dim))`` -> (B*N, act_dim), numpy in and out (the actors'
        numpy forwards, see :mod:`policies.networks`)."""
        b, n = obs.shape[:2]
        if self.warming_up:
            return to_env_actions(self.np_rng.uniform(-1.0, 1.0, (b * n, spec.act_dim)), spec, b, n)
        return to_env_actions(policy(obs.reshape(b * n, -1)), spec, b, n)

    def noisy(self, a: NDArray[Any], std: float) -> NDArray[Any]:
        """``a`` (M, act_dim) plus N(0, std^2) exploration noise, clipped to [-1, 1]."""
        return np.minimum(np.maximum(a + std * self.np_rng.standard_normal(a.shape), -1.0), 1.0)

    def observe(
        self,
        obs: NDArray[np.float32],
        actions: NDArray[Any],
        step: BatchStep,
        next_obs: NDArray[np.float32],
        update: Callable[[], dict[str, float]],
    ) -> dict[str, float]:
        """Store the batched step; run ``update`` ``gradient_steps`` times when training is due.

        Returns the last update's losses ({} when none ran).
        """
        keep = step.active.any(axis=1) if self.joint else step.active
        rows = {
            "obs": obs[keep],
            "act": actions[keep],
            "rew": step.rewards[keep],
            "next_obs": next_obs[keep],
            "term": step.terminated[keep].astype(np.float32),
        }
        if self.joint:
            rows["active"] = step.active[keep].astype(np.float32)
        self.buffer.add(**rows)
        self.steps += obs.shape[0]
        self.calls += 1
        if self.warming_up or self.calls % self.cfg.train_freq:
            return {}
        out: dict[str, float] = {}
        for _ in range(self.cfg.gradient_steps):
            out = update()
        return out

    def state_dict(self) -> dict[str, Any]:
        """Flat keys buffer, np_rng, steps, calls (merged into the agent's checkpoint dict)."""
        return {
            "buffer": self.buffer.state_dict(),
            "np_rng": self.np_rng.bit_generator.state,
            "steps": self.steps,
            "calls": self.calls,
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.buffer.load_state_dict(s["buffer"])
        self.np_rng.bit_generator.state = s["np_rng"]
        self.steps, self.calls = int(s["steps"]), int(s["calls"])


class RolloutBatch(NamedTuple):
    """A finished rollout's active agent-steps as rows (M = active agent-steps)."""

    obs: Tensor
    """(M, obs_dim) float32."""
    act: Tensor
    """(M, act_dim) float32 (the unclipped Gaussian sample) or int64."""
    logp: Tensor
    """(M,) log-probability of ``act`` under the acting policy."""
    adv: Tensor
    """(M,) GAE advantages."""
    ret: Tensor
    """(M,) returns (advantages + values), the value targets."""


def minibatches(tensors: Sequence[Tensor], size: int, gen: torch.Generator) -> Iterator[list[Tensor]]:
    """One shuffled pass over the rows of ``tensors`` (all of the same length), ``size`` rows at a
    time (the last minibatch may be short): per minibatch, the rows of each tensor.

    The permutation is drawn from ``gen`` when iteration starts; every tensor is gathered once in
    that order and the minibatches are views of it (rather than one gather per tensor and
    minibatch: the same rows, so the same numbers).
    """
    rows = tensors[0].shape[0]
    perm = torch.randperm(rows, generator=gen)
    shuffled = [t[perm] for t in tensors]
    for start in range(0, rows, size):
        yield [t[start : start + size] for t in shuffled]


class RolloutConfig(Protocol):
    """The config fields :class:`OnPolicyRollout` reads (PPO and TRPO have them)."""

    rollout_size: int
    gamma: float
    gae_lambda: float
    scale_rewards: bool


class OnPolicyRollout:
    """The act/observe plumbing of PPO and TRPO: sampling, the :class:`RolloutBuffer`, GAE.

    ``act`` samples from the actor (folding the obs into its ObsNorm first) and keeps log-probs
    and values for ``observe``; ``observe`` stores the step (agents whose episode was truncated
    get V(final obs) as their bootstrap, inactive agents are cut off) and, when the buffer is
    full, returns the finished :class:`RolloutBatch` and empties the buffer. With
    ``scale_rewards`` rewards are divided by the running std of the discounted return.
    Continuous actions are stored unclipped (what the log-prob is of); the env gets them clipped.
    """

    def __init__(self, spec: SpaceSpec, b: int, n: int, cfg: RolloutConfig) -> None:
        self.spec, self.gamma, self.lam = spec, cfg.gamma, cfg.gae_lambda
        self.t = max(1, cfg.rollout_size // (b * n))  # steps per copy
        act_dtype = np.int64 if spec.discrete else np.float32
        self.buf = RolloutBuffer(self.t, b, n, spec.obs_dim, (spec.act_dim,), act_dtype)
        self.scaler = RunningReturnScale((b, n), cfg.gamma) if cfg.scale_rewards else None
        self._pending: tuple[NDArray[Any], NDArray[Any], NDArray[Any] | None] | None = None

    def act(self, actor: Any, critic: Any, obs: NDArray[np.float32], gen: torch.Generator) -> NDArray[Any]:
        """Env actions for ``obs`` (B, N, obs_dim) sampled with ``gen`` (``critic`` a VCritic)."""
        b, n = obs.shape[:2]
        flat = obs.reshape(b * n, -1)
        actor.norm.update(torch.from_numpy(flat))
        a, logp = actor.sample_numpy(flat, gen)  # numpy forwards: see policies.networks
        v = critic.forward_numpy(flat)
        raw = None
        if not self.spec.discrete:
            raw = a.reshape(b, n, -1)
            a = np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip, without its Python overhead
        self._pending = (logp.reshape(b, n), v.reshape(b, n), raw)
        return to_env_actions(a, self.spec, b, n)

    def observe(
        self,
        obs: NDArray[np.float32],
        actions: NDArray[Any],
        step: BatchStep,
        next_obs: NDArray[np.float32],
        critic: Any,
    ) -> RolloutBatch | None:
        """Record the step that followed ``act``; the finished rollout when the buffer is full."""
        assert self._pending is not None, "act() must come before observe()"
        logp, values, raw = self._pending
        value_fn = critic.forward_numpy
        self.record(obs, actions if raw is None else raw, logp, values, step, next_obs, value_fn)
        if not self.buf.full:
            return None
        b, n = obs.shape[:2]
        last_v = value_fn(step.obs.reshape(b * n, -1)).reshape(b, n)
        buf = self.buf
        adv, ret = buf.finish(last_v, self.gamma, self.lam)
        m = buf.active
        batch = RolloutBatch(*(torch.from_numpy(x[m]) for x in (buf.obs, buf.actions, buf.logp, adv, ret)))
        buf.ptr = 0
        return batch

    def record(
        self,
        obs: NDArray[np.float32],
        actions: NDArray[Any],
        logp: NDArray[np.float32],
        values: NDArray[np.float32],
        step: Any,
        next_obs: NDArray[np.float32],
        value_fn: Callable[[NDArray[np.float32]], NDArray[np.float32]],
    ) -> None:
        """Store one batched step; ``value_fn`` maps obs (M, obs_dim) -> V (M,) for the bootstraps."""
        buf, i = self.buf, self.buf.ptr
        active = step.active
        ended = (step.terminated | step.truncated | ~active).copy()
        term = step.terminated | ~active
        rew = np.where(active, step.rewards, 0.0).astype(np.float32)
        if self.scaler is not None:
            rew = self.scaler(rew, ended, active)
        buf.obs[i], buf.actions[i], buf.logp[i], buf.values[i] = obs, actions, logp, values
        buf.rewards[i], buf.active[i], buf.terminated[i], buf.ended[i] = rew, active, term, ended
        boot = ended & ~term
        buf.next_values[i] = 0.0
        if boot.any():
            buf.next_values[i][boot] = value_fn(next_obs[boot])
        buf.ptr += 1

    def state_dict(self) -> dict[str, Any]:
        arrays = {k: v.copy() for k, v in vars(self.buf).items() if isinstance(v, np.ndarray)}
        return {
            "arrays": arrays,
            "ptr": self.buf.ptr,
            "scaler": None if self.scaler is None else self.scaler.state_dict(),
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        for k, v in s["arrays"].items():
            getattr(self.buf, k)[...] = v
        self.buf.ptr = int(s["ptr"])
        if self.scaler is not None and s["scaler"] is not None:
            self.scaler.load_state_dict(s["scaler"])
