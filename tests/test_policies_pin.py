"""Determinism and recorded figures of a short same-seed training run per algorithm.

Each case drives an Agent directly (act/observe, as ``policies.train`` does) for a few hundred env
steps on Pendulum-v1 (200-step episodes, so truncation bootstraps happen) or a toy env. Two checks:

1. **Bitwise on this machine.** The case runs in this process and again in a fresh interpreter
   (another ``PYTHONHASHSEED``); sha256 over (a) every parameter of every module the agent holds and
   (b) its whole ``state_dict()`` (replay/rollout buffers, optimiser moments, RNG states, counters)
   plus the losses it reported must be equal. Same seed, same machine, same bytes: that is what
   ``--resume`` and the study's reruns rely on. No hash is stored: float32 reductions are ordered
   differently by other CPUs and math-library code paths (MKL picks its GEMM kernel by CPU; torch
   has AVX-512 / AVX2 / default kernels), so stored bytes would only hold on the machine that wrote
   them.
2. **Recorded figures, with tolerances.** To catch a change of the algorithm (arithmetic or the
   order of random draws), a few figures of the run are compared with those recorded in
   ``tests/data/policy_figures.json``: the L1 and L2 norms of each module's parameters, the summed
   env reward, and the first and mean value of every reported loss. See :data:`RTOL` for why each
   tolerance is what it is; ``test_recorded_figures_catch_a_changed_algorithm`` shows that they are
   tight enough to fail on a 5 % change of a step size or another seed.

Regenerate the figures (only for an intended change of the maths) with
``.venv/bin/python tests/test_policies_pin.py --record``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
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

FIGURES_PATH = Path(__file__).resolve().parent / "data" / "policy_figures.json"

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

# Tolerances of the recorded figures, relative (and absolute for losses, which can sit near zero).
# Measured on one machine (AMD EPYC Zen 4, AVX-512) by running every case under torch's AVX-512,
# AVX2 and default kernels (ATEN_CPU_CAPABILITY), MKL's other code paths (MKL_CBWR=COMPATIBLE,
# MKL_ENABLE_INSTRUCTIONS=AVX2 / SSE4_2) and OpenBLAS's (numpy's matmul when acting:
# OPENBLAS_CORETYPE=Haswell / SandyBridge), alone and combined: the largest relative differences
# from the native run were 7.6e-7 for a parameter norm and 1.1e-5 for a reward sum (both TRPO,
# whose line search amplifies rounding most), 4.3e-5 for a loss of normal size and 1.6e-4 for one
# near zero (PPO's policy loss, a mean of near-zero advantage terms: absolute differences below
# 6e-7). Each tolerance is 20-90x the largest difference seen; the norms' is still 2-100x below
# what a 5 % change of one step size or another seed moves (test_recorded_figures_catch_a_changed_algorithm).
RTOL = {"norm": 3e-5, "reward": 1e-3, "loss": 1e-3}
LOSS_ATOL = 1e-6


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


def _strip(x: Any) -> Any:
    """A state_dict with each optimiser's param_groups flags dropped (fused/foreach are not maths)."""
    if isinstance(x, dict):
        if set(x) == {"state", "param_groups"}:
            return x["state"]
        return {k: _strip(v) for k, v in x.items()}
    return x


