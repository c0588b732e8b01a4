"""Choose a run's checkpoint on validation episodes: its best periodic evaluations' weights flown again.

    python scripts/select_checkpoint.py RUN_DIR [--top 5] [--episodes 20] [--seed 3000017] [--copies 1] [--json]

Takes the weights ``swarm train`` kept at the run's ``--top`` highest periodic evaluations
(``RUN_DIR/evals/``), flies each for ``--episodes`` episodes of validation seeds (the same episodes
for every candidate; a procedural run flies courses or maps of its training distribution that no
training episode, periodic evaluation or held-out case uses), prints a table of periodic and
validation success and collision rates, writes ``RUN_DIR/selection.json`` and names the chosen
step: success rate first, then fewer collisions, then return (:mod:`policies.checkpoint_select`).
Ship it with ``python scripts/ship_policy.py RUN_DIR --checkpoint STEP``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing


def _pct(row: dict[str, float], key: str) -> str:
    return f"{100 * row[key]:.1f} %" if key in row else "-"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="select_checkpoint.py", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path, help="a run folder of 'swarm train' with kept evaluation weights (evals/)")
    p.add_argument("--top", type=int, default=5, help="candidates: the highest periodic evaluations (default 5)")
    p.add_argument("--episodes", type=int, default=20, help="validation episodes per candidate (default 20)")
    p.add_argument("--seed", type=int, default=None, help="first validation seed (default 3000017)")
    p.add_argument("--copies", type=int, default=1, help="env copies stepped together (default 1)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object instead of a table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.top < 1 or args.episodes < 1 or args.copies < 1:
        p.error("--top, --episodes and --copies must be >= 1")
    if not args.run_dir.is_dir():
        print(f"select_checkpoint.py: run folder not found: {args.run_dir}", file=sys.stderr)
        return 2

    import torch
    from tqdm import tqdm

    from policies.checkpoint_select import VALIDATION_SEED, select_checkpoint
    from policies.train import TrainError, eval_steps

    torch.set_num_threads(1)
    total = min(args.top, len(eval_steps(args.run_dir)))
    bar = None if args.quiet or args.json or not total else tqdm(total=total, desc="candidates", unit="ckpt")
    try:
        res = select_checkpoint(args.run_dir, args.top, args.episodes,
                                VALIDATION_SEED if args.seed is None else args.seed, args.copies,
                                progress=None if bar is None else lambda i, row: bar.update(1))  # fmt: skip
    except TrainError as exc:
        print(f"select_checkpoint.py: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    (args.run_dir / "selection.json").write_text(json.dumps(res, indent=1) + "\n")
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{res['algo']} on {res['env']}: {len(res['candidates'])} candidates, {res['episodes']} validation "
          f"episodes each (seeds from {res['seed']}, {res['copies']} copies)\n")  # fmt: skip
    print("| step | periodic success | periodic collisions | validation success | validation collisions | "
          "validation mid-air | return |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for c in res["candidates"]:
        per, val = c["periodic"], c["validation"]
        mark = " **chosen**" if c["step"] == res["chosen"] else ""
        cells = [f"{c['step']:,}{mark}", _pct(per, "eval/success_rate"), _pct(per, "eval/collision_rate"),
                 _pct(val, "eval/success_rate"), _pct(val, "eval/collision_rate"),
                 _pct(val, "eval/uav_collision_rate"), f"{val['eval/return']:.2f}"]  # fmt: skip
        print("| " + " | ".join(cells) + " |")
    print(f"\nchosen: {res['chosen']} (written to {args.run_dir / 'selection.json'}); ship it with\n"
          f"  python scripts/ship_policy.py {args.run_dir} --checkpoint {res['chosen']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
