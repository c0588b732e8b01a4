"""Training throughput: ours against Stable-Baselines3 on Pendulum-v1, and agent-transitions/s on P2D.

    .venv/bin/python bench/train_throughput.py [--algos sac,ddpg,ppo,trpo] [--off-steps 2000] [--breakdown]

Same network sizes, batch sizes and update ratio on both sides (SB3's defaults): SAC 256x256,
batch 256, one gradient step per env step; DDPG 400x300, batch 256, 1:1; PPO 64x64, 2048-step
rollouts, minibatch 64, 10 epochs; TRPO (sb3-contrib) 64x64, 2048-step rollouts, 10 critic
passes of minibatch 128, 15 CG steps. One env, one thread (torch, and numpy's BLAS), CPU.
Off-policy timings start after the 100 warm-up steps (both sides).

The timed steps are split into chunks run alternately (ours, SB3, SB3, ours, ...: 100 steps for
SAC/DDPG, one 2048-step rollout and its update for PPO/TRPO), each side continuing its own run
(SB3 through ``learn(chunk, reset_num_timesteps=False)``), so that both see the same machine load
even when it drifts. Prints one JSON object: steps/s per algorithm for ours and SB3 (total steps over total
time of each side) and the ratio ours/SB3, plus the per-round ratios. ``--breakdown`` adds our
microseconds per env step spent in act / env.step / observe (store) / update. Then, when
``flightsim.envs.p2d`` exists, agent-transitions/s of each algorithm (and MADDPG) training on P2D
with its P2D preset (``policies/presets/p2d/``), 6 and 20 UAVs (``--p2d-counts``; skipped with a
message otherwise).

The JSON object is printed on one line of stdout (progress goes to stderr). The smallest run
(tests/test_bench.py): ``--algos ddpg --off-steps 10 --off-chunk 10 --p2d-counts 6 --p2d-warmup 4
--p2d-steps 4``, which times ten DDPG updates per side and one batched P2D step per algorithm.
"""

from __future__ import annotations

import glob
import importlib.util
import os
import sys
import time
from pathlib import Path
from typing import Any

# one thread for numpy's BLAS too (our acting forwards run in numpy), before numpy loads it
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _cli import Parser, emit, note, positive_int  # noqa: E402

from policies.base import algo_module, from_env_actions  # noqa: E402
from policies.buffers import copies_reset, true_next_obs  # noqa: E402
from policies.config import build_config, load_config  # noqa: E402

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


