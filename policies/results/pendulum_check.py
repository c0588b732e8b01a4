"""Rerun the known-answer check: each algorithm on Pendulum-v1 at SB3's step budget, 3 seeds.

    .venv/bin/python -m policies.results.pendulum_check [--algos sac,ddpg,ppo,trpo] [--seeds 0,1,2]

Trains with the gym.toml presets (one torch thread each, one run at a time), evaluates the final
policy deterministically over 10 episodes, and writes policies/results/pendulum.json with the
per-seed returns, their mean and the SB3 2.9 reference. Pass mark: mean >= -250. Takes about 25
minutes on one core (SAC and DDPG dominate).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from policies.train import TrainSpec, train

BUDGETS = {"sac": 15_000, "ddpg": 15_000, "ppo": 100_000, "trpo": 100_000}
SB3 = {"sac": -121.0, "ddpg": -169.0, "ppo": -152.0, "trpo": -178.0}
PASS = -250.0
OUT = Path(__file__).with_name("pendulum.json")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algos", default="sac,ddpg,ppo,trpo")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    results.setdefault("algorithms", {})
    for algo in args.algos.split(","):
        rows = []
        for seed in seeds:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                s = train(
                    TrainSpec(
                        env="gym:Pendulum-v1",
                        algo=algo,
                        steps=BUDGETS[algo],
                        out=Path(tmp) / "run",
                        seed=seed,
                        eval_every=BUDGETS[algo],
                        eval_episodes=10,
                        tensorboard=False,
                        progress=False,
                    )
                )
            rows.append(
                {"seed": seed, "eval_return": round(s["eval_return"], 2), "wall_s": round(time.perf_counter() - t0, 1)}
            )
            print(algo, rows[-1], flush=True)
        mean = sum(r["eval_return"] for r in rows) / len(rows)
        results["algorithms"][algo] = {
            "steps": BUDGETS[algo],
            "seeds": rows,
            "mean_eval_return": round(mean, 2),
            "sb3_2.9_reference": SB3[algo],
            "pass": mean >= PASS,
        }
        results["pass_mark"] = PASS
        results["how"] = (
            "python -m policies.results.pendulum_check; presets policies/presets/gym.toml; final deterministic "
            "policy, 10 evaluation episodes per seed; torch 1 thread, CPU"
        )
        args.out.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
