"""Figures of flown courses: top-down and side views with checkpoints and obstacles (like the paper's Figs 8, 9)."""

from __future__ import annotations

from pathlib import Path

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
