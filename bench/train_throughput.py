"""Training throughput: ours against Stable-Baselines3 on Pendulum-v1, and agent-transitions/s on P2D.

    .venv/bin/python bench/train_throughput.py [--algos sac,ddpg,ppo,trpo] [--off-steps 2000]

Same network sizes, batch sizes and update ratio on both sides (SB3's defaults): SAC 256x256,
batch 256, one gradient step per env step; DDPG 400x300, batch 256, 1:1; PPO 64x64, 2048-step
rollouts, minibatch 64, 10 epochs; TRPO (sb3-contrib) 64x64, 2048-step rollouts, 10 critic
passes of minibatch 128, 15 CG steps. One env, one torch thread, CPU. Off-policy timings start
after the 100 warm-up steps. Prints one JSON object: steps/s per algorithm for ours and SB3 and
the ratio ours/SB3. Then, when ``flightsim.envs.p2d`` exists, agent-transitions/s of each
algorithm on P2D with 6 and 20 UAVs (skipped with a message otherwise).
"""

from __future__ import annotations

import argparse
import glob
import importlib.util
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policies.base import algo_module, from_env_actions  # noqa: E402
from policies.buffers import copies_reset, true_next_obs  # noqa: E402
from policies.config import build_config  # noqa: E402

WARMUP = 100
OURS = {
    "sac": {"batch_size": 256, "buffer_size": 1_000_000, "learning_starts": WARMUP, "hidden": (256, 256)},
    "ddpg": {"batch_size": 256, "buffer_size": 1_000_000, "learning_starts": WARMUP, "hidden": (400, 300)},
    "ppo": {"rollout_size": 2048, "minibatch_size": 64, "n_epochs": 10, "hidden": (64, 64)},
    "trpo": {
        "rollout_size": 2048,
        "critic_minibatch_size": 128,
        "n_critic_updates": 10,
        "cg_iters": 15,
        "hidden": (64, 64),
    },
}


def _loop(agent: Any, env: Any, steps: int) -> None:
    """The training loop of policies.train without logging/eval (the part both libraries share)."""
    obs = env.reset(seed=0)
    b, n = env.num_envs, env.num_agents
    ones = np.ones((b, n), bool)
    for _ in range(steps // b):
        a = agent.act(obs, ones)
        st = env.step(a)
        nxt = true_next_obs(st.obs, st.info, copies_reset(st.terminated, st.truncated, st.active))
        agent.observe(obs, from_env_actions(a, agent.spec), st, nxt)
        obs = st.obs


def ours(algo: str, steps: int, env: Any = None) -> float:
    """Steps/s of our ``algo`` (after the off-policy warm-up)."""
    from policies.gym_adapter import GymBatched

    env = env or GymBatched("Pendulum-v1", 1)
    cfg = build_config(algo_module(algo).Config, dict(OURS[algo]))
    agent = algo_module(algo).Agent(env.spec, env.num_envs, env.num_agents, cfg, 0)
    warm = WARMUP if algo in ("sac", "ddpg", "maddpg") else 0
    if warm:
        _loop(agent, env, warm)
    t = time.perf_counter()
    _loop(agent, env, steps)
    return steps / (time.perf_counter() - t)


def sb3(algo: str, steps: int) -> float:
    """Steps/s of Stable-Baselines3 (sb3-contrib for TRPO) with the same sizes."""
    from stable_baselines3 import DDPG, PPO, SAC

    if algo == "sac":
        model: Any = SAC("MlpPolicy", "Pendulum-v1", learning_starts=WARMUP, batch_size=256, seed=0, device="cpu")
    elif algo == "ddpg":
        model = DDPG("MlpPolicy", "Pendulum-v1", learning_starts=WARMUP, batch_size=256, seed=0, device="cpu")
    elif algo == "ppo":
        model = PPO("MlpPolicy", "Pendulum-v1", n_steps=2048, batch_size=64, n_epochs=10, seed=0, device="cpu")
    else:
        from sb3_contrib import TRPO

        model = TRPO("MlpPolicy", "Pendulum-v1", n_steps=2048, batch_size=128, seed=0, device="cpu")
    warm = WARMUP if algo in ("sac", "ddpg") else 0
    if warm:
        model.learn(warm)
    t = time.perf_counter()
    model.learn(steps, reset_num_timesteps=not warm)
    return steps / (time.perf_counter() - t)


def p2d_section(algos: list[str], steps: int) -> dict[str, Any]:
    if importlib.util.find_spec("flightsim.envs.p2d") is None:
        print(
            "p2d: flightsim.envs.p2d does not exist yet; skipping the P2D agent-transitions/s section", file=sys.stderr
        )
        return {"skipped": "flightsim.envs.p2d not available"}
    from flightsim import envs

    out: dict[str, Any] = {}
    for n in (6, 20):
        files = sorted(glob.glob(f"scenarios/p2d/*_n{n}.toml")) or sorted(
            glob.glob(f"scenarios/**/*n{n}*.toml", recursive=True)
        )
        if not files:
            print(f"p2d: no scenario with {n} UAVs found (scenarios/**/*n{n}*.toml); skipping", file=sys.stderr)
            out[f"n{n}"] = {"skipped": "no scenario"}
            continue
        row: dict[str, Any] = {"scenario": files[0]}
        for algo in [*algos, "maddpg"]:
            env = envs.make_batched("p2d", scenario=files[0], num_envs=4)
            cfg_values = {k: v for k, v in OURS.get(algo, OURS["ddpg"]).items()}
            cfg = build_config(algo_module(algo).Config, {**cfg_values, "num_envs": 4})
            agent = algo_module(algo).Agent(env.spec, env.num_envs, env.num_agents, cfg, 0)
            _loop(agent, env, 400)  # warm-up
            t = time.perf_counter()
            _loop(agent, env, steps)
            row[algo] = round(steps * env.num_agents / (time.perf_counter() - t), 1)
            env.close()
        out[f"n{n}"] = row
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description="ours vs SB3 training throughput on Pendulum-v1")
    ap.add_argument("--algos", default="sac,ddpg,ppo,trpo")
    ap.add_argument("--off-steps", type=int, default=2000, help="timed steps for SAC/DDPG")
    ap.add_argument("--on-steps", type=int, default=8192, help="timed steps for PPO/TRPO")
    ap.add_argument(
        "--p2d-steps", type=int, default=400, help="timed batched env steps (x4 copies) per algorithm on P2D"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    algos = args.algos.split(",")
    res: dict[str, Any] = {"env": "Pendulum-v1", "torch_threads": 1, "device": "cpu", "steps_per_s": {}}
    for algo in algos:
        n = args.off_steps if algo in ("sac", "ddpg") else args.on_steps
        # interleave so both sides see the same machine load
        o, s = ours(algo, n), sb3(algo, n)
        res["steps_per_s"][algo] = {"ours": round(o, 1), "sb3": round(s, 1), "ratio": round(o / s, 2)}
        print(algo, res["steps_per_s"][algo], file=sys.stderr, flush=True)
    res["p2d_agent_transitions_per_s"] = p2d_section(algos, args.p2d_steps)
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
