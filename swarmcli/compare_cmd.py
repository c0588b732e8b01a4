"""``swarm compare``: the paper's comparison study (train, evaluate, report), resumable, local pool or Ray.

Every unit (a training run, or a cell = env x map x swarm size x algo x seed) writes its own
folder under ``--out``; a rerun skips the finished ones. The report (report.md with the paper's
Tables 4-7 and A1-A7 beside ours, Figs 6-9, training curves, statistics over seeds, a generated
summary) and the raw CSV/JSON are rebuilt at the end of every run.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from swarmcli.errors import RunFailed, UserError


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "compare",
        help="run the paper's comparison study (5 algorithms, P2D and Course3D) and write its report",
        description="Train (or, with --reuse, take shipped policies) and evaluate DDPG, SAC, PPO, TRPO and MADDPG on "
        "P2D maps and swarm sizes and on Course3D over K seeds, as the preset says (beside them the scripted "
        "baseline, which needs no training), then write DIR/report.md with the paper's tables beside ours, the "
        "figures, statistics over seeds and the raw data. Resumable: each "
        "cell writes its own result and a rerun skips finished cells. Presets: experiments/presets/"
        "compare_<name>.toml (tiny: a minute; quick: under an hour; paper: the full study, hundreds of core-hours).",
    )
    p.add_argument(
        "--preset", metavar="NAME|FILE", default="quick", help="tiny, quick, paper or a preset .toml (default quick)"
    )
    p.add_argument(
        "--seeds",
        metavar="K",
        type=int,
        default=None,
        help="independent seeds (default: the preset's; the paper used 6)",
    )
    p.add_argument(
        "--reuse",
        metavar="DIR",
        nargs="?",
        const="",
        default=None,
        help="fly shipped policies (DIR/<env>/<algo>.onnx, default policies/shipped) instead of training",
    )
    p.add_argument(
        "--out", metavar="DIR", type=Path, default=None, help="study folder (default runs/compare_<preset>__<time>/)"
    )
    p.add_argument(
        "--workers",
        metavar="W",
        type=int,
        default=0,
        help="local worker processes (default: one per CPU; 1: in this process)",
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run the cells on the Ray cluster at ADDRESS (e.g. 10.0.0.5:6379 or auto; a cluster with token auth "
        "needs RAY_AUTH_TOKEN set, as for any Ray client)",
    )
    p.add_argument("--report-only", action="store_true", help="rebuild the report from the finished cells; run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments.compare import compare
    from experiments.study import StudyError

    if args.seeds is not None and args.seeds < 1:
        raise UserError(f"--seeds: expected a positive integer, got {args.seeds}")
    if args.workers < 0:
        raise UserError(f"--workers: expected 0 (one per CPU) or more, got {args.workers}")
    reuse = None if args.reuse is None else (Path(args.reuse) if args.reuse else True)
    try:
        res = compare(args.preset, args.out, seeds=args.seeds, reuse=reuse, workers=args.workers,
                      ray_address=args.ray, progress=not args.quiet, report_only=args.report_only)  # fmt: skip
    except StudyError as exc:
        raise UserError(str(exc)) from None
    result, units, report = res.run, res.units, res.report
    if result is not None:
        n_train = sum(u.kind == "train" for u in units)
        print(
            f"study {res.preset.name}: {len(units)} cells ({n_train} training runs, {len(units) - n_train} "
            f"evaluations): {result.skipped} already done, {result.ran} ran, {len(result.failed)} failed; "
            f"{result.wall_s:.1f} s"
        )
    print(f"report: {report}")
    if result is not None and result.failed:
        first = sorted(result.failed.items())[0]
        raise RunFailed(
            f"{len(result.failed)} of {len(units)} cells failed (first: {first[0]}: {first[1]}); see {report}"
        )
    return 0