def _loop(agent: Any, env: Any, steps: int, obs: Any = None) -> Any:
    """The training loop of policies.train without logging/eval (the part both libraries share).

    Starts from ``obs`` (a fresh ``env.reset(seed=0)`` when None); returns the last obs."""
    obs = env.reset(seed=0) if obs is None else obs
    b, n = env.num_envs, env.num_agents
    ones = np.ones((b, n), bool)
    for _ in range(steps // b):
        a = agent.act(obs, ones)
        st = env.step(a)
        nxt = true_next_obs(st.obs, st.info, copies_reset(st.terminated, st.truncated, st.active))
        agent.observe(obs, from_env_actions(a, agent.spec), st, nxt)
        obs = st.obs
    return obs


class Ours:
    """Our ``algo`` on Pendulum-v1, warmed up; ``run(steps)`` continues the run, returns seconds."""

    def __init__(self, algo: str) -> None:
        from policies.gym_adapter import GymBatched

        self.env = GymBatched("Pendulum-v1", 1)
        cfg = build_config(algo_module(algo).Config, dict(OURS[algo]))
        self.agent = algo_module(algo).Agent(self.env.spec, self.env.num_envs, self.env.num_agents, cfg, 0)
        self.obs = _loop(self.agent, self.env, WARMUP) if algo in ("sac", "ddpg", "maddpg") else None

    def run(self, steps: int) -> float:
        t = time.perf_counter()
        self.obs = _loop(self.agent, self.env, steps, self.obs)
        return time.perf_counter() - t


class SB3:
    """Stable-Baselines3 (sb3-contrib for TRPO) with the same sizes, warmed up like :class:`Ours`."""

    def __init__(self, algo: str) -> None:
        from stable_baselines3 import DDPG, PPO, SAC

        if algo == "sac":
            self.model: Any = SAC(
                "MlpPolicy", "Pendulum-v1", learning_starts=WARMUP, batch_size=256, seed=0, device="cpu"
            )
        elif algo == "ddpg":
            self.model = DDPG("MlpPolicy", "Pendulum-v1", learning_starts=WARMUP, batch_size=256, seed=0, device="cpu")
        elif algo == "ppo":
            self.model = PPO("MlpPolicy", "Pendulum-v1", n_steps=2048, batch_size=64, n_epochs=10, seed=0, device="cpu")
        else:
            from sb3_contrib import TRPO

            self.model = TRPO("MlpPolicy", "Pendulum-v1", n_steps=2048, batch_size=128, seed=0, device="cpu")
        self.fresh = True
        if algo in ("sac", "ddpg"):
            self.model.learn(WARMUP)
            self.fresh = False

    def run(self, steps: int) -> float:
        t = time.perf_counter()
        self.model.learn(steps, reset_num_timesteps=self.fresh)
        self.fresh = False
        return time.perf_counter() - t


def compare(algo: str, steps: int, chunk: int) -> dict[str, Any]:
    """Steps/s of ours and SB3 over ``steps`` timed steps each, run in alternating chunks of ``chunk``."""
    rounds = max(1, steps // chunk)
    ours, sb3 = Ours(algo), SB3(algo)
    t_ours = t_sb3 = 0.0
    per_round: list[float] = []
    for r in range(rounds):
        if r % 2 == 0:
            a = ours.run(chunk)
            b = sb3.run(chunk)
        else:
            b = sb3.run(chunk)
            a = ours.run(chunk)
        t_ours, t_sb3 = t_ours + a, t_sb3 + b
        per_round.append(b / a)
    n = chunk * rounds
    o, s = n / t_ours, n / t_sb3
    q = np.quantile(per_round, [0.0, 0.5, 1.0]).round(2).tolist()
    return {"ours": round(o, 1), "sb3": round(s, 1), "ratio": round(o / s, 2), "chunk_ratio_min_median_max": q}


def breakdown(algo: str, steps: int) -> dict[str, float]:
    """Our microseconds per env step in act, env.step (with the final-obs bookkeeping), the storing
    part of observe, and update (the gradient work, amortised over the steps)."""
    ours = Ours(algo)
    agent, env = ours.agent, ours.env
    spent = {"act": 0.0, "env": 0.0, "store": 0.0, "update": 0.0}
    update = agent.update

    def timed_update(*args: Any) -> Any:
        t = time.perf_counter()
        out = update(*args)
        spent["update"] += time.perf_counter() - t
        return out

    agent.update = timed_update
    obs = ours.obs if ours.obs is not None else env.reset(seed=0)
    ones = np.ones((1, 1), bool)
    t_all = time.perf_counter()
    for _ in range(steps):
        t0 = time.perf_counter()
        a = agent.act(obs, ones)
        t1 = time.perf_counter()
        st = env.step(a)
        nxt = true_next_obs(st.obs, st.info, copies_reset(st.terminated, st.truncated, st.active))
        t2 = time.perf_counter()
        agent.observe(obs, from_env_actions(a, agent.spec), st, nxt)
        t3 = time.perf_counter()
        spent["act"] += t1 - t0
        spent["env"] += t2 - t1
        spent["store"] += t3 - t2
        obs = st.obs
    total = time.perf_counter() - t_all
    spent["store"] -= spent["update"]
    out = {k: round(v / steps * 1e6, 1) for k, v in spent.items()}
    out["total"] = round(total / steps * 1e6, 1)
    return out


def p2d_section(algos: list[str], steps: int, counts: list[int], warmup: int = 400) -> dict[str, Any]:
    """Agent-transitions/s of each algorithm (and MADDPG) training on P2D with its P2D preset
    (policies/presets/p2d/), 4 copies, per fleet size in ``counts``: ``warmup`` then ``steps`` env
    transitions per copy-batch (multiples of 4)."""
    if importlib.util.find_spec("flightsim.envs.p2d") is None:
        note("p2d: flightsim.envs.p2d does not exist yet; skipping the P2D agent-transitions/s section")
        return {"skipped": "flightsim.envs.p2d not available"}
    from flightsim import envs

    out: dict[str, Any] = {}
    for n in counts:
        files = sorted(glob.glob(str(ROOT / f"scenarios/p2d/*_n{n}.toml"))) or sorted(
            glob.glob(str(ROOT / f"scenarios/**/*n{n}*.toml"), recursive=True)
        )
        if not files:
            note(f"p2d: no scenario with {n} UAVs found (scenarios/**/*n{n}*.toml); skipping")
            out[f"n{n}"] = {"skipped": "no scenario"}
            continue
        row: dict[str, Any] = {"scenario": str(Path(files[0]).relative_to(ROOT))}
        for algo in [*algos, "maddpg"]:
            env = envs.make_batched("p2d", scenario=files[0], num_envs=4)
            # the P2D preset, as `swarm train --env p2d` trains (batch sizes, update ratio, critic)
            cfg, _ = load_config(algo_module(algo).Config, "p2d", algo, {"num_envs": 4})
            agent = algo_module(algo).Agent(env.spec, env.num_envs, env.num_agents, cfg, 0)
            _loop(agent, env, warmup)
            t = time.perf_counter()
            _loop(agent, env, steps)
            done = steps // env.num_envs * env.num_envs  # what _loop stepped
            row[algo] = round(done * env.num_agents / (time.perf_counter() - t), 1)
            env.close()
        out[f"n{n}"] = row
    return out


def main() -> int:
    ap = Parser(description="ours vs SB3 training throughput on Pendulum-v1")
    ap.add_argument("--algos", default="sac,ddpg,ppo,trpo", help=f"comma-separated, of {','.join(OURS)}")
    ap.add_argument("--off-steps", type=positive_int, default=2000, help="timed steps for SAC/DDPG (each side)")
    ap.add_argument(
        "--on-steps", type=positive_int, default=16384,
        help="timed steps for PPO/TRPO (each side; whole 2048-step rollouts, at least one)",
    )  # fmt: skip
    ap.add_argument("--off-chunk", type=positive_int, default=100, help="steps per alternating chunk for SAC/DDPG")
    ap.add_argument("--breakdown", action="store_true", help="also time the parts of our loop (us per env step)")
    ap.add_argument(
        "--p2d-steps", type=positive_int, default=400,
        help="timed env steps per algorithm on P2D (4 copies a batch: a multiple of 4)",
    )  # fmt: skip
    ap.add_argument("--p2d-warmup", type=positive_int, default=400, help="untimed env steps per algorithm on P2D first")
    ap.add_argument("--p2d-counts", type=positive_int, nargs="+", default=[6, 20], help="P2D fleet sizes")
    ap.add_argument("--no-p2d", action="store_true", help="skip the P2D section")
    args = ap.parse_args()
    algos = args.algos.split(",")
    unknown = [a for a in algos if a not in OURS]
    if unknown:
        ap.error(f"argument --algos: unknown {','.join(unknown)!r}; expected some of {','.join(OURS)}")
    if args.p2d_steps < 4:
        ap.error(f"argument --p2d-steps: expected at least 4 (one step of the 4 copies), got {args.p2d_steps}")
    torch.set_num_threads(1)
    res: dict[str, Any] = {"env": "Pendulum-v1", "torch_threads": 1, "device": "cpu", "steps_per_s": {}}
    for algo in algos:
        off = algo in ("sac", "ddpg")
        # an on-policy chunk is one whole 2048-step rollout and its update (SB3 always finishes one)
        res["steps_per_s"][algo] = compare(
            algo, args.off_steps if off else args.on_steps, args.off_chunk if off else 2048
        )
        note(f"{algo} {res['steps_per_s'][algo]}")
    if args.breakdown:
        res["ours_us_per_step"] = {}
        for algo in algos:
            res["ours_us_per_step"][algo] = breakdown(algo, 500 if algo in ("sac", "ddpg") else 4096)
            note(f"{algo} {res['ours_us_per_step'][algo]}")
    if not args.no_p2d:
        res["p2d_agent_transitions_per_s"] = p2d_section(algos, args.p2d_steps, args.p2d_counts, args.p2d_warmup)
    emit(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
