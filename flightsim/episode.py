"""One episode's record: per-UAV trajectories and how each ended, whatever flew them.

In-process simulation (:func:`flightsim.simulation.simulate`), the environments' evaluation and the
MAVLink ground station all record :class:`Trajectory` objects, with :class:`EpisodeRecorder` (a
swarm sampled at once: simulation, evaluation, P2D) or :class:`TrajectoryRecorder` (one UAV on its
own clock: the ground station); :mod:`flightsim.metrics` turns them into the paper's metrics. The
outcome names are defined here, once (:data:`OUTCOMES`); the environments map their own outcome
codes onto them. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

Outcome = Literal["done", "crashed", "stuck", "timeout", "running"]
"""How a UAV's episode ended: 'done' (reached its goal), 'crashed' (the paper's 'X'), 'stuck'
(a checkpoint timed out: the paper's '∞'), 'timeout' (the episode's time ran out: '∞' too) or
'running' (not ended, or never started)."""

OUTCOMES: tuple[Outcome, ...] = get_args(Outcome)
"""Every outcome name."""


@dataclass(frozen=True)
class Trajectory:
    """One UAV's recorded episode, sampled at the control rate."""

    time_s: FloatArray
    """(T,) sample times, seconds from the episode start."""
    pos_m: FloatArray
    """(T, D) positions (D = 2 or 3; local NED metres in 3D)."""
    goal_m: FloatArray
    """(D,) the final goal position."""
    segment: NDArray[np.int64]
    """(T,) index of the checkpoint being flown to at each sample (0 .. K, K = the final goal)."""
    outcome: Outcome
    """How the episode ended for this UAV."""
    ray_dist_m: FloatArray | None = None
    """(T, R) ray distances (range where nothing is hit), or None when no rays were recorded."""
    reached_time_s: tuple[float, ...] = ()
    """Time each checkpoint (and finally the goal) was reached, in order, seconds."""
    collisions: int = 0
    """Number of collisions (obstacle, ground or UAV contacts that started) in the episode."""
    hit: str = ""
    """What the first collision hit (:data:`COLLISION_KINDS`: 'obstacle', 'ground', 'uav'); '' for none."""
    reference_length_m: float | None = None
    """Length of the A* reference path for this UAV, when there is one."""


COLLISION_KINDS = ("obstacle", "ground", "uav")
"""What a collision can hit; kind k's code in the envs' ``info["hit"]`` arrays is its index + 1 (0: no
collision), the codes of :data:`flightsim.rays.HIT_OBSTACLE` / ``HIT_GROUND`` / ``HIT_UAV``."""
HIT_UAV_CODE = 3
"""``info["hit"]`` code of a collision with another UAV."""


def hit_code(kind: str) -> int:
    """The ``info["hit"]`` code of a :data:`COLLISION_KINDS` name."""
    return COLLISION_KINDS.index(kind) + 1


def collision_kind(detail: str) -> str:
    """The :data:`COLLISION_KINDS` name of a collision's description, as :class:`flightsim.swarm.SwarmEvent`
    and the SITL's "Collision with ..." STATUSTEXT word it: 'obstacle 3 (box)', 'ground', 'UAV 2'."""
    word = detail.strip().split(" ", 1)[0].lower()
    if word not in COLLISION_KINDS:
        raise ValueError(f"not a collision description: {detail!r}")
    return word


def course_outcome(done: bool, alive: bool, timed_out: bool) -> Outcome:
    """A course episode's outcome: reached the goal, else crashed, else a checkpoint timed out
    ('stuck'), else the time ran out ('timeout')."""
    if done:
        return "done"
    if not alive:
        return "crashed"
    return "stuck" if timed_out else "timeout"


