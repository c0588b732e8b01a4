"""Replay and rollout storage shared by the algorithms, GAE, and the batched-step bookkeeping.

The training loop steps B copies x N agents (see :mod:`flightsim.envs.api`). Off-policy methods
pool every active agent's transition into one :class:`ReplayBuffer` (parameter sharing);
MADDPG stores joint transitions (N agents at once). On-policy methods keep (T, B, N) arrays in a
:class:`RolloutBuffer` and mask out agents that were not active.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor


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
    """A ring buffer of named fields, stored as preallocated CPU tensors.

    ``fields`` maps a name to (shape of one row, dtype). ``add`` takes numpy arrays with a leading
    row axis; ``sample`` returns a dict of tensors (batch, *shape) drawn uniformly with the
    buffer's own generator (so runs are reproducible and resumable).
    """

    def __init__(self, capacity: int, fields: dict[str, tuple[tuple[int, ...], torch.dtype]], seed: int = 0) -> None:
        self.capacity = int(capacity)
        # storage grows geometrically up to capacity: a 1M-row swarm buffer is gigabytes, so only
        # what is filled gets allocated
        self._alloc = min(self.capacity, 4096)
        self.data = {k: torch.zeros((self._alloc, *shape), dtype=dt) for k, (shape, dt) in fields.items()}
        self.pos = 0
        self.size = 0
        self.gen = torch.Generator().manual_seed(seed)

    def add(self, **rows: NDArray[Any]) -> None:
        """Append k rows per field (every field must get the same k)."""
        k = len(next(iter(rows.values())))
        if k == 0:
            return
        if k > self.capacity:  # keep only the newest rows
            rows = {n: v[-self.capacity :] for n, v in rows.items()}
            k = self.capacity
        end = self.pos + k
        if end > self._alloc and self._alloc < self.capacity:
            self._grow(min(self.capacity, max(2 * self._alloc, end)))
        for name, v in rows.items():
            t = torch.as_tensor(np.asarray(v))
            dst = self.data[name]
            if end <= self.capacity:
                dst[self.pos : end] = t
            else:
                first = self.capacity - self.pos
                dst[self.pos :] = t[:first]
                dst[: k - first] = t[first:]
        self.pos = end % self.capacity
        self.size = min(self.size + k, self.capacity)

    def _grow(self, rows: int) -> None:
        for k, v in self.data.items():
            bigger = torch.zeros((rows, *v.shape[1:]), dtype=v.dtype)
            bigger[: self._alloc] = v
            self.data[k] = bigger
        self._alloc = rows

    def sample(self, batch_size: int) -> dict[str, Tensor]:
        idx = torch.randint(0, self.size, (batch_size,), generator=self.gen)
        return {k: v[idx] for k, v in self.data.items()}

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
        for k, v in state["data"].items():
            self.data[k][: self.size] = v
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


class OnPolicyRollout:
    """Fills a :class:`RolloutBuffer` from batched steps (shared by PPO and TRPO).

    ``record`` stores one step; agents whose episode was truncated get V(final obs) as their
    bootstrap (``value_fn`` maps obs (M, obs_dim) -> values (M,)); inactive agents are cut off.
    With ``scale_rewards`` rewards are divided by the running std of the discounted return.
    """

    def __init__(
        self,
        t: int,
        b: int,
        n: int,
        obs_dim: int,
        act_shape: tuple[int, ...],
        act_dtype: Any,
        gamma: float,
        scale_rewards: bool,
    ) -> None:
        self.buf = RolloutBuffer(t, b, n, obs_dim, act_shape, act_dtype)
        self.scaler = RunningReturnScale((b, n), gamma) if scale_rewards else None

    def record(
        self,
        obs: NDArray[np.float32],
        actions: NDArray[Any],
        logp: NDArray[np.float32],
        values: NDArray[np.float32],
        step: Any,
        next_obs: NDArray[np.float32],
        value_fn: Any,
    ) -> None:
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
