"""``swarm train``: train DDPG, SAC, PPO, TRPO or MADDPG on a swarm env or any Gymnasium id.

Writes a run folder (default ``runs/<scenario>__<algo>__<seed>__<time>/``) with the resolved
config, CSV and TensorBoard logs, periodic evaluations and an atomically rewritten checkpoint;
``--resume DIR`` continues it. torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

from swarmcli.errors import UserError
from swarmcli.runs import new_run_dir

ALGOS = ("ddpg", "sac", "ppo", "trpo", "maddpg")


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "train",
        help="train an RL policy (ddpg, sac, ppo, trpo, maddpg) and write a run folder",
        description="Train one algorithm on an environment: 'p2d' (with --scenario or --worlds procedural) or "
        "'course3d' with --scenario, "
        "'gym:<Gymnasium id>' (e.g. gym:Pendulum-v1) or a toy check env (toy:bandit, toy:bandit-discrete, "
        "toy:signal). Defaults come from policies/presets/ (the paper's Table 2); --set overrides them. "
        "Steps count env steps summed over the copies stepped together, as Stable-Baselines3 counts them.",
    )
    p.add_argument("--env", metavar="ENV", help="p2d, course3d, gym:<id> or toy:<name>")
    p.add_argument("--algo", metavar="ALGO", help=f"one of: {', '.join(ALGOS)}")
    p.add_argument(
        "--scenario", metavar="FILE", help="scenario .toml (required for course3d, and for p2d without --worlds)"
    )
    p.add_argument(
        "--worlds",
        choices=("scenario", "procedural"),
        default=None,
        help="'procedural': a new world every episode of every copy instead of one --scenario's; p2d draws "
        "obstacles, swarm size, starts and goals (flightsim/envs/presets/p2d_worlds.toml), course3d draws the "
        "checkpoint loop, obstacles, starts and turbulence with --scenario as the template of the rest "
        "(flightsim/course_gen.py); the test maps and courses are never drawn",
    )
    p.add_argument(
        "--allow-test-map",
        action="store_true",
        help="train on a P2D test map anyway (the paper's ten maps and scenarios/p2d/heldout are refused)",
    )
    p.add_argument("--steps", metavar="N", type=int, help="total env steps to train for (with --resume: the new total)")
    p.add_argument("--seed", metavar="S", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--out", metavar="DIR", type=Path, help="run folder (default runs/<scenario>__<algo>__<seed>__<time>/)"
    )
    p.add_argument("--resume", metavar="DIR", type=Path, help="continue the run in DIR from its checkpoint")
    p.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides", help="override a config field"
    )
    p.add_argument(
        "--env-opt", metavar="KEY=VALUE", action="append", default=[], help="extra env option (e.g. num_agents=6)"
    )
    p.add_argument(
        "--eval-every", metavar="N", type=int, default=0,
        help="env steps between evaluations (default: 10 per run; with --resume the run's)",
    )  # fmt: skip
    p.add_argument("--eval-episodes", metavar="K", type=int, default=None,
                   help="episodes per evaluation (default 5; with --resume the run's)")  # fmt: skip
    p.add_argument(
        "--checkpoint-every",
        metavar="N",
        type=int,
        default=0,
        help="env steps between checkpoints (default: 10 per run; with --resume the run's)",
    )
    p.add_argument("--threads", metavar="T", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--no-tensorboard", action="store_true", help="write the CSV log only")
    p.add_argument("--no-eval-weights", action="store_true",
                   help="keep no weights of each evaluation in RUN/evals/ (best.pt is still kept)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _kv(items: list[str], what: str) -> dict[str, Any]:
    from policies.config import ConfigError, parse_override

    out = {}
    for text in items:
        try:
            k, v = parse_override(text)
        except ConfigError as exc:
            raise UserError(str(exc).replace("--set", what)) from None
        out[k] = v
    return out


def _run_name(env: str, scenario: str | None, worlds: str | None = None) -> str:
    if worlds == "procedural":
        return f"{env}-procedural"
    if scenario:
        return Path(scenario).stem
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", env)


def run(args: argparse.Namespace) -> int:
    import json

    if args.resume is not None:
        if not (args.resume / "run.json").is_file():
            raise UserError(f"--resume {args.resume}: not a training run folder (no run.json)")
        meta = json.loads((args.resume / "run.json").read_text())
        steps = args.steps if args.steps is not None else int(meta["steps"])
        env, algo, out = meta["env"], meta["algo"], args.resume
        if args.overrides or args.env_opt or args.worlds:
            raise UserError("--set, --env-opt and --worlds cannot change a resumed run (its config is in run.json)")
    else:
        if not args.env:
            raise UserError("--env is required (p2d, course3d, gym:<id> or toy:<name>)")
        if not args.algo:
            raise UserError(f"--algo is required (one of: {', '.join(ALGOS)})")
        if args.steps is None:
            raise UserError("--steps N is required")
        env, algo, steps = args.env, args.algo.lower(), args.steps
        out = args.out
        if out is not None and (out / "checkpoint.pt").exists():
            raise UserError(f"--out {out} already holds a run; continue it with --resume {out} or pick another folder")
    if algo not in ALGOS:
        raise UserError(f"unknown --algo {algo!r}; expected one of: {', '.join(ALGOS)}")
    if steps < 1:
        raise UserError(f"--steps must be a positive integer, got {steps}")
    if args.scenario is not None and not Path(args.scenario).is_file():
        raise UserError(f"scenario file not found: {args.scenario}")
    if args.eval_episodes is not None and args.eval_episodes < 1:
        raise UserError("--eval-episodes must be >= 1")
    if args.threads < 1 or args.eval_every < 0 or args.checkpoint_every < 0:
        raise UserError("--threads must be >= 1; --eval-every, --checkpoint-every >= 0")

    from policies.train import TrainError, TrainSpec, train

    overrides = _kv(args.overrides, "--set")
    env_opts = _kv(args.env_opt, "--env-opt")
    if args.worlds is not None and args.resume is None:
        if env not in ("p2d", "course3d"):
            raise UserError(f"--worlds: procedural worlds exist for --env p2d and course3d, not {env}")
        if args.worlds == "procedural" and env == "p2d" and args.scenario is not None:
            raise UserError("--worlds procedural draws its own P2D worlds: drop --scenario")
        env_opts["worlds"] = args.worlds
    if out is None:
        out = new_run_dir(_run_name(env, args.scenario, env_opts.get("worlds")), algo, args.seed)
    job = TrainSpec(
        env=env,
        algo=algo,
        steps=steps,
        out=out,
        seed=args.seed,
        scenario=args.scenario,
        overrides=overrides,
        env_options=env_opts,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes or 0,
        checkpoint_every=args.checkpoint_every,
        tensorboard=not args.no_tensorboard,
        keep_evals=not args.no_eval_weights,
        progress=not args.quiet,
        threads=args.threads,
        resume=args.resume is not None,
        allow_test_map=args.allow_test_map,
    )
    try:
        summary = train(job)
    except TrainError as exc:
        raise UserError(str(exc)) from None
    if summary.get("interrupted"):
        print(f"interrupted at step {summary['step']}: checkpoint written; continue with "
              f"swarm train --resume {summary['run_dir']} --steps {job.steps}")  # fmt: skip
        return 130
    ev = summary["eval_return"]
    print(
        f"run: {summary['run_dir']} ({summary['step']} steps, eval return {ev:.2f})"
        if ev is not None
        else f"run: {summary['run_dir']}"
    )
    return 0
