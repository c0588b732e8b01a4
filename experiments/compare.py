"""The comparison study in one call (``swarm compare``): plan a preset, run what is not done, write the report.

::

    from experiments.compare import compare
    result = compare("tiny", Path("runs/tiny"))     # a shipped preset name or a compare_*.toml path
    result.report                                    # runs/tiny/report.md

Raises :class:`experiments.study.StudyError` (one line) on a bad preset or setup.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from experiments.report import build_report
from experiments.study import SHIPPED_POLICIES, StudyPreset, StudyRun, Unit, load_preset, plan, run_study


@dataclass
class CompareResult:
    preset: StudyPreset
    units: list[Unit]
    run: StudyRun | None
    """What ran (None with report_only)."""
    report: Path
    """The report.md written."""
    out: Path


def default_out(preset: StudyPreset) -> Path:
    """runs/compare_<name>__<UTC time>/."""
    return Path("runs") / f"compare_{preset.name}__{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"


def compare(
    preset: str | Path | StudyPreset,
    out: Path | None = None,
    *,
    seeds: int | None = None,
    reuse: Path | bool | None = None,
    workers: int = 0,
    ray_address: str | None = None,
    progress: bool = True,
    report_only: bool = False,
) -> CompareResult:
    """Plan the preset, run every unit not done yet, then write out/report.md (and study.json).

    seeds: replace the preset's seed count. reuse: evaluate shipped policies instead of training
    (True: policies/shipped; a path: that folder). workers / ray_address: as :func:`run_study`.
    report_only: rebuild the report from the finished units, run nothing.
    """
    p = preset if isinstance(preset, StudyPreset) else load_preset(str(preset))
    if seeds is not None:
        p = p.with_seeds(seeds)
    reuse_dir = None if reuse is None or reuse is False else (SHIPPED_POLICIES if reuse is True else Path(reuse))
    units = plan(p, reuse_dir)
    out = default_out(p) if out is None else out
    out.mkdir(parents=True, exist_ok=True)
    n_train = sum(u.kind == "train" for u in units)
    (out / "study.json").write_text(
        json.dumps(
            {
                "preset": p.as_dict(),
                "reuse": None if reuse_dir is None else str(reuse_dir),
                "units": len(units),
                "training_runs": n_train,
            },
            indent=2,
        )
        + "\n"
    )
    run = None
    if not report_only:
        desc = f"compare {p.name}"
        run = run_study(units, out, workers=workers, ray_address=ray_address, progress=progress, desc=desc)
    report = build_report(out, p, units, run, reuse_dir)
    return CompareResult(p, units, run, report, out)


__all__ = ["CompareResult", "compare", "default_out"]
