"""In-process evaluation: fly a policy for K episodes in P2D or Course3D and record trajectories for the metrics.

A *policy* is anything callable as ``policy(obs) -> actions`` with obs (M, obs_dim) float32 and
actions (M, act_dim) (float32 in [-1, 1], or int64 choices when discrete), with a ``spec`` dict of
:class:`~flightsim.envs.api.SpaceSpec` fields and, optionally, ``check(env_spec)`` raising on a
mismatch (:class:`deploy.onnx_policy.OnnxPolicy` is one), and, if it keeps a memory, ``reset()``
(called at every episode's start). The string ``"scripted"`` flies the non-learned baseline
instead: in Course3D :class:`flightsim.avoidance.AvoidancePilot` (guidance with reactive avoidance
from the same rays, flown through the environment like a policy), in P2D
:class:`flightsim.envs.p2d_pilot.P2DPilot` (the A* path with reactive avoidance of the other UAVs,
with the speed action).

Episode k is seeded ``seed + k``. Every UAV's episode becomes one
:class:`~flightsim.episode.Trajectory`; :mod:`flightsim.metrics` turns them into the
paper's metrics, the same code the MAVLink ground station uses.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deploy.spec import spec_differences
from experiments.stats import Summary, summarize
from flightsim.episode import EpisodeRecorder, Trajectory
from flightsim.metrics import RunMetrics, run_metrics

FloatArray = NDArray[np.float64]
ENVS = ("p2d", "course3d")

SUMMARY_KEYS = (
    "completion_time_s",
    "ohp",
    "dtg_m",
    "tdc_m",
    "av_m_s",
    "duration_s",
    "path_over_reference",
    "steps",
    "completed",
    "crashed",
    "collision_rate",
    "return",
)
"""Per-episode swarm values summarised over episodes (means over UAVs; completed/crashed are counts)."""


class EvaluationError(ValueError):
    """Bad evaluation input (environment, scenario, options); the message is one line."""


@dataclass
class EpisodeRecord:
    """One evaluated episode."""

    seed: int
    trajectories: list[Trajectory]
    """One per UAV."""
    returns: FloatArray
    """(N,) each UAV's undiscounted episode return (the environment's rewards; NaN where a run has none)."""
    sim_time_s: float
    """Simulated seconds until the last UAV's episode ended."""
    metrics: RunMetrics = field(init=False)

    def __post_init__(self) -> None:
        self.metrics = run_metrics(self.trajectories)

    def values(self) -> dict[str, float | None]:
        """The swarm-level values of :data:`SUMMARY_KEYS` for this episode."""
        m = self.metrics
        out: dict[str, float | None] = dict(m.mean)
        out["steps"] = float(np.mean([u.steps for u in m.uavs])) if m.uavs else None
        out["completed"] = float(m.completed)
        out["crashed"] = float(m.crashed)
        out["collision_rate"] = m.collision_rate
        r = self.returns[np.isfinite(self.returns)]
        out["return"] = float(r.mean()) if r.size else None
        return {k: out.get(k) for k in SUMMARY_KEYS}


@dataclass
class Evaluation:
    """K episodes of one policy on one scenario."""

    env: str
    """'p2d' or 'course3d'."""
    scenario: Any
    """The :class:`flightsim.scenario.Scenario` flown."""
    policy_name: str
    episodes: list[EpisodeRecord]
    references: list[FloatArray]
    """P2D: each UAV's A* reference path (K_i, 2) [north, east] metres; Course3D: empty."""
    wall_s: float

    @property
    def n_uavs(self) -> int:
        return len(self.episodes[0].trajectories) if self.episodes else 0

    def summary(self) -> dict[str, Summary]:
        """Each :data:`SUMMARY_KEYS` value summarised over episodes (mean, std, 95% t interval)."""
        vals = [e.values() for e in self.episodes]
        return {k: summarize([v[k] for v in vals]) for k in SUMMARY_KEYS}


Policy = Any
"""A callable policy with a ``spec`` dict (see the module docstring) or the string 'scripted'."""


def _spec_of(policy: Policy) -> dict[str, Any]:
    spec = getattr(policy, "spec", None)
    return dict(spec) if isinstance(spec, dict) else {}


class SpecMismatch(EvaluationError):
    """The policy's observation/action spec is not the environment's."""


def _check_policy(policy: Policy, env_spec: Any, scenario_name: str) -> None:
    diffs = spec_differences(_spec_of(policy), env_spec)
    if diffs:
        raise SpecMismatch(f"policy does not fit {env_spec.env} on {scenario_name!r}: it has " + "; ".join(diffs))
    check = getattr(policy, "check", None)
    if check is not None:
        check(env_spec)


