"""An evaluation's run folder: metrics.json, metrics.csv, trajectories.npz, episode figures, report.md.

:func:`write_evaluation` is what ``swarm evaluate`` writes for each (policy, scenario) it flies.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.evaluation import CSV_COLUMNS, Evaluation, csv_rows, episode_paths, metrics_document, trajectory_arrays
from experiments.plots import course_figure, p2d_figure

MAX_FIGURES = 3
"""Episodes drawn as figures (the first ones)."""


def write_evaluation(ev: Evaluation, out: Path, scenario_file: str | Path, policy_file: str, seed: int,
                     sidecar: dict[str, Any], overrides: Sequence[str] = ()) -> Path:  # fmt: skip
    """Write the run folder ``out`` of one evaluation (seeds ``seed``, ``seed + 1``, ...); returns report.md.

    overrides: the KEY.PATH=VALUE assignments the scenario was flown with (flightsim.scenario.
    apply_overrides): kept in metrics.json and atop the scenario.toml copy.
    """
    out.mkdir(parents=True, exist_ok=True)
    text = Path(scenario_file).read_text()
    if overrides:
        text = "".join(f"# flown with the override {o} (swarm evaluate --scenario-set)\n" for o in overrides) + text
    (out / "scenario.toml").write_text(text)
    policy_info = {k: sidecar.get(k) for k in ("algo", "env", "scenario", "run_dir", "seed", "checkpoint_step")}
    extra: dict[str, Any] = {"policy_file": str(policy_file), "policy_meta": policy_info, "seed": seed}
    if overrides:
        extra["scenario_overrides"] = list(overrides)
    doc = metrics_document(ev, extra)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    with open(out / "metrics.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        w.writerows(csv_rows(ev))
    arrays = trajectory_arrays(ev)
    np.savez_compressed(out / "trajectories.npz", **arrays)  # type: ignore[arg-type]
    figs = []
    for k in range(min(len(ev.episodes), MAX_FIGURES)):
        paths, outcomes = episode_paths(arrays, k)
        title = f"{ev.scenario.name}: {ev.policy_name}, episode {k} (seed {ev.episodes[k].seed})"
        if ev.env == "p2d":
            figs.append(p2d_figure(ev.scenario, paths, out / f"episode{k}.png", outcomes, ev.references, title))
        else:
            n = max(len(p) for p in paths)
            pos = np.stack([np.concatenate([p, np.repeat(p[-1:], n - len(p), axis=0)]) for p in paths])
            crashed = np.array([o == "crashed" for o in outcomes])
            figs.append(course_figure(ev.scenario, pos, out / f"episode{k}.png", title=title, crashed=crashed))
    report = out / "report.md"
    report.write_text(report_markdown(ev, [f.name for f in figs], policy_file, seed))
    return report


def report_markdown(ev: Evaluation, figs: list[str], policy_file: str, seed: int) -> str:
    """report.md of one evaluation: the summary over episodes, the UAVs of episode 0, the figures."""
    s = ev.summary()
    lines = [
        f"# {ev.scenario.name}: {ev.policy_name} ({ev.env})",
        "",
        f"Policy `{policy_file}`; {len(ev.episodes)} episode(s), "
        f"seeds {seed}..{seed + len(ev.episodes) - 1}; "
        f"{ev.n_uavs} UAVs; {ev.wall_s:.1f} s of wall time.",
        "",
        "Over episodes (swarm means per episode; ± the sample std; 95% interval from the t distribution):",
        "",
        "| metric | mean ± std | 95% CI |",
        "|---|---|---|",
    ]
    names = {
        "completion_time_s": "completion time (s, UAVs that completed)",
        "ohp": "OHP (1/m)",
        "dtg_m": "distance to goal (m)",
        "tdc_m": "total distance covered (m)",
        "av_m_s": "average velocity (m/s)",
        "path_over_reference": "path over A* reference",
        "steps": "steps",
        "completed": "UAVs completed",
        "crashed": "UAVs crashed",
        "return": "return per UAV",
    }
    for k, label in names.items():
        v = s[k]
        ci = "–" if v.ci_low is None else f"[{v.ci_low:.3f}, {v.ci_high:.3f}]"
        lines.append(f"| {label} | {v.fmt('.3f')} | {ci} |")
    lines += ["", "## UAVs of episode 0", ""]
    m = ev.episodes[0].metrics
    lines += [
        "| UAV | outcome | time (s) | steps | DTG (m) | TDC (m) | AV (m/s) | OHP (1/m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, u in enumerate(m.uavs):
        o = "–" if u.ohp is None else f"{u.ohp:.4f}"
        lines.append(
            f"| {i + 1} | {u.outcome} | {u.completion_mark} | {u.steps} | {u.dtg_m:.2f} | {u.tdc_m:.2f} | "
            f"{u.av_m_s:.3f} | {o} |"
        )
    lines += ["", "'X' crashed, '∞' stuck or out of time, as in the paper.", ""]
    for f in figs:
        lines += [f"![{f}]({f})", ""]
    return "\n".join(lines)
