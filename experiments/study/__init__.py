"""The comparison study: the paper's experiment as resumable units of work.

- :mod:`experiments.study.schema`: the preset files (``compare_<name>.toml``) -> :class:`StudyPreset`;
- :mod:`experiments.study.planning`: a preset -> its train and evaluation :class:`Unit` objects, and
  which are done;
- :mod:`experiments.study.execution`: running units in-process, on a process pool or on Ray.

This package re-exports their public names, the study's API::

    preset = load_preset("tiny")
    run = run_study(plan(preset), Path("out/tiny"))
"""

from experiments.study.execution import StudyRun, load_results, run_study, run_unit
from experiments.study.planning import EVAL_SEED_BASE, RESULT, Unit, find_shipped, is_done, plan
from experiments.study.schema import (
    ALGOS,
    PRESETS_DIR,
    SHIPPED_POLICIES,
    SOURCE_ROOT,
    Course3DPart,
    P2DPart,
    StudyError,
    StudyPreset,
    load_preset,
    preset_path,
    shipped_presets,
)

__all__ = [
    "ALGOS",
    "EVAL_SEED_BASE",
    "PRESETS_DIR",
    "RESULT",
    "SHIPPED_POLICIES",
    "SOURCE_ROOT",
    "Course3DPart",
    "P2DPart",
    "StudyError",
    "StudyPreset",
    "StudyRun",
    "Unit",
    "find_shipped",
    "is_done",
    "load_preset",
    "load_results",
    "plan",
    "preset_path",
    "run_study",
    "run_unit",
    "shipped_presets",
]
