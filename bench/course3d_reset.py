"""Benchmark: the cost of a procedural Course3D reset against a scenario reset and an episode's stepping.

Times, in one process and in process CPU seconds (the machine is shared), ``Course3DCore.reset()``
with ``worlds="scenario"`` (the baseline: every reset rebuilds the JSBSim aircraft) and with
``worlds="procedural"`` (a new course from :mod:`flightsim.course_gen` on top), alternating the
two, and ``Course3DCore.step`` with zero actions; prints one JSON line with the means and the
reset cost as a share of an episode of ``--episode-steps`` steps.
Usage: ``python bench/course3d_reset.py [--resets K] [--steps S] [--episode-steps E]``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cli import Parser, emit, positive_int  # noqa: E402

from flightsim.envs.course3d import Course3DCore  # noqa: E402


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--resets", type=positive_int, default=10, help="resets timed per mode")
    ap.add_argument("--steps", type=positive_int, default=300, help="steps timed")
    ap.add_argument("--episode-steps", type=positive_int, default=2500, help="steps of a typical episode (250 s)")
    args = ap.parse_args()
    scenario, procedural = Course3DCore(seed=1), Course3DCore(seed=1, worlds="procedural")
    t_s, t_p = [], []
    for _ in range(args.resets):
        for core, out in ((scenario, t_s), (procedural, t_p)):
            t0 = time.process_time()
            core.reset()
            out.append(time.process_time() - t0)
    zero = np.zeros((procedural.n, 2))
    t0 = time.process_time()
    for _ in range(args.steps):
        procedural.step(zero)
        if procedural.done:
            procedural.reset()
    step_s = (time.process_time() - t0) / args.steps
    episode_s = step_s * args.episode_steps
    emit({
        "reset_scenario_s": round(float(np.mean(t_s)), 4),
        "reset_procedural_s": round(float(np.mean(t_p)), 4),
        "step_s": round(step_s, 5),
        "episode_steps": args.episode_steps,
        "episode_s": round(episode_s, 2),
        "procedural_reset_share": round(float(np.mean(t_p)) / (episode_s + float(np.mean(t_p))), 4),
        "extra_over_scenario_share": round(float(np.mean(t_p) - np.mean(t_s)) / episode_s, 4),
    })


if __name__ == "__main__":
    main()