def run_case(name: str, seed: int = 7, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """One case's training run: {"hashes": [params, state], "figures": {name: float}}."""
    from policies.train import make_env

    algo, env_name, num_envs, steps, case_overrides = CASES[name]
    torch.set_num_threads(1)
    torch.manual_seed(0)
    env = make_env(env_name, num_envs)
    mod = algo_module(algo)
    cfg = build_config(mod.Config, {**case_overrides, **(overrides or {}), "num_envs": num_envs})
    agent = mod.Agent(env.spec, env.num_envs, env.num_agents, cfg, seed)
    obs = env.reset(seed=11)
    b, n = env.num_envs, env.num_agents
    losses: list[dict[str, float]] = []
    reward_sum = 0.0
    for _ in range(steps // b):
        a = agent.act(obs, np.ones((b, n), bool))
        st = env.step(a)
        reward_sum += float(np.sum(st.rewards, dtype=np.float64))
        nxt = true_next_obs(st.obs, st.info, copies_reset(st.terminated, st.truncated, st.active))
        out = agent.observe(obs, from_env_actions(a, env.spec), st, nxt)
        if out:
            losses.append(out)
        obs = st.obs
    env.close()
    figures: dict[str, float] = {"reward_sum": reward_sum, "n_updates": float(len(losses))}
    hp = hashlib.sha256()
    for attr in sorted(vars(agent)):
        m = getattr(agent, attr)
        if isinstance(m, nn.Module):
            hp.update(attr.encode())
            for pname, p in m.named_parameters():
                hp.update(pname.encode())
                _feed(hp, p)
            flat = torch.cat([p.detach().reshape(-1).double() for p in m.parameters()])
            figures[f"{attr}.l1"] = float(flat.abs().sum())
            figures[f"{attr}.l2"] = float(flat.norm())
    for key in sorted({k for d in losses for k in d}):
        vals = [float(d[key]) for d in losses if key in d]
        figures[f"loss.{key}.first"] = vals[0]
        figures[f"loss.{key}.mean"] = float(np.mean(vals))
    hs = hashlib.sha256()
    _feed(hs, _strip(agent.state_dict()))
    _feed(hs, losses)
    return {"hashes": [hp.hexdigest(), hs.hexdigest()], "figures": figures}


def figure_mismatches(got: dict[str, float], want: dict[str, float]) -> list[str]:
    """Human-readable lines for every figure outside its tolerance (empty: all within)."""
    bad = [f"{k}: missing (recorded {want[k]!r})" for k in sorted(set(want) - set(got))]
    bad += [f"{k}: not recorded (got {got[k]!r})" for k in sorted(set(got) - set(want))]
    for k in sorted(set(got) & set(want)):
        g, w = got[k], want[k]
        if k == "n_updates":
            ok = g == w
        elif k == "reward_sum":
            ok = math.isclose(g, w, rel_tol=RTOL["reward"])
        elif k.startswith("loss."):
            ok = math.isclose(g, w, rel_tol=RTOL["loss"], abs_tol=LOSS_ATOL)
        else:
            ok = math.isclose(g, w, rel_tol=RTOL["norm"])
        if not ok:
            bad.append(f"{k}: got {g!r}, recorded {w!r} (rel {abs(g - w) / max(abs(w), 1e-300):.1e})")
    return bad


@pytest.fixture(scope="module")
def fresh_process_runs() -> dict[str, Any]:
    """Every case run once in a new interpreter with another hash seed (for the bitwise check)."""
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run(
        [sys.executable, __file__, "--json"], env=env, capture_output=True, text=True, timeout=300, check=True
    )
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def recorded() -> dict[str, dict[str, float]]:
    return json.loads(FIGURES_PATH.read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", sorted(CASES))
def test_short_run_is_deterministic_and_matches_recorded_figures(
    name: str, fresh_process_runs: dict[str, Any], recorded: dict[str, dict[str, float]]
) -> None:
    here = run_case(name)
    assert here["hashes"] == fresh_process_runs[name]["hashes"], "same seed, same machine: bytes must be equal"
    assert name in recorded, f"no recorded figures for {name}; run this file with --record"
    bad = figure_mismatches(here["figures"], recorded[name])
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    ("name", "seed", "overrides"),
    [
        ("sac", 8, None),
        ("ppo", 7, {"lr": 3e-4 * 1.05}),
        ("ddpg", 7, {"critic_lr": 1e-3 * 1.05}),
        ("trpo", 7, {"max_kl": 0.0105}),
    ],
)
def test_recorded_figures_catch_a_changed_algorithm(
    name: str, seed: int, overrides: dict[str, Any] | None, recorded: dict[str, dict[str, float]]
) -> None:
    # the tolerances must not be so loose that another seed or a 5 % change of a step size passes
    assert figure_mismatches(run_case(name, seed, overrides)["figures"], recorded[name])


def main(argv: list[str]) -> int:
    results = {case: run_case(case) for case in CASES}
    if "--record" in argv:
        figures = {case: r["figures"] for case, r in results.items()}
        FIGURES_PATH.write_text(json.dumps(figures, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        print(f"wrote {FIGURES_PATH}")
    else:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