def evaluate(
    env: str,
    scenario: str | Path | Any,
    policy: Policy,
    episodes: int,
    seed: int,
    *,
    count: int | None = None,
    max_steps: int | None = None,
    episode_limit_s: float | None = None,
    progress: bool = False,
    policy_name: str = "",
) -> Evaluation:
    """Fly ``episodes`` episodes (seeds seed, seed + 1, ...) and record them.

    env: 'p2d' or 'course3d'. scenario: a path or a loaded Scenario (2D for P2D, 3D for Course3D).
    count: fly the first N UAVs of the fleet. max_steps (P2D) / episode_limit_s (Course3D): a
    shorter time limit than the scenario's. The policy's spec is checked against the environment's
    before the first episode (:class:`SpecMismatch`), and its ``check(env_spec)`` runs too, so a
    policy trained for another spec is refused before anything flies.
    """
    from flightsim.scenario import Scenario, load_scenario

    if env not in ENVS:
        raise EvaluationError(f"unknown environment {env!r}; expected one of: {', '.join(ENVS)}")
    if episodes < 1:
        raise EvaluationError(f"episodes must be >= 1, got {episodes}")
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    want = 2 if env == "p2d" else 3
    if scn.dim != want:
        raise EvaluationError(f"scenario {scn.name!r} is {scn.dim}D but a {env} policy needs a {want}D scenario")
    if count is not None and not 1 <= count <= scn.fleet.count:
        raise EvaluationError(f"count: expected 1..{scn.fleet.count} (the scenario's fleet.count), got {count}")
    scripted = isinstance(policy, str)
    if scripted and policy != "scripted":
        raise EvaluationError(f"unknown policy {policy!r}: a policy object or 'scripted'")
    name = policy_name or ("scripted" if scripted else str(_spec_of(policy).get("env", "policy")))
    from tqdm import tqdm

    t0 = time.perf_counter()
    records: list[EpisodeRecord] = []
    references: list[FloatArray] = []
    if env == "p2d":
        runner, references = _p2d_runner(scn, policy, count, max_steps, scripted)
    elif scripted:
        runner = _scripted_runner(scn, count, episode_limit_s)
    else:
        runner = _course3d_runner(scn, policy, count, episode_limit_s)
    # the bar starts after the spec check: a refused policy prints its one line and nothing else
    bar = tqdm(total=episodes, disable=not progress, unit="episode", desc=f"evaluate {scn.name}", file=sys.stderr)
    for k in range(episodes):
        records.append(runner(seed + k))
        bar.update(1)
    bar.close()
    return Evaluation(env, scn, name, records, references, time.perf_counter() - t0)


# --- P2D -------------------------------------------------------------------------------------------


def _p2d_runner(
    scn: Any, policy: Policy, count: int | None, max_steps: int | None, scripted: bool = False
) -> tuple[Callable[[int], EpisodeRecord], list[FloatArray]]:
    from flightsim.envs.p2d import P2DParallelEnv, env_options_for, rollout

    if scripted:
        from flightsim.envs.p2d_pilot import P2DPilot

        penv = P2DParallelEnv(scn, count=count, max_steps=max_steps, record=True)  # the speed action
        pilot = P2DPilot(penv)

        def run_scripted(s: int) -> EpisodeRecord:
            trajs, returns = rollout(penv, pilot, seed=s)
            sim = max(float(t.time_s[-1]) for t in trajs) if trajs else 0.0
            return EpisodeRecord(s, trajs, np.array([returns[a] for a in penv.possible_agents], dtype=float), sim)

        return run_scripted, [penv.reference_path(i)[0] for i in range(penv.map.n_agents)]

    spec = _spec_of(policy)
    # the action form the policy was trained with: heading-only or [heading, speed] changes
    try:
        opts: dict[str, Any] = env_options_for(spec) if spec else {}
    except ValueError as exc:
        raise SpecMismatch(f"policy does not fit p2d on {scn.name!r}: {exc}") from None
    env = P2DParallelEnv(scn, count=count, max_steps=max_steps, record=True, **opts)
    _check_policy(policy, env.spec, scn.name)
    refs = [env.reference_path(i)[0] for i in range(env.map.n_agents)]

    def act(obs: dict[str, NDArray[np.float32]]) -> dict[str, Any]:
        names = list(obs)
        a = np.asarray(policy(np.stack([obs[x] for x in names])))
        return {x: a[i] for i, x in enumerate(names)}

    def run(s: int) -> EpisodeRecord:
        trajs, returns = rollout(env, act, seed=s)
        sim = max(float(t.time_s[-1]) for t in trajs) if trajs else 0.0
        rets = np.array([returns[a] for a in env.possible_agents], dtype=float)
        return EpisodeRecord(s, trajs, rets, sim)

    return run, refs


