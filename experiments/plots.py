"""Figures of flown courses and of the comparison study (the paper's Figs 6-9 and training curves).

:func:`course_figure`: one 3D run, top and side views with checkpoints and obstacles.
:func:`p2d_figure` / :func:`p2d_panels`: P2D trajectories over the map with softly shaded A*
references (Fig 6). :func:`map_bars`: per-map DTG, TDC and AV bars (Fig 7).
:func:`course3d_comparison`: every algorithm's 3D trajectories, top and side views (Figs 8, 9).
:func:`training_curves`: evaluation return over training steps with the spread over seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; no display on SITL hosts

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from flightsim.scenario import ResolvedObstacle, Scenario, resolve_obstacles, to3  # noqa: E402


def _footprint(ob: ResolvedObstacle) -> np.ndarray:
    """(M, 2) outline of an obstacle seen from above (east, north) for plotting."""
    if ob.shape == "box":
        assert ob.size_m is not None
        h = 0.5 * ob.size_m
        corners = np.array([[sx * h[0], sy * h[1], 0.0] for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        pts = ob.center_ned_m + corners @ ob.rot_ned_body.T
        return pts[:, [1, 0]]
    a = np.linspace(0, 2 * np.pi, 32)
    pts = ob.center_ned_m + ob.radius_m * np.stack([np.cos(a), np.sin(a), 0 * a], axis=1)
    return pts[:, [1, 0]]


def course_figure(
    scn: Scenario,
    pos_ned_m: np.ndarray,
    out_path: Path,
    title: str = "",
    crashed: np.ndarray | None = None,
) -> Path:
    """Top-down (east, north) and side (path distance, altitude) views of N trajectories (N, T, 3)."""
    fig, (top, side) = plt.subplots(1, 2, figsize=(14, 6), gridspec_kw={"width_ratios": [1.1, 1]})
    obstacles = resolve_obstacles(scn)
    for ob in obstacles:
        top.add_patch(Polygon(_footprint(ob), closed=True, color="0.55", alpha=0.7, lw=0))
    cps = [to3(c.pos_ned_m) for c in scn.course.checkpoints]
    goal = scn.course.goal
    for k, (c, cp) in enumerate(zip(cps, scn.course.checkpoints, strict=True)):
        top.add_patch(Circle((c[1], c[0]), cp.radius_m, fill=False, ec="tab:green", lw=1.2))
        top.annotate(str(k + 1), (c[1], c[0]), ha="center", va="center", fontsize=7, color="tab:green")
    if goal is not None:
        g = to3(goal.pos_ned_m)
        top.add_patch(Circle((g[1], g[0]), goal.radius_m, fill=False, ec="tab:red", lw=1.8))
        top.annotate("goal", (g[1], g[0] + goal.radius_m * 1.3), ha="center", fontsize=8, color="tab:red")
    colors = plt.get_cmap("tab10")
    for i, p in enumerate(pos_ned_m):
        col = colors(i % 10)
        top.plot(p[:, 1], p[:, 0], color=col, lw=1.2, label=f"UAV {i}")
        top.plot(p[0, 1], p[0, 0], "o", color=col, ms=4)
        if crashed is not None and crashed[i]:
            top.plot(p[-1, 1], p[-1, 0], "x", color="k", ms=9, mew=2)
        along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1))])
        side.plot(along, -p[:, 2], color=col, lw=1.2)
        if crashed is not None and crashed[i]:
            side.plot(along[-1], -p[-1, 2], "x", color="k", ms=9, mew=2)
    w = scn.world
    top.set_xlim(w.east_m)
    top.set_ylim(w.north_m)
    top.set_aspect("equal")
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.set_title("top view")
    top.legend(loc="upper right", fontsize=7, ncol=2)
    side.set_xlabel("horizontal distance flown (m)")
    side.set_ylabel("altitude above origin (m)")
    side.set_title("side view (x marks a crash)")
    side.grid(alpha=0.3)
    for c in cps:
        side.axhline(-c[2], color="tab:green", alpha=0.15, lw=0.8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


# --- the comparison study's figures (the paper's Figs 6-9) ------------------------------------------

ALGO_COLORS = {
    "ddpg": "tab:blue",
    "sac": "tab:orange",
    "ppo": "tab:green",
    "trpo": "tab:red",
    "maddpg": "tab:purple",
    "scripted": "0.35",
}
"""One colour per algorithm (and the scripted baseline, grey) in every study figure."""


def _algo_color(algo: str, k: int) -> str:
    return ALGO_COLORS.get(algo, f"C{k % 10}")


def _save(fig: Any, out_path: Path) -> Path:
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


def draw_p2d(
    ax: Any,
    scn: Scenario,
    paths: list[np.ndarray],
    outcomes: list[str] | None = None,
    references: list[np.ndarray] | None = None,
    title: str = "",
) -> None:
    """One P2D panel: occupancy grid, softly shaded A* references, per-UAV paths (T_i, 2) [north, east] m.

    Starts are dots, goals circles, crashes black crosses (the paper's Fig 6).
    """
    from flightsim.scenario import goals as scn_goals

    w = scn.world
    if w.grid is not None:
        ax.imshow(
            w.grid.occupancy(),
            cmap="Greys",
            vmin=0,
            vmax=1.6,
            origin="upper",
            extent=(w.east_m[0], w.east_m[1], w.north_m[0], w.north_m[1]),
            interpolation="nearest",
        )
    colors = plt.get_cmap("tab10")
    for i, ref in enumerate(references or []):
        # the reference is wide and pale: the flown path reads on top of it
        ax.plot(ref[:, 1], ref[:, 0], color=colors(i % 10), lw=5, alpha=0.18, solid_capstyle="round")
    for g in scn_goals(scn)[: len(paths)]:
        gp = g.pos_ned_m
        ax.add_patch(Circle((gp[1], gp[0]), g.radius_m, fill=False, ec="tab:red", lw=1.0))
    for i, p in enumerate(paths):
        col = colors(i % 10)
        ax.plot(p[:, 1], p[:, 0], color=col, lw=1.1)
        ax.plot(p[0, 1], p[0, 0], "o", color=col, ms=3)
        if outcomes is not None and i < len(outcomes) and outcomes[i] == "crashed":
            ax.plot(p[-1, 1], p[-1, 0], "x", color="k", ms=7, mew=1.8)
    ax.set_xlim(w.east_m[0], w.east_m[1])
    ax.set_ylim(w.north_m[0], w.north_m[1])
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    if title:
        ax.set_title(title, fontsize=10)


def p2d_figure(
    scn: Scenario,
    paths: list[np.ndarray],
    out_path: Path,
    outcomes: list[str] | None = None,
    references: list[np.ndarray] | None = None,
    title: str = "",
) -> Path:
    """One P2D episode: see :func:`draw_p2d`."""
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_p2d(ax, scn, paths, outcomes, references, title)
    fig.tight_layout()
    return _save(fig, out_path)


def p2d_panels(
    scn: Scenario,
    panels: list[tuple[str, list[np.ndarray], list[str]]],
    references: list[np.ndarray],
    out_path: Path,
    title: str = "",
) -> Path:
    """Fig 6: one panel per algorithm, each (title, paths, outcomes), over the same map and references."""
    k = max(len(panels), 1)
    cols = min(k, 3)
    rows = (k + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 5 * rows), squeeze=False)
    for ax, (name, paths, outcomes) in zip(axes.flat, panels, strict=False):
        draw_p2d(ax, scn, paths, outcomes, references, name)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out_path)


def _reference_polyline(scn: Scenario) -> np.ndarray:
    """(K, 3) NED: the fleet's spawn centre (or first start), every checkpoint, then the goal."""
    from flightsim.scenario import start_poses

    pts = [to3(start_poses(scn)[0].pos_ned_m)]
    pts += [to3(c.pos_ned_m) for c in scn.course.checkpoints]
    if scn.course.goal is not None:
        pts.append(to3(scn.course.goal.pos_ned_m))
    return np.array(pts)


def course3d_comparison(
    scn: Scenario,
    per_algo: dict[str, list[np.ndarray]],
    out_top: Path,
    out_side: Path,
    title: str = "",
    labels: dict[str, str] | None = None,
) -> tuple[Path, Path]:
    """Figs 8 and 9: every algorithm's UAV paths (T_i, 3) NED m, one colour per algorithm
    (legend names from ``labels``, default the upper-cased key).

    Top view (east, north) with obstacles, numbered checkpoints and the reference polyline through
    them; side view (horizontal distance flown, altitude) with the checkpoints at their distance
    along the reference.
    """
    ref = _reference_polyline(scn)
    names = {a: (labels or {}).get(a, a.upper()) for a in per_algo}
    fig, top = plt.subplots(figsize=(8, 9))
    for ob in resolve_obstacles(scn):
        top.add_patch(Polygon(_footprint(ob), closed=True, color="0.6", alpha=0.7, lw=0))
    top.plot(ref[:, 1], ref[:, 0], color="k", lw=4, alpha=0.12, label="reference (checkpoint to checkpoint)")
    for k, cp in enumerate(scn.course.checkpoints):
        c = to3(cp.pos_ned_m)
        top.add_patch(Circle((c[1], c[0]), cp.radius_m, fill=False, ec="tab:green", lw=1.0))
        top.annotate(str(k + 1), (c[1], c[0]), ha="center", va="center", fontsize=7, color="tab:green")
    if scn.course.goal is not None:
        g = to3(scn.course.goal.pos_ned_m)
        top.add_patch(Circle((g[1], g[0]), scn.course.goal.radius_m, fill=False, ec="tab:red", lw=1.5))
    for k, (algo, paths) in enumerate(per_algo.items()):
        col = _algo_color(algo, k)
        for j, p in enumerate(paths):
            top.plot(p[:, 1], p[:, 0], color=col, lw=0.9, alpha=0.8, label=names[algo] if j == 0 else None)
    w = scn.world
    top.set_xlim(w.east_m[0], w.east_m[1])
    top.set_ylim(w.north_m[0], w.north_m[1])
    top.set_aspect("equal")
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.legend(loc="upper right", fontsize=8)
    top.set_title(f"{title}: top view" if title else "top view")
    fig.tight_layout()
    _save(fig, out_top)

    fig, side = plt.subplots(figsize=(11, 4.5))
    along_ref = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref[:, :2], axis=0), axis=1))])
    side.plot(along_ref, -ref[:, 2], color="k", lw=4, alpha=0.12, label="reference")
    side.plot(along_ref[1:-1], -ref[1:-1, 2], "o", mfc="none", color="tab:green", ms=6, label="checkpoints")
    for k, (algo, paths) in enumerate(per_algo.items()):
        col = _algo_color(algo, k)
        for j, p in enumerate(paths):
            along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1))])
            side.plot(along, -p[:, 2], color=col, lw=0.9, alpha=0.8, label=names[algo] if j == 0 else None)
    side.set_xlabel("horizontal distance (m)")
    side.set_ylabel("altitude above origin (m)")
    side.grid(alpha=0.3)
    side.legend(loc="upper right", fontsize=8, ncol=3)
    side.set_title(f"{title}: side view" if title else "side view")
    fig.tight_layout()
    _save(fig, out_side)
    return out_top, out_side


