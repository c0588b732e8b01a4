"""Bitwise pins: a short same-seed training run per algorithm ends in exactly these bytes.

Each case drives an Agent directly (act/observe, as ``policies.train`` does) for a few hundred
env steps on Pendulum-v1 (200-step episodes, so truncation bootstraps happen) or a toy env, then
hashes (a) every parameter of every module the agent holds and (b) its whole ``state_dict()``
(replay/rollout buffers, optimiser moments, RNG states, counters) plus the losses it reported.
Refactors and speed-ups of ``policies/`` must leave both hashes unchanged: a changed hash means
the arithmetic or the order of random draws moved, not just the code.

Regenerate (only for an intended change of the maths) with
``.venv/bin/python tests/test_policies_pin.py``.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policies.base import algo_module, from_env_actions  # noqa: E402
from policies.buffers import copies_reset, true_next_obs  # noqa: E402
from policies.config import build_config  # noqa: E402

# name -> (algo, env, num_envs, env steps, config overrides); small nets so each case takes < 2 s
CASES: dict[str, tuple[str, str, int, int, dict[str, Any]]] = {
    "sac": ("sac", "gym:Pendulum-v1", 2, 600, {"batch_size": 32, "hidden": (32, 32), "learning_starts": 100}),
    "sac_fixed_alpha": (
        "sac",
        "gym:Pendulum-v1",
        1,
        300,
        {"batch_size": 16, "hidden": (16,), "learning_starts": 50, "autotune": False, "gradient_steps": 2},
    ),
    "ddpg": ("ddpg", "gym:Pendulum-v1", 2, 600, {"batch_size": 32, "hidden": (32, 32), "learning_starts": 100}),
    "maddpg": ("maddpg", "toy:signal", 2, 400, {"batch_size": 32, "hidden": (32, 32), "learning_starts": 50}),
    "maddpg_joint": (
        "maddpg",
        "toy:signal",
        1,
        300,
        {"batch_size": 16, "hidden": (16,), "learning_starts": 50, "actor_update": "joint", "train_freq": 2},
    ),
    "maddpg_shared": (
        "maddpg",
        "toy:signal",
        2,
        400,
        {"batch_size": 32, "hidden": (32, 32), "learning_starts": 50, "critic": "shared"},
    ),
    "ppo": ("ppo", "gym:Pendulum-v1", 2, 1200, {"rollout_size": 256, "minibatch_size": 64, "n_epochs": 3}),
    "ppo_norm": (
        "ppo",
        "gym:Pendulum-v1",
        2,
        1200,
        {
            "rollout_size": 256,
            "minibatch_size": 48,
            "n_epochs": 2,
            "obs_norm": True,
            "scale_rewards": True,
            "anneal_lr": True,
            "total_steps": 1200,
            "ent_coef": 0.01,
            "target_kl": 0.001,
        },
    ),
    "ppo_discrete": ("ppo", "toy:bandit-discrete", 2, 600, {"rollout_size": 128, "minibatch_size": 32, "n_epochs": 2}),
    "trpo": ("trpo", "gym:Pendulum-v1", 2, 1200, {"rollout_size": 256, "critic_minibatch_size": 64}),
    "trpo_norm": (
        "trpo",
        "gym:Pendulum-v1",
        2,
        1200,
        {"rollout_size": 256, "critic_minibatch_size": 50, "obs_norm": True, "scale_rewards": True},
    ),
    "trpo_discrete": ("trpo", "toy:bandit-discrete", 2, 600, {"rollout_size": 128, "n_critic_updates": 3}),
}

# sha256 prefixes: (parameters, whole state + losses)
# Regenerated after the throughput work (bench/train_throughput.py), which moved every case by
# float32 rounding, by design: separate nn.Linear twin critics instead of the bmm ensemble (and
# MADDPG's N-output head initialised as one Linear), numpy forwards when acting, fused Adam over one
# flat parameter for PPO/TRPO, SAC's temperature in the actor's optimiser. Learning re-checked on
# Pendulum-v1 (policies/results/pendulum_check.py).
PINS: dict[str, tuple[str, str]] = {
    "sac": ("5d8db7e6c0b417d3", "0976244e3670d595"),
    "sac_fixed_alpha": ("a71612d7fc2bd79c", "b1f7e77a93a71f0a"),
    "ddpg": ("3c6d72c221fb93fc", "0037baa76356069a"),
    "maddpg": ("12b4f3d0920785dc", "30529d6dbd49384a"),
    "maddpg_joint": ("a6d6efdd520b3716", "a962c44951df292b"),
    "maddpg_shared": ("f4bb963ddd381084", "70bb4c561b9dcc38"),
    "ppo": ("ea521dec804db623", "cc48a4ea00648541"),
    "ppo_norm": ("c3b494e57c223afe", "83cd7d3e258db562"),
    "ppo_discrete": ("0f74b34378d31bbb", "86331529730ac211"),
    "trpo": ("f8eba5bcbcb4dace", "1aa0776b1b987a64"),
    "trpo_norm": ("2ff79c44a8e44347", "ec2a41ead8d8e43c"),
    "trpo_discrete": ("a7c11635356478b7", "f73a6bf492f9a08f"),
}


def _feed(h: Any, x: Any) -> None:
    """Hash tensors/arrays by dtype, shape and bytes; containers in key order; scalars by repr."""
    if isinstance(x, torch.Tensor):
        t = x.detach().contiguous().cpu()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    elif isinstance(x, np.ndarray):
        h.update(f"A{x.dtype}{x.shape}".encode())
        h.update(np.ascontiguousarray(x).tobytes())
    elif isinstance(x, dict):
        for k in sorted(x, key=str):
            h.update(f"K{k}".encode())
            _feed(h, x[k])
    elif isinstance(x, list | tuple):
        h.update(f"L{len(x)}".encode())
        for v in x:
            _feed(h, v)
    else:
        h.update(repr(x).encode())


def _optimizer_tensors(sd: dict[str, Any]) -> Any:
    """An optimiser state_dict without its param_groups flags (fused/foreach are not maths)."""
    return sd["state"]


def _strip(x: Any) -> Any:
    if isinstance(x, dict):
        if set(x) == {"state", "param_groups"}:
            return _optimizer_tensors(x)
        return {k: _strip(v) for k, v in x.items()}
    return x


def run_case(name: str) -> tuple[str, str]:
    """(params hash, state hash) after the case's training run."""
    from policies.train import make_env

    algo, env_name, num_envs, steps, overrides = CASES[name]
    torch.set_num_threads(1)
    torch.manual_seed(0)
    env = make_env(env_name, num_envs)
    mod = algo_module(algo)
    cfg = build_config(mod.Config, {**overrides, "num_envs": num_envs})
    agent = mod.Agent(env.spec, env.num_envs, env.num_agents, cfg, 7)
    obs = env.reset(seed=11)
    b, n = env.num_envs, env.num_agents
    losses: list[dict[str, float]] = []
    for _ in range(steps // b):
        a = agent.act(obs, np.ones((b, n), bool))
        st = env.step(a)
        nxt = true_next_obs(st.obs, st.info, copies_reset(st.terminated, st.truncated, st.active))
        out = agent.observe(obs, from_env_actions(a, env.spec), st, nxt)
        if out:
            losses.append(out)
        obs = st.obs
    env.close()
    hp = hashlib.sha256()
    for attr in sorted(vars(agent)):
        m = getattr(agent, attr)
        if isinstance(m, nn.Module):
            hp.update(attr.encode())
            for pname, p in m.named_parameters():
                hp.update(pname.encode())
                _feed(hp, p)
    hs = hashlib.sha256()
    _feed(hs, _strip(agent.state_dict()))
    _feed(hs, losses)
    return hp.hexdigest()[:16], hs.hexdigest()[:16]


@pytest.mark.parametrize("name", sorted(CASES))
def test_short_run_is_bitwise_pinned(name: str) -> None:
    assert name in PINS, f"no pin for {name}; run this file as a script to print them"
    assert run_case(name) == PINS[name]


if __name__ == "__main__":
    for case in CASES:
        print(f"    {case!r}: {run_case(case)!r},", flush=True)
