"""The critic against what its policy earns: Q(o, mu(o)) beside the Monte-Carlo discounted return.

An off-policy run whose evaluation falls while its critic's values rise (MADDPG and SAC on
Course3D) has a critic that overrates the policy, or one that rates it right while the actor
fails to follow it. :func:`critic_vs_returns` tells the two apart: it flies the deterministic
actor (no exploration noise) for a few episodes and, at every step of every agent, sets the
critic's value of the action taken, Q_i(o_t, a_t), beside that agent's discounted return from
there on, G_t = r_t + gamma r_t+1 + ... (the return of the same deterministic policy, which is
what Q^mu estimates).

An agent whose episode was cut by a time limit (a checkpoint timeout or the episode limit) has an
unknown tail after the cut, which the critic bootstraps over: its last ``ceil(3 / (1 - gamma))``
steps (where the tail still weighs more than e^-3 ~ 5 %) are left out of the comparison.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from policies.base import to_env_actions
from policies.buffers import copies_reset
from policies.train import OUTCOME_COLLISION

PHASES = 4
"""The comparison is also given per quarter of each agent's kept steps (early .. late in its flight)."""


def discounted_returns(rewards: NDArray[np.float64], gamma: float, tail: float = 0.0) -> NDArray[np.float64]:
    """G_t = r_t + gamma G_t+1 over one agent's rewards (T,), with G_T = ``tail``; returns (T,)."""
    out = np.empty(len(rewards))
    g = tail
    for t in range(len(rewards) - 1, -1, -1):
        g = rewards[t] + gamma * g
        out[t] = g
    return out


def kept_steps(length: int, cut: bool, gamma: float) -> int:
    """How many of an agent's ``length`` steps compare with the critic: all if its episode
    terminated, else all but the last ceil(3 / (1 - gamma)) (their return's unknown tail)."""
    if not cut:
        return length
    return max(0, length - math.ceil(3.0 / (1.0 - gamma)))


def critic_vs_returns(agent: Any, env: Any, episodes: int, seed: int) -> dict[str, Any]:
    """Fly ``agent``'s deterministic actor for ``episodes`` episodes of ``env`` (a BatchedEnv)
    and compare its critic with the discounted returns (the run's ``agent.cfg.gamma``).

    ``agent`` needs ``export_module()`` (the actor: (M, obs_dim) -> (M, act_dim)) and
    ``q_values(obs (B, N, obs_dim), act (B, N, act_dim), active (B, N)) -> (B, N)`` (DDPG, SAC,
    MADDPG). Returns a dict: ``pairs`` (agent-steps compared), ``q_mean`` and ``return_mean`` over
    them, ``bias`` (mean of Q - G), ``rel_bias`` (bias / mean |G|), ``corr`` (Pearson, Q with G),
    ``phases``: the same four figures per quarter of each agent's kept steps, and ``q_last_collision``
    / ``n_collisions``: the critic's mean value of the last action before a collision (the return
    there is the collision's reward).
    """
    gamma = float(agent.cfg.gamma)
    actor = agent.export_module()
    obs = env.reset(seed=seed)
    b, n = obs.shape[:2]
    spec = agent.spec
    # per copy, per step: q (N,), r (N,), active, terminated, truncated
    hist: list[list[tuple[NDArray[Any], ...]]] = [[] for _ in range(b)]
    qs: list[NDArray[np.float64]] = []
    gs: list[NDArray[np.float64]] = []
    phase: list[NDArray[np.int64]] = []
    q_crash: list[float] = []
    done = 0
    while done < episodes:
        flat = np.ascontiguousarray(obs.reshape(b * n, -1), dtype=np.float32)
        with torch.no_grad():
            a = np.asarray(actor(torch.from_numpy(flat)).numpy())
        st = env.step(to_env_actions(a, spec, b, n))
        q = agent.q_values(obs, a.reshape(b, n, -1), st.active)
        for i in range(b):
            hist[i].append((q[i], st.rewards[i], st.active[i], st.terminated[i], st.truncated[i]))
        collided = st.info.get("outcome")
        for i in np.flatnonzero(copies_reset(st.terminated, st.truncated, st.active)).tolist():
            q_ep, r_ep, act_ep, term_ep, trunc_ep = (np.array(x) for x in zip(*hist[i], strict=True))
            for j in range(n):
                steps = np.flatnonzero(act_ep[:, j])
                if len(steps) == 0:
                    continue
                last = int(steps[-1])
                cut = bool(trunc_ep[last, j]) and not bool(term_ep[last, j])
                g = discounted_returns(r_ep[steps, j].astype(np.float64), gamma)
                keep = kept_steps(len(steps), cut, gamma)
                qs.append(q_ep[steps[:keep], j].astype(np.float64))
                gs.append(g[:keep])
                phase.append(np.minimum(np.arange(keep) * PHASES // max(keep, 1), PHASES - 1))
                if collided is not None and int(collided[i][j]) == OUTCOME_COLLISION:
                    q_crash.append(float(q_ep[last, j]))
            hist[i] = []
            done += 1
        obs = st.obs
    q_all = np.concatenate(qs) if qs else np.zeros(0)
    g_all = np.concatenate(gs) if gs else np.zeros(0)
    ph_all = np.concatenate(phase) if phase else np.zeros(0, dtype=np.int64)
    out = _compare(q_all, g_all)
    out["phases"] = [_compare(q_all[ph_all == k], g_all[ph_all == k]) for k in range(PHASES)]
    out["gamma"] = gamma
    out["episodes"] = done
    out["n_collisions"] = len(q_crash)
    out["q_last_collision"] = float(np.mean(q_crash)) if q_crash else float("nan")
    return out


def _compare(q: NDArray[np.float64], g: NDArray[np.float64]) -> dict[str, Any]:
    """pairs, q_mean, return_mean, bias, rel_bias, corr of paired values (NaN where undefined)."""
    nan = float("nan")
    if len(q) == 0:
        return {"pairs": 0, "q_mean": nan, "return_mean": nan, "bias": nan, "rel_bias": nan, "corr": nan}
    bias = float(np.mean(q - g))
    scale = float(np.mean(np.abs(g)))
    corr = float(np.corrcoef(q, g)[0, 1]) if len(q) > 1 and q.std() > 0 and g.std() > 0 else nan
    return {
        "pairs": len(q),
        "q_mean": float(q.mean()),
        "return_mean": float(g.mean()),
        "bias": bias,
        "rel_bias": bias / scale if scale > 0 else nan,
        "corr": corr,
    }
