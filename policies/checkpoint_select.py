"""Choose a run's checkpoint on validation episodes, not on the periodic evaluation that picked best.pt.

``best.pt`` is the weights of the highest periodic evaluation, a handful of episodes on the same
fixed seeds every time. Where the evaluation swings from one to the next with no trend (Course3D's
off-policy runs: DDPG between 0.33 and 0.80 over 25 evaluations), the highest is partly the luck of
those episodes, and the weights it picks are not the best the run had. :func:`select_checkpoint`
flies the kept weights (``evals/``, :data:`policies.train.EVALS`) of the ``top`` highest periodic
evaluations again on ``episodes`` validation episodes of seeds that neither training, the periodic
evaluation nor the held-out cases use (a procedural run: courses or maps of the training
distribution that no episode drew; the test courses and maps are never drawn), and ranks them by
success rate, then collision rate, then return. The chosen step is what ``swarm export
--checkpoint STEP`` and ``scripts/ship_policy.py --checkpoint STEP`` take.

The winner's validation score is still the best of ``top`` and overrates it a little; the held-out
evaluation after shipping is what measures it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from policies.train import (
    TrainError,
    agent_from_run,
    eval_score,
    eval_steps,
    eval_weights_path,
    evaluate,
    load_checkpoint,
    make_env,
)

VALIDATION_SEED = 3_000_017
"""First seed of the validation episodes (the periodic evaluation uses seed + 1,000,003 of the run's seed,
the critic check 2,000,003; training's episode seeds are drawn from 2^31)."""


def validation_rank(row: dict[str, float]) -> tuple[float, float, float]:
    """Order of validation results: success rate, then fewer collisions, then return (higher is better)."""
    return (row.get("eval/success_rate", 0.0), -row.get("eval/collision_rate", 0.0), row["eval/return"])


def periodic_candidates(run_dir: Path, top: int) -> list[tuple[int, dict[str, float]]]:
    """The ``top`` kept evaluations with the highest periodic scores: [(step, its periodic evaluation row)]."""
    rows = []
    for step in eval_steps(run_dir):
        ck = load_checkpoint(eval_weights_path(run_dir, step))
        rows.append((step, dict(ck.get("eval", {}))))
    if not rows:
        raise TrainError(f"{run_dir}: no kept evaluation weights (evals/: 'swarm train' writes them at evaluations)")
    rows.sort(key=lambda r: (eval_score(r[1]) if "eval/return" in r[1] else (0.0, 0.0), r[0]), reverse=True)
    return sorted(rows[:top])


def select_checkpoint(
    run_dir: Path,
    top: int = 5,
    episodes: int = 20,
    seed: int = VALIDATION_SEED,
    copies: int = 1,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Fly the ``top`` best periodic evaluations' weights of ``run_dir`` on ``episodes`` validation
    episodes (seeds ``seed``.. on ``copies`` env copies) and rank them (:func:`validation_rank`).

    Returns {"run", "episodes", "seed", "candidates": [{"step", "periodic": {...}, "validation": {...}}]
    in step order, "chosen": the step ranked first}; ``progress(i, candidate)`` after each one.
    """
    if top < 1 or episodes < 1 or copies < 1:
        raise ValueError("top, episodes and copies must be >= 1")
    run_dir = Path(run_dir)
    cands = periodic_candidates(run_dir, top)
    first, meta = agent_from_run(run_dir, str(cands[0][0]))
    options = {k: v for k, v in meta.get("env_options", {}).items() if k != "workers"}
    env = make_env(meta["env"], copies, meta.get("scenario"), options)
    out: list[dict[str, Any]] = []
    try:
        for i, (step, periodic) in enumerate(cands):
            agent = first if i == 0 else agent_from_run(run_dir, str(step))[0]
            row = {"step": step, "periodic": periodic, "validation": evaluate(agent, env, episodes, seed)}
            out.append(row)
            if progress is not None:
                progress(i, row)
    finally:
        if hasattr(env, "close"):
            env.close()
    chosen = max(out, key=lambda r: validation_rank(r["validation"]))["step"]
    return {"run": str(run_dir), "algo": meta["algo"], "env": meta["env"], "episodes": episodes, "seed": seed,
            "copies": copies, "candidates": out, "chosen": chosen}  # fmt: skip
