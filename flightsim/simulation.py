"""In-process simulation: fly a 3D scenario with the scripted checkpoint pilot and record the episode.

The library call behind ``swarm simulate``::

    from flightsim.scenario import load_scenario
    from flightsim.simulation import simulate
    result = simulate(load_scenario("scenarios/course3d.toml"), seed=0)
    result.metrics.completed, result.trajectories[0].pos_m      # (T, 3) local NED metres

The pilot (:class:`flightsim.pilot.CheckpointPilot`) flies straight at each checkpoint and does
not avoid obstacles or other UAVs: the non-learned reference. Trajectories, outcomes and
collisions are recorded with :class:`flightsim.episode.EpisodeRecorder`, the recorder the
environments' evaluation uses, and turned into the paper's metrics by :mod:`flightsim.metrics`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightsim.course import CourseProgress
from flightsim.episode import EpisodeRecorder, Trajectory, course_outcome
from flightsim.metrics import RunMetrics, run_metrics
from flightsim.pilot import CheckpointPilot
from flightsim.scenario import Scenario
from flightsim.swarm import Swarm

Progress = Callable[[int, int, int, int], None]
"""on_step(step, steps, done, crashed): after each control step (1-based), of at most ``steps``, with
the number of UAVs that reached their goal and that crashed so far."""


@dataclass
class SimulationResult:
    """One simulated episode of the whole fleet."""

    arrays: dict[str, NDArray[Any]]
    """Per control step (T samples, the reset first): time_s (T,) s; pos (T, N, 3) NED m; vel (T, N, 3)
    NED m/s; euler (T, N, 3) roll, pitch, yaw rad; airspeed (T, N) m/s; alive (T, N); rays (T, N, R) m;
    seg (T, N) index of the target being flown to."""
    events: list[dict[str, Any]]
    """Collisions, boundary exits and reaches: {time_s, uav, kind, detail}, in order."""
    trajectories: list[Trajectory]
    """One per UAV, ending where its episode ended (goal or crash)."""
    metrics: RunMetrics
    n: int
    """UAVs flown."""
    sim_time_s: float
    wall_s: float
    seed: int


def simulate(
    scn: Scenario,
    *,
    count: int | None = None,
    seed: int | None = None,
    max_time_s: float | None = None,
    on_step: Progress | None = None,
) -> SimulationResult:
    """Fly a loaded 3D scenario until every UAV has ended (goal, crash, checkpoint timeout) or the
    time is up (max_time_s simulated seconds, default the scenario's episode limit).

    count: the first N UAVs of the fleet; seed: default the scenario's. Raises
    :class:`flightsim.aircraft.AircraftError` when a flight model diverges.
    """
    seed = scn.seed if seed is None else seed
    swarm = Swarm(scn, count=count, seed=seed)
    n = swarm.count
    course = CourseProgress(scn, n)
    pilot = CheckpointPilot(swarm)
    limit_s = scn.timing.episode_limit_s if max_time_s is None else max_time_s
    steps = int(round(limit_s * swarm.control_hz))
    first = swarm.reset()
    rec: dict[str, list[Any]] = {k: [] for k in ("time_s", "pos", "vel", "euler", "airspeed", "alive", "rays", "seg")}
    episode = EpisodeRecorder(n)
    events: list[dict[str, Any]] = []

    def record(st: Any) -> None:
        rec["time_s"].append(st.truth.time_s)
        rec["pos"].append(st.truth.pos_ned_m)
        rec["vel"].append(st.truth.vel_ned_m_s)
        rec["euler"].append(st.truth.euler_rad)
        rec["airspeed"].append(st.truth.airspeed_m_s)
        rec["alive"].append(st.truth.alive)
        rec["rays"].append(st.rays.distance_m)
        rec["seg"].append(course.next_index.copy())
        episode.record(st.truth.time_s, st.truth.pos_ned_m, st.rays.distance_m, course.next_index)
        episode.end_where(course.done | ~st.truth.alive)  # timed-out UAVs keep flying, and recording

    record(first)
    alive = first.truth.alive
    t0 = time.perf_counter()
    for k in range(steps):
        active = alive & ~course.done & ~course.timed_out  # in its episode before this step
        target, _ = course.target()
        pilot.set_targets(target)
        st = swarm.step(pilot)
        episode.count_collisions(st.events, active)
        for e in st.events:
            events.append({"time_s": e.time_s, "uav": e.uav, "kind": e.kind, "detail": e.detail})
        for r in course.update(swarm.time_s, st.truth.pos_ned_m, st.truth.alive):
            what = "goal" if r.is_goal else f"checkpoint {r.index + 1}"
            events.append({"time_s": r.time_s, "uav": r.uav, "kind": "reached", "detail": what})
        record(st)
        alive = st.truth.alive
        if on_step is not None:
            on_step(k + 1, steps, int(course.done.sum()), int((~alive).sum()))
        if not (alive & ~course.done & ~course.timed_out).any():
            break
    wall = time.perf_counter() - t0
    arrays = {k: np.array(v) for k, v in rec.items()}
    alive_end = arrays["alive"][-1]
    outcomes = [course_outcome(bool(course.done[i]), bool(alive_end[i]), bool(course.timed_out[i])) for i in range(n)]
    trajectories = episode.trajectories(outcomes, course.reached_s, course.targets_ned_m[:, -1])
    return SimulationResult(
        arrays=arrays,
        events=events,
        trajectories=trajectories,
        metrics=run_metrics(trajectories),
        n=n,
        sim_time_s=swarm.time_s,
        wall_s=wall,
        seed=seed,
    )


__all__ = ["Progress", "SimulationResult", "simulate"]