# --- Course3D --------------------------------------------------------------------------------------


def _course3d_runner(
    scn: Any, policy: Policy, count: int | None, episode_limit_s: float | None
) -> Callable[[int], EpisodeRecord]:
    from flightsim.envs.course3d import Course3DCore, episode_outcomes
    from flightsim.policy_io import traffic_slots_of

    spec = _spec_of(policy)
    # a policy that observes traffic flies the env with as many traffic slots as its observation names
    slots = traffic_slots_of(spec.get("obs_names") or ())
    core = Course3DCore(scn, count=count, discrete=bool(spec.get("discrete", False)), episode_limit_s=episode_limit_s,
                        traffic_slots=slots)  # fmt: skip
    _check_policy(policy, core.spec, scn.name)
    # a pilot that flies around the other aircraft gets them as ADS-B In would: every other UAV in the air
    traffic_aware = bool(getattr(policy, "uses_traffic", False))

    def run(s: int) -> EpisodeRecord:
        obs = core.reset(seed=s)
        reset = getattr(policy, "reset", None)
        if callable(reset):
            reset()  # a policy with a memory (the scripted pilot) starts every episode afresh
        st = core.last_step
        rec = EpisodeRecorder(core.n)
        rec.record(st.truth.time_s, st.truth.pos_ned_m, st.rays.distance_m, core.course.next_index)
        while not core.done:
            tr = {"traffic": _traffic(core.last_step.truth)} if traffic_aware else {}
            obs, _, term, trunc, active = core.step(np.asarray(policy(obs, **tr)))
            st = core.last_step
            rec.record(st.truth.time_s, st.truth.pos_ned_m, st.rays.distance_m, core.course.next_index)
            rec.count_collisions(st.events, active)
            rec.end_where(term | trunc)
        goals = core.course.targets_ned_m[:, -1]
        trajs = rec.trajectories(episode_outcomes(core.outcome), core.course.reached_s, goals)
        times = rec.times_s
        return EpisodeRecord(s, trajs, np.asarray(core.episode_return, dtype=float).copy(), float(times[-1] - times[0]))

    return run


def _scripted_runner(scn: Any, count: int | None, episode_limit_s: float | None) -> Callable[[int], EpisodeRecord]:
    """The scripted baseline (flightsim.avoidance.AvoidancePilot) flown through Course3D like a policy."""
    from flightsim.avoidance import AvoidancePilot

    return _course3d_runner(scn, AvoidancePilot.for_scenario(scn), count, episode_limit_s)


def _traffic(truth: Any) -> FloatArray:
    """(N, N, 6) the traffic each UAV knows of: every other UAV not crashed, in its heading frame (NaN rows: itself
    and the crashed), :func:`flightsim.policy_io.traffic_in_heading_frame`."""
    from flightsim.policy_io import traffic_in_heading_frame

    n = len(truth.pos_ned_m)
    known = np.asarray(truth.alive, dtype=bool)[None, :] & ~np.eye(n, dtype=bool)  # (N, N)
    pos = np.where(known[..., None], truth.pos_ned_m[None, :, :], np.nan)
    vel = np.where(known[..., None], truth.vel_ned_m_s[None, :, :], np.nan)
    return traffic_in_heading_frame(truth.pos_ned_m, truth.euler_rad, pos, vel)


# --- files ------------------------------------------------------------------------------------------


def trajectory_arrays(ev: Evaluation, rays: bool = True) -> dict[str, NDArray[Any]]:
    """The episodes as arrays for ``np.savez_compressed``.

    Per episode k: ``ep{k}_time_s`` (T,) s; ``ep{k}_pos_m`` (T, N, D) float32 metres (NED in 3D,
    [north, east] in 2D), NaN after a UAV's episode ended; ``ep{k}_samples`` (N,) samples per UAV;
    ``ep{k}_outcome`` (N,) str; ``ep{k}_segment`` (T, N) int16 target index (-1 after the end);
    ``ep{k}_returns`` (N,); with ``rays`` ``ep{k}_rays_m`` (T, N, R) float32. P2D adds
    ``reference_{i}`` (K_i, 2), UAV i's A* reference path, metres.
    """
    out: dict[str, NDArray[Any]] = {}
    for k, e in enumerate(ev.episodes):
        trs = e.trajectories
        lengths = np.array([len(t.time_s) for t in trs])
        longest = int(np.argmax(lengths))
        big = int(lengths.max())
        d = trs[0].pos_m.shape[1]
        pos = np.full((big, len(trs), d), np.nan, dtype=np.float32)
        seg = np.full((big, len(trs)), -1, dtype=np.int16)
        for i, t in enumerate(trs):
            pos[: len(t.time_s), i] = t.pos_m
            seg[: len(t.time_s), i] = t.segment
        out[f"ep{k}_time_s"] = trs[longest].time_s
        out[f"ep{k}_pos_m"] = pos
        out[f"ep{k}_samples"] = lengths
        out[f"ep{k}_outcome"] = np.array([t.outcome for t in trs])
        out[f"ep{k}_segment"] = seg
        out[f"ep{k}_returns"] = e.returns
        if rays and all(t.ray_dist_m is not None for t in trs):
            r = np.full((big, len(trs), trs[0].ray_dist_m.shape[1]), np.nan, dtype=np.float32)  # type: ignore[union-attr]
            for i, t in enumerate(trs):
                r[: len(t.time_s), i] = t.ray_dist_m
            out[f"ep{k}_rays_m"] = r
    for i, ref in enumerate(ev.references):
        out[f"reference_{i}"] = ref
    return out


