"""An off-policy run's critic against the discounted returns its deterministic actor earns.

    python scripts/critic_check.py RUN_DIR [--episodes 3] [--copies 1] [--seed 2000003] [--json]

Loads the run's last checkpoint (``checkpoint.pt``: the critic is saved there only), flies its
actor without exploration noise on the run's env (procedural worlds of the seed's draw for a
procedural run) and prints, for DDPG, SAC or MADDPG, the critic's mean Q of the actions taken
beside the mean Monte-Carlo return from there on, their bias and correlation, the same per quarter
of the agents' flights, and the critic's value of the last action before each collision
(:mod:`policies.critic_check`). A critic that overrates a collapsing policy shows a bias far above
zero; one that rates it right shows bias ~0 while the evaluation falls (the actor's fault).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="critic_check.py", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path, help="a run folder of 'swarm train' (ddpg, sac or maddpg)")
    p.add_argument("--episodes", type=int, default=3, help="episodes to fly (default 3)")
    p.add_argument("--copies", type=int, default=1, help="env copies stepped together (default 1)")
    p.add_argument("--seed", type=int, default=2_000_003, help="env seed (default 2000003)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.copies < 1:
        p.error("--episodes and --copies must be >= 1")

    import torch

    from policies.critic_check import critic_vs_returns
    from policies.train import TrainError, agent_from_run, make_env

    torch.set_num_threads(1)
    try:
        agent, meta = agent_from_run(args.run_dir, "last")
    except TrainError as exc:
        print(f"critic_check.py: {exc}", file=sys.stderr)
        return 2
    if not hasattr(agent, "q_values"):
        print(f"critic_check.py: {args.run_dir}: {meta['algo']} has no Q critic (ddpg, sac or maddpg)", file=sys.stderr)
        return 2
    options = {k: v for k, v in meta.get("env_options", {}).items() if k != "workers"}
    env = make_env(meta["env"], args.copies, meta.get("scenario"), options)
    try:
        res = critic_vs_returns(agent, env, args.episodes, args.seed)
    finally:
        if hasattr(env, "close"):
            env.close()
    res["run"], res["step"] = str(args.run_dir), meta["checkpoint_step"]
    if args.json:  # NaN (an empty quarter, no collisions) as null: strict JSON
        print(json.dumps(res, default=str).replace("NaN", "null"))
        return 0
    print(f"{meta['algo']} at {meta['checkpoint_step']:,} steps, gamma {res['gamma']}, {res['episodes']} episodes")
    rows = [("all", res), *((f"quarter {k + 1}", ph) for k, ph in enumerate(res["phases"]))]
    print(f"{'':>10} {'pairs':>7} {'Q':>8} {'return':>8} {'Q-G':>8} {'rel':>6} {'corr':>6}")
    for name, r in rows:
        print(f"{name:>10} {r['pairs']:>7} {r['q_mean']:>8.3f} {r['return_mean']:>8.3f} {r['bias']:>8.3f} "
              f"{r['rel_bias']:>6.2f} {r['corr']:>6.2f}")  # fmt: skip
    print(f"Q of the last action before a collision: {res['q_last_collision']:.3f} ({res['n_collisions']} collisions)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