def map_bars(
    panels: list[tuple[str, dict[int, dict[str, tuple[float | None, float | None]]]]],
    algos: list[str],
    out_path: Path,
    paper: list[dict[int, dict[str, float | None]]] | None = None,
    title: str = "",
    labels: dict[str, str] | None = None,
) -> Path:
    """Fig 7: per-map grouped bars, one panel per metric (name, {map: {algo: (mean, std)}}); legend
    names from ``labels`` (default the upper-cased key).

    Error bars are the std over seeds; ``paper`` (same layout, values only) adds the paper's value
    as a black tick on each bar.
    """
    fig, axes = plt.subplots(len(panels), 1, figsize=(12, 3.4 * len(panels)), squeeze=False)
    width = 0.8 / max(len(algos), 1)
    for p_i, (ax, (name, data)) in enumerate(zip(axes[:, 0], panels, strict=True)):
        maps = sorted(data)
        x = np.arange(len(maps))
        for k, algo in enumerate(algos):
            means = [data[m].get(algo, (None, None))[0] for m in maps]
            stds = [data[m].get(algo, (None, None))[1] for m in maps]
            h = np.array([np.nan if v is None else v for v in means], dtype=float)
            e = np.array([0.0 if v is None else v for v in stds], dtype=float)
            off = x - 0.4 + width * (k + 0.5)
            spread = e if np.any(e > 0) else None  # no error bars with one seed
            name_k = (labels or {}).get(algo, algo.upper())
            ax.bar(off, h, width, yerr=spread, color=_algo_color(algo, k), label=name_k, capsize=2)
            if paper is not None:
                pv = [paper[p_i].get(m, {}).get(algo) for m in maps]
                ph = np.array([np.nan if v is None else v for v in pv], dtype=float)
                ax.plot(off, ph, "_", color="k", ms=9, mew=2, label="paper" if k == 0 else None)
        ax.set_xticks(x, [f"map {m}" for m in maps])
        ax.set_ylabel(name)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(ncol=len(algos) + 1, fontsize=8, loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out_path)