def episode_paths(arrays: Any, k: int = 0) -> tuple[list[FloatArray], list[str]]:
    """From :func:`trajectory_arrays` (or the loaded npz): episode k's per-UAV paths (T_i, D) and outcomes."""
    pos = np.asarray(arrays[f"ep{k}_pos_m"], dtype=float)
    n_s = np.asarray(arrays[f"ep{k}_samples"])
    paths = [pos[: int(n_s[i]), i] for i in range(pos.shape[1])]
    return paths, [str(o) for o in np.asarray(arrays[f"ep{k}_outcome"])]


def references(arrays: Any) -> list[FloatArray]:
    """The A* reference paths saved by :func:`trajectory_arrays` (empty for Course3D)."""
    keys = sorted((k for k in arrays if str(k).startswith("reference_")), key=lambda s: int(str(s).split("_")[1]))
    return [np.asarray(arrays[k], dtype=float) for k in keys]


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def summary_dict(summary: dict[str, Summary]) -> dict[str, dict[str, float | int | None]]:
    """Summaries as plain JSON-able dicts."""
    return {
        k: {
            "n": s.n,
            "mean": _num(s.mean),
            "std": _num(s.std),
            "ci95_low": _num(s.ci_low),
            "ci95_high": _num(s.ci_high),
        }
        for k, s in summary.items()
    }


def metrics_document(ev: Evaluation, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Everything measured, as one JSON-able dict (per episode: per-UAV metrics, swarm means, returns)."""
    doc: dict[str, Any] = {
        "env": ev.env,
        "scenario": ev.scenario.name,
        "policy": ev.policy_name,
        "uavs": ev.n_uavs,
        "episodes": [
            {
                "seed": e.seed,
                "sim_time_s": e.sim_time_s,
                "returns": [_num(float(r)) for r in e.returns],
                "values": e.values(),
                "metrics": e.metrics.to_dict(),
            }
            for e in ev.episodes
        ],
        "summary": summary_dict(ev.summary()),
        "reference_lengths_m": [float(np.linalg.norm(np.diff(r, axis=0), axis=1).sum()) for r in ev.references],
        "wall_s": ev.wall_s,
    }
    if extra:
        doc.update(extra)
    return doc


CSV_COLUMNS = (
    "episode",
    "seed",
    "uav",
    "outcome",
    "completion",
    "steps",
    "duration_s",
    "dtg_m",
    "tdc_m",
    "av_m_s",
    "ohp",
    "path_over_reference",
    "collisions",
    "checkpoints",
    "return",
    "hit",
)


def csv_rows(ev: Evaluation) -> list[list[Any]]:
    """One row per episode and UAV, in :data:`CSV_COLUMNS` order."""
    rows: list[list[Any]] = []
    for k, e in enumerate(ev.episodes):
        for i, u in enumerate(e.metrics.uavs):
            r = float(e.returns[i])
            rows.append(
                [
                    k,
                    e.seed,
                    i,
                    u.outcome,
                    u.completion_mark,
                    u.steps,
                    f"{u.duration_s:.2f}",
                    f"{u.dtg_m:.3f}",
                    f"{u.tdc_m:.3f}",
                    f"{u.av_m_s:.4f}",
                    "" if u.ohp is None else f"{u.ohp:.5f}",
                    "" if u.path_over_reference is None else f"{u.path_over_reference:.4f}",
                    u.collisions,
                    len(u.checkpoint_times_s),
                    "" if not math.isfinite(r) else f"{r:.4f}",
                    u.hit,
                ]
            )
    return rows
