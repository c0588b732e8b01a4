"""The study's metrics from trajectories (:mod:`flightsim.episode`), whatever flew them (in-process or MAVLink).

Definitions follow the paper (section 4): OHP from ray proximities (4.2), distance to goal (4.3),
total distance covered (4.4), average velocity (4.5), completion time with crashed ('X') and stuck
('∞') UAVs marked, and per-checkpoint times and distances (Tables A1, A2). Pure numpy.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightsim.episode import Outcome, Trajectory

FloatArray = NDArray[np.float64]

_MIN_RAY_M = 1e-3  # a zero ray distance (touching) would make 1/d infinite


@dataclass(frozen=True)
class UavMetrics:
    """Metrics of one UAV's episode."""

    outcome: Outcome
    completion_time_s: float | None
    """Time to reach the final goal; None when it did not (see completion_mark)."""
    completion_mark: str
    """The paper's table entry: the time in seconds, 'X' for crashed, '∞' for stuck or timed out."""
    steps: int
    """Samples until the episode ended for this UAV."""
    duration_s: float
    ohp: float | None
    """Course-level obstacle-hitting probability (mean of segment means of per-step mean 1/d), 1/m."""
    ohp_segments: tuple[float, ...]
    dtg_m: float
    """Final distance to the goal, metres."""
    tdc_m: float
    """Total distance covered, metres."""
    av_m_s: float
    """Average velocity: TDC over the episode duration, m/s."""
    checkpoint_times_s: tuple[float, ...]
    """Time spent on each segment reached (from the previous checkpoint to this one), seconds."""
    checkpoint_distances_m: tuple[float, ...]
    """Path length flown on each segment reached, metres."""
    collisions: int
    hit: str
    """What the first collision hit ('obstacle', 'ground', 'uav'); '' for none."""
    path_over_reference: float | None
    """TDC over the A* reference path length, when there is one."""


@dataclass(frozen=True)
class RunMetrics:
    """Per-UAV metrics and their means over the swarm."""

    uavs: tuple[UavMetrics, ...]
    mean: dict[str, float | None] = field(default_factory=dict)
    """Mean over UAVs of each numeric metric (completion time over UAVs that completed)."""
    completed: int = 0
    crashed: int = 0
    collision_rate: float = 0.0
    """Collisions per UAV."""
    hits: dict[str, int] = field(default_factory=dict)
    """UAVs per kind of thing their first collision hit ('obstacle', 'ground', 'uav'), the kinds that occurred."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def proximity(ray_dist_m: FloatArray) -> FloatArray:
    """Per-step average proximity: mean over rays of 1/distance. (T, R) -> (T,), 1/m."""
    return np.asarray(np.mean(1.0 / np.maximum(ray_dist_m, _MIN_RAY_M), axis=-1))


def ohp(ray_dist_m: FloatArray, segment: NDArray[np.int64]) -> tuple[float | None, tuple[float, ...]]:
    """Course OHP and the segment OHPs: step proximities averaged per segment, then over segments."""
    p = proximity(ray_dist_m)
    segs = []
    for k in np.unique(segment):
        segs.append(float(p[segment == k].mean()))
    return (float(np.mean(segs)) if segs else None), tuple(segs)


def path_length_m(pos_m: FloatArray) -> float:
    """Sum of the distances between consecutive positions (T, D), metres."""
    if len(pos_m) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pos_m, axis=0), axis=1).sum())


def uav_metrics(tr: Trajectory) -> UavMetrics:
    """All metrics of one UAV's trajectory."""
    t0 = float(tr.time_s[0])
    duration = float(tr.time_s[-1] - t0)
    tdc = path_length_m(tr.pos_m)
    dtg = float(np.linalg.norm(tr.pos_m[-1] - tr.goal_m))
    done = tr.outcome == "done"
    completion = float(tr.reached_time_s[-1] - t0) if done and tr.reached_time_s else None
    mark = f"{completion:.2f}" if completion is not None else ("X" if tr.outcome == "crashed" else "∞")
    o, segs = ohp(tr.ray_dist_m, tr.segment) if tr.ray_dist_m is not None else (None, ())
    # per-checkpoint time and distance: from the previous reach (or the start) to this one
    times, dists = [], []
    prev_t = t0
    for t_reach in tr.reached_time_s:
        sel = (tr.time_s >= prev_t) & (tr.time_s <= t_reach)
        times.append(float(t_reach - prev_t))
        dists.append(path_length_m(tr.pos_m[sel]))
        prev_t = t_reach
    ref = tr.reference_length_m
    return UavMetrics(
        outcome=tr.outcome,
        completion_time_s=completion,
        completion_mark=mark,
        steps=len(tr.time_s) - 1,
        duration_s=duration,
        ohp=o,
        ohp_segments=segs,
        dtg_m=dtg,
        tdc_m=tdc,
        av_m_s=tdc / duration if duration > 0 else 0.0,
        checkpoint_times_s=tuple(times),
        checkpoint_distances_m=tuple(dists),
        collisions=tr.collisions,
        hit=tr.hit,
        path_over_reference=tdc / ref if ref else None,
    )


def run_metrics(trajectories: list[Trajectory]) -> RunMetrics:
    """Metrics of every UAV and their swarm means."""
    uavs = tuple(uav_metrics(t) for t in trajectories)

    def mean(values: list[float | None]) -> float | None:
        vals = [v for v in values if v is not None and math.isfinite(v)]
        return float(np.mean(vals)) if vals else None

    keys = ("completion_time_s", "ohp", "dtg_m", "tdc_m", "av_m_s", "duration_s", "path_over_reference")
    means = {k: mean([getattr(u, k) for u in uavs]) for k in keys}
    n = max(len(uavs), 1)
    return RunMetrics(
        uavs=uavs,
        mean=means,
        completed=sum(u.outcome == "done" for u in uavs),
        crashed=sum(u.outcome == "crashed" for u in uavs),
        collision_rate=sum(u.collisions for u in uavs) / n,
        hits=dict(Counter(u.hit for u in uavs if u.hit)),
    )
