"""Course progress of a fleet: which checkpoint each UAV flies to, when it reached each, timeouts.

Shared by the environments, the scripted pilot and the ground station, so 'reached' and 'timed
out' mean the same everywhere. A checkpoint is reached when the UAV's position comes within its
radius, tested on the segment flown since the last update (so a fast UAV cannot skip one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightsim.scenario import Scenario, aim_points_ned_m, goals

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Reached:
    """UAV ``uav`` reached checkpoint ``index`` (``index == n_checkpoints`` is the final goal)."""

    time_s: float
    uav: int
    index: int
    is_goal: bool


def segment_point_distance(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Distance from points c (N, D) to segments a-b (N, D), vectorised."""
    ab = b - a
    denom = np.einsum("nd,nd->n", ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(denom > 0, np.einsum("nd,nd->n", c - a, ab) / denom, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.asarray(np.linalg.norm(a + t[:, None] * ab - c, axis=1))


class CourseProgress:
    """Per-UAV progress through the ordered checkpoints and the final goal."""

    def __init__(self, scenario: Scenario, count: int | None = None) -> None:
        n = scenario.fleet.count if count is None else count
        self.count = n
        rad = [c.radius_m for c in scenario.course.checkpoints]
        g = goals(scenario)[:n]
        self.n_checkpoints = len(rad)
        self.targets_ned_m = aim_points_ned_m(scenario)[:n]
        """(N, K + 1, 3) UAV i's k-th target: the checkpoint's (or its goal's) centre shifted by the UAV's
        altitude layer (course.layer_spacing_m; the centre itself without layers). A pilot flies to it and
        reaching is judged against it, so a UAV never has to pass a point other than the one it aims at."""
        self.radii_m = np.array([[*rad, gi.radius_m] for gi in g]).reshape(n, len(rad) + 1)
        self.timeout_s = scenario.course.checkpoint_timeout_s
        self.reset()

    def reset(self, time_s: float = 0.0) -> None:
        self.next_index = np.zeros(self.count, dtype=np.int64)
        """(N,) index of the target each UAV flies to (n_checkpoints = the goal; n_checkpoints+1 = done)."""
        self.last_reach_s = np.full(self.count, time_s)
        """(N,) time of each UAV's last reach (or the start)."""
        self.reached_s: list[list[float]] = [[] for _ in range(self.count)]
        self.timed_out = np.zeros(self.count, dtype=bool)
        self._prev: FloatArray | None = None

    @property
    def done(self) -> NDArray[np.bool_]:
        """(N,) True for UAVs that reached their goal."""
        return np.asarray(self.next_index > self.n_checkpoints)

    def target(self) -> tuple[FloatArray, FloatArray]:
        """(N, 3) point and (N,) radius of each UAV's current target (the goal once done), NED metres."""
        k = np.minimum(self.next_index, self.n_checkpoints)
        rows = np.arange(self.count)
        return self.targets_ned_m[rows, k], self.radii_m[rows, k]

    def update(self, time_s: float, pos_ned_m: FloatArray, active: NDArray[np.bool_] | None = None) -> list[Reached]:
        """Advance with positions (N, 3) at time_s; returns what was reached since the last update.

        active: (N,) UAVs that can still progress (e.g. not crashed); default all. A UAV whose
        current target took longer than the timeout is marked in :attr:`timed_out`.
        """
        pos = np.asarray(pos_ned_m, dtype=float)
        prev = pos if self._prev is None else self._prev
        self._prev = pos.copy()
        act = np.ones(self.count, dtype=bool) if active is None else np.asarray(active)
        events: list[Reached] = []
        # several targets can be passed in one update only if they overlap; loop until stable
        while True:
            live = act & ~self.done & ~self.timed_out
            if not live.any():
                break
            tgt, rad = self.target()
            hit = live & (segment_point_distance(prev, pos, tgt) <= rad)
            if not hit.any():
                break
            for i in np.flatnonzero(hit):
                k = int(self.next_index[i])
                events.append(Reached(time_s, int(i), k, k == self.n_checkpoints))
                self.reached_s[i].append(time_s)
                self.next_index[i] += 1
                self.last_reach_s[i] = time_s
        live = act & ~self.done
        self.timed_out |= live & (time_s - self.last_reach_s > self.timeout_s)
        return events
