"""``swarm export RUN_DIR --out policy.onnx``: the run's actor as ONNX plus a JSON spec sidecar."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from swarmcli.errors import UserError


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "export",
        help="export a trained run's policy as ONNX with a JSON spec sidecar",
        description="Write the run's actor as ONNX (deterministic action: the mean or argmax; obs (batch, obs_dim) "
        "float32 -> action (batch, act_dim)) and OUT.json describing the observation and action spec, "
        "environment, algorithm, scenario and training run. onnxruntime alone runs it (deploy.onnx_policy).",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a run folder written by 'swarm train'")
    p.add_argument("--out", metavar="FILE", type=Path, default=None, help="ONNX file (default RUN_DIR/policy.onnx)")
    p.add_argument(
        "--checkpoint", type=checkpoint_choice, default="last", metavar="{last,best,STEP}",
        help="'last': the end of training (default); 'best': the run's best periodic evaluation (best.pt); "
        "STEP: the weights of the evaluation at that env step (RUN_DIR/evals/, 'swarm train' keeps them)",
    )
    p.set_defaults(func=run)


def checkpoint_choice(value: str) -> str:
    """argparse type of --checkpoint: 'last', 'best' or an evaluation's env step (digits, commas allowed)."""
    v = value.replace(",", "").replace("_", "")
    if v in ("last", "best") or v.isdigit():
        return v
    raise argparse.ArgumentTypeError(f"expected 'last', 'best' or an evaluation's env step, got {value!r}")


def run(args: argparse.Namespace) -> int:
    if not args.run_dir.is_dir():
        raise UserError(f"run folder not found: {args.run_dir}")
    out = args.out if args.out is not None else args.run_dir / "policy.onnx"
    from policies.export import export_run
    from policies.train import TrainError

    try:
        meta = export_run(args.run_dir, out, args.checkpoint)
    except TrainError as exc:
        raise UserError(str(exc)) from None
    s = meta["spec"]
    kind = f"{s['act_dim']} x {s['n_choices']} choices" if s["discrete"] else f"{s['act_dim']} continuous"
    print(f"policy: {out} ({meta['algo']} on {meta['env']}, obs {s['obs_dim']} -> action {kind}; spec in {out}.json)")
    return 0