def training_curves(
    panels: list[tuple[str, dict[str, list[tuple[np.ndarray, np.ndarray]]]]],
    out_path: Path,
    ylabel: str = "evaluation return (mean per UAV)",
) -> Path:
    """Training curves, one panel per environment: (title, {algo: [(steps, returns) per seed]}).

    Each algorithm's seeds are interpolated onto a common step grid: the line is their mean, the
    band their min-max spread (a single seed draws the line alone).
    """
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.5), squeeze=False)
    for ax, (name, curves) in zip(axes[0], panels, strict=True):
        for k, (algo, runs) in enumerate(curves.items()):
            runs = [(np.asarray(s, float), np.asarray(r, float)) for s, r in runs if len(s)]
            if not runs:
                continue
            col = _algo_color(algo, k)
            # the seeds' common span only: no extrapolation before the first or after the last evaluation
            grid = np.linspace(max(s[0] for s, _ in runs), min(s[-1] for s, _ in runs), 100)
            ys = np.stack([np.interp(grid, s, r) for s, r in runs])
            ax.plot(
                grid,
                ys.mean(axis=0),
                color=col,
                lw=1.6,
                label=f"{algo.upper()} ({len(runs)} seed{'s' if len(runs) > 1 else ''})",
            )
            if len(runs) > 1:
                ax.fill_between(grid, ys.min(axis=0), ys.max(axis=0), color=col, alpha=0.2, lw=0)
        ax.set_title(name)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out_path)