class EpisodeRecorder:
    """Samples of a swarm's episode at the control rate -> one :class:`Trajectory` per UAV.

    Call :meth:`record` once per sample (the first at the reset), :meth:`end_where` after a
    sample with the UAVs whose episode ended at it, and :meth:`trajectories` at the end.
    """

    def __init__(self, n_uavs: int) -> None:
        self.times_s: list[float] = []
        self._pos: list[FloatArray] = []
        self._rays: list[FloatArray] = []
        self._seg: list[NDArray[np.int64]] = []
        self.end = np.full(n_uavs, -1, dtype=np.int64)
        """(N,) index of each UAV's last sample (-1 while it flies)."""
        self.collisions = np.zeros(n_uavs, dtype=np.int64)
        """(N,) collisions counted so far (:meth:`count_collisions`)."""
        self.hits = [""] * n_uavs
        """Per UAV, what its first collision hit ('' none yet)."""

    def record(
        self, time_s: float, pos_m: FloatArray, ray_dist_m: FloatArray | None, segment: NDArray[np.int64]
    ) -> None:
        """One sample: pos_m (N, D) metres, ray_dist_m (N, R) metres (None: rays not recorded, in every
        sample), segment (N,) target indices (copied)."""
        self.times_s.append(time_s)
        self._pos.append(pos_m)
        if ray_dist_m is not None:
            self._rays.append(ray_dist_m)
        self._seg.append(np.array(segment, copy=True))

    def count_collisions(self, events: Iterable[Any], active: NDArray[np.bool_]) -> None:
        """Count a step's collision events (objects with ``kind`` and ``uav``, as
        :class:`flightsim.swarm.SwarmEvent`) of the UAVs still in their episode: active (N,) marks
        those that had not ended before the step. The one place collisions are counted."""
        for e in events:
            if e.kind == "collision" and active[e.uav]:
                self.note_collision(e.uav, collision_kind(e.detail))

    def note_collision(self, uav: int, kind: str) -> None:
        """One collision of UAV uav, which hit a ``kind`` (:data:`COLLISION_KINDS`)."""
        self.collisions[uav] += 1
        if not self.hits[uav]:
            self.hits[uav] = kind

    def end_where(self, ended: NDArray[np.bool_]) -> None:
        """The UAVs of the (N,) mask whose episode had not ended before end at the last sample."""
        self.end[ended & (self.end < 0)] = len(self.times_s) - 1

    def trajectories(
        self,
        outcomes: list[Outcome],
        reached_s: list[list[float]],
        goals_m: FloatArray,
        reference_lengths_m: list[float] | None = None,
    ) -> list[Trajectory]:
        """One :class:`Trajectory` per UAV of ``outcomes`` (the first len(outcomes) of the samples' N);
        a UAV that never ended keeps every sample.

        outcomes, reached_s (times each target was reached, s), goals_m (N, D) and
        reference_lengths_m (the A* reference per UAV, when there is one): per UAV.
        """
        t = np.asarray(self.times_s)
        p = np.stack(self._pos)
        r = np.stack(self._rays) if self._rays else None
        sg = np.stack(self._seg)
        out = []
        for i in range(len(outcomes)):
            e = int(self.end[i]) + 1 if self.end[i] >= 0 else len(t)
            out.append(
                Trajectory(
                    time_s=t[:e],
                    pos_m=p[:e, i].copy(),
                    goal_m=goals_m[i].copy(),
                    segment=sg[:e, i].copy(),
                    outcome=outcomes[i],
                    ray_dist_m=None if r is None else r[:e, i].copy(),
                    reached_time_s=tuple(reached_s[i]),
                    collisions=int(self.collisions[i]),
                    hit=self.hits[i],
                    reference_length_m=None if reference_lengths_m is None else reference_lengths_m[i],
                )
            )
        return out


class TrajectoryRecorder:
    """One UAV's samples at its own times -> its :class:`Trajectory` (a MAVLink ground station hears
    each UAV on that UAV's clock, so it keeps one of these per UAV; :class:`EpisodeRecorder` samples
    a whole swarm at once)."""

    def __init__(self) -> None:
        self.time_s: list[float] = []
        self.pos_m: list[FloatArray] = []
        self.segment: list[int] = []
        self.ray_dist_m: list[FloatArray] = []

    def __len__(self) -> int:
        return len(self.time_s)

    def record(self, time_s: float, pos_m: FloatArray, segment: int, ray_dist_m: FloatArray) -> bool:
        """One sample (copied); a sample not later than the last is dropped (returns False)."""
        if self.time_s and time_s <= self.time_s[-1]:
            return False
        self.time_s.append(float(time_s))
        self.pos_m.append(np.array(pos_m, copy=True))
        self.segment.append(int(segment))
        self.ray_dist_m.append(np.array(ray_dist_m, copy=True))
        return True

    def trajectory(
        self,
        goal_m: FloatArray,
        outcome: Outcome,
        reached_s: Iterable[float],
        collisions: int,
        *,
        hit: str = "",
        last_time_s: float,
        last_pos_m: FloatArray,
        ray_range_m: float,
        n_rays: int,
    ) -> Trajectory:
        """The trajectory; without samples (a UAV that never started) its last position at last_time_s."""
        if self.time_s:
            t, pos = np.asarray(self.time_s), np.stack(self.pos_m)
            seg, rays = np.asarray(self.segment, dtype=np.int64), np.stack(self.ray_dist_m)
        else:
            t, pos = np.array([last_time_s]), np.asarray(last_pos_m, dtype=float)[None].copy()
            seg, rays = np.zeros(1, dtype=np.int64), np.full((1, n_rays), ray_range_m)
        return Trajectory(time_s=t, pos_m=pos, goal_m=np.array(goal_m, dtype=float), segment=seg, outcome=outcome,
                          ray_dist_m=rays, reached_time_s=tuple(reached_s), collisions=collisions, hit=hit)  # fmt: skip


__all__ = ["COLLISION_KINDS", "HIT_UAV_CODE", "OUTCOMES", "EpisodeRecorder", "Outcome", "Trajectory",
           "TrajectoryRecorder", "collision_kind", "course_outcome", "hit_code"]  # fmt: skip
