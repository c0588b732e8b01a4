"""Course3D: the paper's 3D checkpoint race (section 4.1.2) on flightsim's JSBSim swarm.

Each agent ``uav{i}`` is one fixed-wing UAV of a :class:`~flightsim.swarm.Swarm`. Every decision
step (one control period, 0.1 s at the default 10 Hz) an agent sends (yaw_cmd, pitch_cmd);
:class:`~flightsim.policy_io.AttitudeCommander` turns them into roll/pitch/airspeed setpoints that
an :class:`~flightsim.control.AttitudeSpeedHold` per UAV tracks at the physics rate (120 Hz). The
observation is :func:`~flightsim.policy_io.build_observations` (54 values for 15 rays; with
``traffic_slots = K``, 7 more for each of the K nearest other UAVs within the preset's range).

Rewards (values in ``presets/course3d.toml``, see :class:`RewardConfig`): + per checkpoint and
for the goal, -1 on a collision, a 1/d near-miss penalty from the closest ray hit (and, with
traffic slots, from the nearest other UAV), a time penalty every step, -0.5 on a checkpoint
timeout, and an optional potential-based progress term per metre gained towards the next
checkpoint (the paper's sparse terms alone leave a random policy without a gradient over the
300-400 m between checkpoints).

An agent ends when it reaches its goal, crashes or leaves the world (``terminated``), or when its
next checkpoint times out or the episode limit is reached (``truncated``: both are time limits the
observation does not show). Agents that ended keep flying straight and level under the hold (they
are still physical aircraft that others can hit) but no longer act or earn rewards. The episode ends
when every agent has ended.

Options (both classes): ``scenario`` (path or :class:`~flightsim.scenario.Scenario`; default the
shipped ``scenarios/course3d.toml``), ``count`` (fly the first N UAVs of the fleet), ``seed``,
``discrete`` (actions {0, 1, 2} per component for {-1, 0, +1} instead of [-1, 1]),
``obs_source`` ('truth': true state, the default for training; 'sensors': position and velocity
from the noisy, delayed GPS fix, attitude and rays still true, as flightsim has no attitude
estimator or ray noise yet), ``preset`` (path or :class:`Course3DPreset`) and
``episode_limit_s`` (default the scenario's ``timing.episode_limit_s``), ``worlds`` ('scenario':
fly the scenario file, the default; 'procedural': a new course from :mod:`flightsim.course_gen` at
every reset, the scenario serving as the template of fleet, sensors, timing and altitude layers;
batched copies draw their own, and held-out test seeds are never drawn) and ``world_params`` (the
generator's parameters: a preset path or :class:`~flightsim.course_gen.CourseGenParams`; default
``presets/course3d_worlds.toml``), ``traffic_slots`` (K: observe the K nearest other UAVs still
flying, as ADS-B In would report them; default the preset's ``observation.traffic_slots``, 0: the
paper's observation). A procedural reset cost 0.054 s of CPU against 0.019 s for a
scenario reset (which rebuilds the aircraft too) and 2.9 ms a step: 0.7 % of a 2500-step episode
(``bench/course3d_reset.py``), so every reset draws a new course rather than cycling a pool.

:class:`Course3DParallelEnv` is the PettingZoo ParallelEnv; :class:`Course3DBatched` steps B copies
with arrays as :mod:`flightsim.envs.api` specifies. Both drive the same :class:`Course3DCore`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import gymnasium
import numpy as np
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from flightsim.control import AttitudeSpeedGains
from flightsim.course import CourseProgress
from flightsim.course_gen import CourseGenParams, generate_course, resolve_params, training_seed
from flightsim.envs.api import BatchStep, SpaceSpec
from flightsim.envs.course3d_kernels import commander_post, commander_pre, observe_kernel, traffic_kernel
from flightsim.envs.subproc import RemoteBatched, split
from flightsim.episode import Outcome, collision_kind, hit_code
from flightsim.hold_bank import AttitudeSpeedHolds
from flightsim.policy_io import (
    ACTION_NAMES,
    TRAFFIC_WIDTH,
    AttitudeCommander,
    CommandConfig,
    ObservationConfig,
    discrete_to_command,
    obs_dim,
    observation_names,
)
from flightsim.presets import COURSE3D_PRESET, PresetError, load_sections
from flightsim.rays import HIT_NONE
from flightsim.scenario import Scenario, load_scenario
from flightsim.swarm import YAW, Swarm, SwarmStep

FloatArray = NDArray[np.float64]
ObsSource = Literal["truth", "sensors"]
Worlds = Literal["scenario", "procedural"]
WORLDS = ("scenario", "procedural")
"""Where an episode's course comes from: the scenario file, or a new procedural course every episode."""

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "course3d.toml"
"""The shipped Course3D scenario (in the source tree)."""
DEFAULT_PRESET = COURSE3D_PRESET
"""The shipped preset of rewards, command mapping and observation normalisation."""

OUTCOME_NAMES = ("flying", "goal", "collision", "timeout", "out_of_bounds", "episode_limit")
"""Names of the per-agent outcome codes (index = code; 0-3 mean what P2D's codes mean)."""
FLYING, GOAL, COLLISION, TIMEOUT, OUT_OF_BOUNDS, EPISODE_LIMIT = range(6)
EPISODE_OUTCOMES: dict[str, Outcome] = {
    "flying": "running",
    "goal": "done",
    "collision": "crashed",
    "timeout": "stuck",
    "out_of_bounds": "crashed",
    "episode_limit": "timeout",
}
"""The episode outcome (:data:`flightsim.episode.OUTCOMES`) of each code's name: a checkpoint
timeout is the paper's "stuck" ('∞'), leaving the world counts as a crash ('X')."""


def episode_outcomes(codes: NDArray[np.integer[Any]]) -> list[Outcome]:
    """(N,) outcome codes -> each UAV's episode outcome (see :data:`EPISODE_OUTCOMES`)."""
    return [EPISODE_OUTCOMES[OUTCOME_NAMES[int(c)]] for c in codes]


# --- preset --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RewardConfig:
    """Per-step reward terms of one agent (paper section 4.1.2)."""

    checkpoint: float = 0.5
    """Reward for each intermediate checkpoint reached (paper: +0.5)."""
    goal: float = 0.5
    """Reward for reaching the final goal, which ends the agent (the goal is the course's last checkpoint)."""
    collision: float = -1.0
    """Reward on a direct hit of an obstacle, the ground or another UAV, which ends the agent (paper: -1)."""
    out_of_bounds: float = -1.0
    """Reward on leaving the world's bounds or ceiling (ends the agent if EpisodeConfig.end_on_out_of_bounds)."""
    timeout: float = -0.5
    """Reward when the next checkpoint is not reached within the scenario's checkpoint_timeout_s (paper: -0.5)."""
    time_penalty: float = 0.0002
    """Subtracted from every flying agent every step (the paper's per-step time penalty)."""
    near_miss_distance_m: float = 50.0
    """Near misses are penalised while the closest ray hit (obstacle, ground, UAV) is nearer than this, m."""
    near_miss_scale_m: float = 0.5
    """k of the near-miss penalty k * (1/d - 1/near_miss_distance_m): inverse-distance shaped, 0 at the threshold, m."""
    near_miss_min_distance_m: float = 1.0
    """d is floored at this in the near-miss penalty (bounds it), m."""
    progress_per_m: float = 0.005
    """Reward per metre the distance to the next checkpoint shrinks (potential-based shaping; the
    potential restarts at each new checkpoint), per m. 0 gives the paper's terms only."""
    near_miss_uav_distance_m: float = 8.0
    """With traffic slots (a policy that sees the other UAVs), also k * (1/d - 1/this) while the nearest
    other UAV still flying is nearer than this, m (d floored as above); 0: never. Below the altitude
    layers' 12 m and the start lines' 25-45 m, so flying the course in formation costs nothing."""

    def __post_init__(self) -> None:
        if not 0.0 < self.near_miss_min_distance_m <= self.near_miss_distance_m:
            raise ValueError("expected 0 < near_miss_min_distance_m <= near_miss_distance_m")
        if not (self.near_miss_uav_distance_m == 0.0 or self.near_miss_uav_distance_m >= self.near_miss_min_distance_m):
            raise ValueError("near_miss_uav_distance_m must be 0 or >= near_miss_min_distance_m")
        if self.near_miss_scale_m < 0.0 or self.time_penalty < 0.0 or self.progress_per_m < 0.0:
            raise ValueError("near_miss_scale_m, time_penalty and progress_per_m must be >= 0")


@dataclass(frozen=True)
class EpisodeConfig:
    """When agents end."""

    end_on_out_of_bounds: bool = True
    """Leaving the world's bounds or ceiling ends the agent (terminated) with RewardConfig.out_of_bounds."""


@dataclass(frozen=True)
class Course3DPreset:
    """Everything tunable of Course3D that is not in the scenario."""

    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward terms."""
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    """Ending rules."""
    command: CommandConfig = field(default_factory=CommandConfig)
    """Action -> attitude setpoint mapping."""
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """Observation frame and normalisation (ray_range_m is replaced by the scenario's ray range)."""


def load_preset(path: str | Path = DEFAULT_PRESET) -> Course3DPreset:
    """Read a preset TOML file ([reward], [episode], [command], [observation]; each optional)."""
    sections = {"reward": RewardConfig, "episode": EpisodeConfig, "command": CommandConfig,
                "observation": ObservationConfig}
    return Course3DPreset(**load_sections(path, sections))


# --- the core ------------------------------------------------------------------------------------


def _resolve_scenario(scenario: str | Path | Scenario | None) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    return load_scenario(DEFAULT_SCENARIO if scenario is None else scenario)


def _resolve_preset(preset: str | Path | Course3DPreset | None) -> Course3DPreset:
    if isinstance(preset, Course3DPreset):
        return preset
    return load_preset(DEFAULT_PRESET if preset is None else preset)


class Course3DCore:
    """One swarm of N agents with arrays: the engine behind both environment classes.

    :meth:`step` takes actions (N, 2) (float in [-1, 1], or int in {0, 1, 2} when discrete) and
    returns obs (N, obs_dim) float32 and rewards, terminated, truncated, active (N,).
    """

    def __init__(
        self,
        scenario: str | Path | Scenario | None = None,
        count: int | None = None,
        seed: int | None = None,
        discrete: bool = False,
        obs_source: ObsSource = "truth",
        preset: str | Path | Course3DPreset | None = None,
        episode_limit_s: float | None = None,
        worlds: Worlds = "scenario",
        world_params: str | Path | CourseGenParams | None = None,
        traffic_slots: int | None = None,
    ) -> None:
        if worlds not in WORLDS:
            raise ValueError(f"worlds must be one of {', '.join(WORLDS)}, got {worlds!r}")
        if world_params is not None and worlds != "procedural":
            raise ValueError("world_params needs worlds='procedural'")
        self.worlds = worlds
        self.template = _resolve_scenario(scenario)
        """The scenario file (procedural: the template of fleet, sensors, timing and layers)."""
        self.world_params = resolve_params(world_params) if worlds == "procedural" else None
        self.course_seed: int | None = None
        """Procedural: the generator seed of the course flown now (always >= course_gen.HELDOUT_SEED_LIMIT)."""
        self.scenario = self.template
        """The scenario flown now (procedural: a new course at every reset)."""
        if obs_source not in ("truth", "sensors"):
            raise ValueError(f"obs_source must be 'truth' or 'sensors', got {obs_source!r}")
        self.obs_source = obs_source
        self.discrete = bool(discrete)
        p = _resolve_preset(preset)
        rays = self.scenario.sensors.rays
        obs_cfg = dataclasses.replace(p.observation, ray_range_m=rays.range_m)
        if traffic_slots is not None:
            obs_cfg = dataclasses.replace(obs_cfg, traffic_slots=traffic_slots)
        self.preset = dataclasses.replace(p, observation=obs_cfg)
        self.traffic_slots = obs_cfg.traffic_slots
        self.swarm = Swarm(self.scenario, count=count, seed=seed)
        self.n = self.swarm.count
        self.course = CourseProgress(self.scenario, self.n)
        self.commander = AttitudeCommander(self.preset.command, self.n)
        c = self.preset.command
        # AttitudeCommander.update's constants, for the compiled version of it (course3d_kernels)
        self._cmd_consts = (
            math.tan(math.radians(c.bank_limit_deg)),
            math.radians(c.max_rate_deg_s),
            math.radians(c.bank_limit_deg),
            math.radians(min(c.pitch_rate_deg_s, c.max_rate_deg_s)),
            math.radians(c.pitch_limit_deg),
            math.radians(c.yaw_lead_limit_deg),
        )
        self._scratch = np.empty((4, self.n))
        cmd = self.preset.command
        gains = AttitudeSpeedGains(
            roll_limit_rad=math.radians(cmd.bank_limit_deg), pitch_limit_rad=math.radians(cmd.pitch_limit_deg)
        )
        # one AttitudeSpeedHold per UAV, run by the swarm before every physics step (an InnerLoop)
        self.holds = AttitudeSpeedHolds(self.n, gains, 1.0 / self.swarm.physics_hz)
        self.dirs_body = self.swarm.rays.layout.dirs_body
        self.n_rays = self.swarm.rays.layout.n_rays
        self.obs_dim = obs_dim(self.n_rays, self.traffic_slots)
        self._not_self = ~np.eye(self.n, dtype=bool)
        self.control_dt_s = 1.0 / self.swarm.control_hz
        self.physics_dt_s = 1.0 / self.swarm.physics_hz
        limit_s = self.scenario.timing.episode_limit_s if episode_limit_s is None else float(episode_limit_s)
        self.max_steps = max(1, int(round(limit_s * self.swarm.control_hz)))
        self.base_seed = self.swarm.seed
        self._rng = np.random.default_rng(self.base_seed)
        self._first_reset = True
        self.holds.set_setpoints(0.0, 0.0, cmd.airspeed_cmd_m_s)
        self.reset(seed)
        self._first_reset = True  # the first reset() without a seed replays this episode's seed

    @property
    def spec(self) -> SpaceSpec:
        """What a policy must know to act here."""
        return SpaceSpec(
            env="course3d",
            obs_dim=self.obs_dim,
            act_dim=2,
            discrete=self.discrete,
            n_choices=3 if self.discrete else 0,
            obs_names=observation_names(self.n_rays, self.traffic_slots),
            act_names=ACTION_NAMES,
        )

    # --- lifecycle ---

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        """Start a new episode; returns obs (N, obs_dim).

        seed: reseed (sensor noise, turbulence, and the seeds of later unseeded resets); None
        keeps the constructor's seed on the first reset and draws a fresh one afterwards.
        Procedural worlds fly the course of :func:`~flightsim.course_gen.training_seed` of that
        seed (the same seed, the same course).
        """
        if seed is not None:
            self._rng = np.random.default_rng(int(seed))
            swarm_seed = int(seed)
        elif self._first_reset:
            swarm_seed = self.base_seed
        else:
            swarm_seed = int(self._rng.integers(2**31 - 1))
        self._first_reset = False
        if self.worlds == "procedural":
            self.course_seed = training_seed(swarm_seed)
            self.scenario = generate_course(self.course_seed, self.template, self.world_params)
            self.course = CourseProgress(self.scenario, self.n)
            step = self.swarm.reset(seed=swarm_seed, scenario=self.scenario)
        else:
            step = self.swarm.reset(seed=swarm_seed)
        self.holds.reset()
        self.course.reset(step.truth.time_s)
        self.course.update(step.truth.time_s, step.truth.pos_ned_m)  # the first segment starts at the start
        self.commander.reset(yaw_rad=step.truth.euler_rad[:, YAW])
        self._target_dist_m = self._target_distance(step.truth.pos_ned_m)
        self.steps = 0
        self.ended = np.zeros(self.n, dtype=bool)
        self.outcome = np.zeros(self.n, dtype=np.int8)
        self.hit = np.zeros(self.n, dtype=np.int8)
        """(N,) what each crashed UAV hit first: flightsim.episode.hit_code (1 obstacle, 2 ground, 3 uav), 0 none."""
        self.episode_return = np.zeros(self.n)
        self.episode_length = np.zeros(self.n, dtype=np.int64)
        self.last_step: SwarmStep = step
        self.obs = self._observe(step)
        return self.obs.copy()

    # --- stepping ---

    def _commands(self, actions: Any) -> tuple[FloatArray, FloatArray]:
        a = np.asarray(actions)
        if a.shape != (self.n, 2):
            raise ValueError(f"expected actions of shape ({self.n}, 2), got {a.shape}")
        if self.discrete:
            if not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"discrete actions must be integers in {{0, 1, 2}}, got dtype {a.dtype}")
            c = discrete_to_command(a)
        else:
            c = np.clip(a.astype(float), -1.0, 1.0)
        c[self.ended] = 0.0  # agents that ended fly straight and level
        return c[:, 0], c[:, 1]

    def step(
        self, actions: Any
    ) -> tuple[NDArray[np.float32], FloatArray, NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
        """One decision step; returns obs (N, obs_dim), rewards, terminated, truncated, active (N,).

        active: agents that acted in this step (had not ended before it). Agents that ended
        earlier get reward 0, frozen obs and False flags.
        """
        yaw_cmd, pitch_cmd = self._commands(actions)
        truth = self.last_step.truth
        self._set_setpoints(yaw_cmd, pitch_cmd, truth.airspeed_m_s, truth.euler_rad[:, YAW])
        step = self.swarm.step(self.holds)
        self.last_step = step
        rew = self.preset.reward
        active = ~self.ended
        r = np.zeros(self.n)
        r[active] -= rew.time_penalty

        t = step.truth
        # progress towards the checkpoint that was the target during this step (before the update
        # below may move it on); the potential then restarts from the new target of those that reached
        dist_m = self._target_distance(t.pos_ned_m)
        r[active] += rew.progress_per_m * (self._target_dist_m - dist_m)[active]
        reached = self.course.update(t.time_s, t.pos_ned_m, active=active)
        for ev in reached:
            r[ev.uav] += rew.goal if ev.is_goal else rew.checkpoint
        self._target_dist_m = self._target_distance(t.pos_ned_m) if reached else dist_m
        collided = np.zeros(self.n, dtype=bool)
        out = np.zeros(self.n, dtype=bool)
        for e in step.events:
            if e.kind == "collision":
                collided[e.uav] = True
                if active[e.uav] and not self.hit[e.uav]:
                    self.hit[e.uav] = hit_code(collision_kind(e.detail))
            elif self.preset.episode.end_on_out_of_bounds:
                out[e.uav] = True
        collided &= active
        out &= active & ~collided
        r[collided] += rew.collision
        r[out] += rew.out_of_bounds

        # near misses: the closest ray hit of UAVs still flying
        d = np.where(step.rays.hit_kind != HIT_NONE, step.rays.distance_m, np.inf).min(axis=1)
        near = active & ~collided & (d < rew.near_miss_distance_m)
        if near.any():
            dn = np.maximum(d[near], rew.near_miss_min_distance_m)
            r[near] -= rew.near_miss_scale_m * (1.0 / dn - 1.0 / rew.near_miss_distance_m)
        if self.traffic_slots and rew.near_miss_uav_distance_m > 0.0:
            # the other UAVs a traffic-aware policy sees: those still flying (ended ones fly on too)
            rel = t.pos_ned_m[None, :, :] - t.pos_ned_m[:, None, :]
            known = self._not_self & t.alive[None, :]
            du = np.where(known, np.sqrt(np.einsum("ijc,ijc->ij", rel, rel)), np.inf).min(axis=1)
            near_u = active & ~collided & (du < rew.near_miss_uav_distance_m)
            if near_u.any():
                dn = np.maximum(du[near_u], rew.near_miss_min_distance_m)
                r[near_u] -= rew.near_miss_scale_m * (1.0 / dn - 1.0 / rew.near_miss_uav_distance_m)

        goal = active & self.course.done
        terminated = collided | out | goal
        timeout = active & self.course.timed_out & ~terminated
        r[timeout] += rew.timeout
        self.steps += 1
        limit = active & ~terminated & ~timeout & (self.steps >= self.max_steps)
        truncated = timeout | limit
        for code, mask in ((EPISODE_LIMIT, limit), (TIMEOUT, timeout), (GOAL, goal), (OUT_OF_BOUNDS, out)):
            self.outcome[mask] = code
        self.outcome[collided] = COLLISION

        obs = self._observe(step)
        obs[~active] = self.obs[~active]  # agents that ended earlier keep their last observation
        self.obs = obs
        self.ended |= terminated | truncated
        self.episode_return += r
        self.episode_length += active
        return obs.copy(), r, terminated, truncated, active

    def _set_setpoints(self, yaw_cmd: FloatArray, pitch_cmd: FloatArray, airspeed: FloatArray, yaw: FloatArray) -> None:
        """AttitudeCommander.update(yaw_cmd, pitch_cmd, control_dt_s, airspeed, yaw) into the holds'
        setpoints, in two compiled calls around numpy's arctan (bit for bit: tests/test_course3d_kernels.py)."""
        cmd, com = self.preset.command, self.commander
        tan_bank, max_rate, bank_lim, pitch_rate, pitch_lim, lead = self._cmd_consts
        v, yaw_rate, x, roll = self._scratch
        commander_pre(yaw_cmd, airspeed, cmd.min_airspeed_m_s, cmd.g_m_s2, tan_bank, max_rate, v, yaw_rate, x)
        bank = np.arctan(x)
        commander_post(bank, pitch_cmd, yaw_rate, yaw, self.control_dt_s, bank_lim, pitch_rate, pitch_lim, lead,
                       com.pitch_target_rad, com.yaw_target_rad, roll)  # fmt: skip
        self.holds.set_setpoints(roll, com.pitch_target_rad, cmd.airspeed_cmd_m_s)

    def _target_distance(self, pos_ned_m: FloatArray) -> FloatArray:
        """(N,) distance from each UAV to its next checkpoint, m."""
        target, _ = self.course.target()
        return np.asarray(np.linalg.norm(target - pos_ned_m, axis=1))

    @property
    def done(self) -> bool:
        """True when every agent has ended."""
        return bool(self.ended.all())

    def _observe(self, step: SwarmStep) -> NDArray[np.float32]:
        t = step.truth
        pos, vel = t.pos_ned_m, t.vel_ned_m_s
        gps = step.readings.gps
        if self.obs_source == "sensors" and gps is not None:
            pos, vel = gps.pos_ned_m, gps.vel_ned_m_s
        target, _ = self.course.target()
        cfg = self.preset.observation
        out = np.empty((self.n, self.obs_dim), dtype=np.float32)
        # build_observations(vel, pos, euler, target, ray_hits_body_m(distances, dirs_body), cfg), compiled:
        # the first 9 + 3 R columns
        observe_kernel(vel, pos, t.euler_rad, target, step.rays.distance_m, self.dirs_body, cfg.frame == "body",
                       cfg.velocity_scale_m_s, cfg.rel_pos_scale_m, cfg.ray_range_m, cfg.clip, out)  # fmt: skip
        if self.traffic_slots:
            # the traffic: every other UAV still flying, its true state (a transponder reports its own GNSS
            # fix); traffic_observation of it, compiled
            col = self.obs_dim - TRAFFIC_WIDTH * self.traffic_slots
            traffic_kernel(pos, vel, t.euler_rad, t.pos_ned_m, t.vel_ned_m_s, t.alive, cfg.frame == "body",
                           self.traffic_slots, cfg.traffic_range_m, cfg.velocity_scale_m_s, cfg.clip, col,
                           out)  # fmt: skip
        return out


def _spaces(core: Course3DCore) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Space[Any]]:
    """One agent's observation space Box(-clip, clip, (obs_dim,)) and action space."""
    clip = core.preset.observation.clip
    obs = gymnasium.spaces.Box(-clip, clip, (core.obs_dim,), np.float32)
    act: gymnasium.spaces.Space[Any] = (
        gymnasium.spaces.MultiDiscrete([3, 3]) if core.discrete else gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
    )
    return obs, act


# --- PettingZoo ----------------------------------------------------------------------------------


class Course3DParallelEnv(ParallelEnv):  # type: ignore[misc]
    """PettingZoo ParallelEnv of Course3D; see the module docstring for the options."""

    metadata = {"name": "course3d_v0", "render_modes": [], "is_parallelizable": True}
    outcome_names = OUTCOME_NAMES
    """Name of each ``info["outcome"]`` code (numbers only in the infos, as in P2D's env)."""

    def __init__(
        self,
        scenario: str | Path | Scenario | None = None,
        count: int | None = None,
        seed: int | None = None,
        discrete: bool = False,
        obs_source: ObsSource = "truth",
        preset: str | Path | Course3DPreset | None = None,
        episode_limit_s: float | None = None,
        render_mode: str | None = None,
        worlds: Worlds = "scenario",
        world_params: str | Path | CourseGenParams | None = None,
        traffic_slots: int | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"Course3D has no render modes, got {render_mode!r}")
        self.render_mode = render_mode
        self.core = Course3DCore(
            scenario, count, seed, discrete, obs_source, preset, episode_limit_s, worlds, world_params, traffic_slots
        )
        self.possible_agents = [f"uav{i}" for i in range(self.core.n)]
        self.agents = list(self.possible_agents)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.spec = self.core.spec
        clip = self.core.preset.observation.clip
        self._obs_space, self._act_space = _spaces(self.core)
        self.state_space = gymnasium.spaces.Box(-clip, clip, (self.core.n * self.core.obs_dim,), np.float32)
        self._act_spaces = {a: self._act_space for a in self.possible_agents}
        self._obs_spaces = {a: self._obs_space for a in self.possible_agents}

    def observation_space(self, agent: str) -> gymnasium.spaces.Space[Any]:
        """Box(-clip, clip, (obs_dim,)), the same object for every call and agent."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Space[Any]:
        """Box(-1, 1, (2,)) or MultiDiscrete([3, 3]) for (yaw_cmd, pitch_cmd), the same object every call."""
        return self._act_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        obs = self.core.reset(seed)
        self.agents = list(self.possible_agents)
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: self._info(i) for i, a in enumerate(self.agents)}

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, NDArray[np.float32]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Actions for the live agents (a missing one flies a zero command); returns dicts for them."""
        core = self.core
        dtype = np.int64 if core.discrete else np.float64
        a = np.full((core.n, 2), 1 if core.discrete else 0, dtype=dtype)
        for agent, act in actions.items():
            a[self._index[agent]] = act
        obs, rew, term, trunc, _ = core.step(a)
        live = self.agents
        idx = [self._index[x] for x in live]
        out = (
            {x: obs[i] for x, i in zip(live, idx, strict=True)},
            {x: float(rew[i]) for x, i in zip(live, idx, strict=True)},
            {x: bool(term[i]) for x, i in zip(live, idx, strict=True)},
            {x: bool(trunc[i]) for x, i in zip(live, idx, strict=True)},
            {x: self._info(i) for x, i in zip(live, idx, strict=True)},
        )
        self.agents = [x for x, i in zip(live, idx, strict=True) if not (term[i] or trunc[i])]
        return out

    @property
    def max_steps(self) -> int:
        """The episode limit, control steps."""
        return int(self.core.max_steps)

    def _info(self, i: int) -> dict[str, Any]:
        return {
            "next_checkpoint": int(self.core.course.next_index[i]),
            "outcome": int(self.core.outcome[i]),
        }

    def state(self) -> NDArray[np.float32]:
        """Global state for centralised critics: every agent's observation, concatenated (N * obs_dim,)."""
        return self.core.obs.reshape(-1).copy()

    def render(self) -> None:
        return None

    def close(self) -> None:
        return None


# --- batched -------------------------------------------------------------------------------------


class Course3DBatched:
    """B independent copies of Course3D with arrays (:class:`flightsim.envs.api.BatchedEnv`).

    Copy b is seeded ``seed + b`` (``seed`` defaults to the scenario's), so copy 0 is the
    ParallelEnv of the same seed. Discrete actions are (B, N, 2) int64 in {0, 1, 2} (two components).
    terminated / truncated are True on the step an agent's episode ends; ``active`` marks the agents
    that acted in the step. ``info`` always holds ``reset`` (B,): the copies that ended and restarted
    in this step, and ``next_checkpoint`` (B, N); when any copy reset, also ``final_obs``
    (B, N, obs_dim), ``episode_return`` (B, N), ``episode_length`` (B, N) steps per agent and
    ``outcome`` (B, N) codes (:data:`OUTCOME_NAMES`) and ``hit`` (B, N) what crashed UAVs hit
    (flightsim.episode.hit_code; 0 none), whose rows of copies that did not reset are undefined (as
    P2DBatched's).
    """

    def __init__(
        self,
        scenario: str | Path | Scenario | None = None,
        num_envs: int = 1,
        count: int | None = None,
        seed: int | None = None,
        discrete: bool = False,
        obs_source: ObsSource = "truth",
        preset: str | Path | Course3DPreset | None = None,
        episode_limit_s: float | None = None,
        worlds: Worlds = "scenario",
        world_params: str | Path | CourseGenParams | None = None,
        workers: int = 1,
        traffic_slots: int | None = None,
    ) -> None:
        """workers: processes stepping the copies (1: all here; W > 1: the first group here and W - 1
        worker processes with the others, stepped at the same time: :mod:`flightsim.envs.subproc`)."""
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        groups = split(num_envs, workers)
        scn = _resolve_scenario(scenario)
        pre = _resolve_preset(preset)
        prm = resolve_params(world_params) if worlds == "procedural" else world_params
        base = scn.seed if seed is None else int(seed)
        self.cores = [
            Course3DCore(scn, count, base + b, discrete, obs_source, pre, episode_limit_s, worlds, prm, traffic_slots)
            for b in range(groups[0][1])
        ]
        self._remote: list[tuple[int, int, RemoteBatched]] = []
        try:
            for g, (start, k) in enumerate(groups[1:], start=1):
                args = dict(scenario=scn, num_envs=k, count=count, seed=base + start, discrete=discrete,
                            obs_source=obs_source, preset=pre, episode_limit_s=episode_limit_s, worlds=worlds,
                            world_params=prm, traffic_slots=traffic_slots)  # fmt: skip
                self._remote.append((start, k, RemoteBatched(Course3DBatched, args, f"course3d worker {g}")))
        except BaseException:
            self.close()
            raise
        self.num_envs = num_envs
        self.num_agents = self.cores[0].n
        self.spec = self.cores[0].spec
        self.discrete = bool(discrete)
        self.observation_space, self.action_space = _spaces(self.cores[0])

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        """Reset every copy (copy b with seed + b when a seed is given); returns obs (B, N, obs_dim)."""
        for start, _, r in self._remote:
            r.reset_async(None if seed is None else seed + start)
        own = [c.reset(None if seed is None else seed + b) for b, c in enumerate(self.cores)]
        return np.concatenate([np.stack(own), *(r.wait() for _, _, r in self._remote)])

    def step(self, actions: NDArray[Any]) -> BatchStep:
        """Step every copy with actions (B, N, 2); copies whose agents have all ended reset themselves."""
        a = np.asarray(actions)
        b_, n, d = self.num_envs, self.num_agents, self.spec.obs_dim
        if a.shape != (b_, n, 2):
            raise ValueError(f"expected actions of shape ({b_}, {n}, 2), got {a.shape}")
        obs = np.empty((b_, n, d), dtype=np.float32)
        rew = np.empty((b_, n), dtype=np.float32)
        term = np.empty((b_, n), dtype=bool)
        trunc = np.empty((b_, n), dtype=bool)
        active = np.empty((b_, n), dtype=bool)
        reset = np.zeros(b_, dtype=bool)
        next_cp = np.empty((b_, n), dtype=np.int64)
        info: dict[str, Any] = {"reset": reset, "next_checkpoint": next_cp}
        for start, k, worker in self._remote:  # the workers step their copies while this process steps its own
            worker.step_async(a[start : start + k])
        for b, core in enumerate(self.cores):
            o, r, te, tr, ac = core.step(a[b])
            rew[b], term[b], trunc[b], active[b] = r, te, tr, ac
            if core.done:
                _ensure_final(info, b_, n, d)
                reset[b] = True
                info["final_obs"][b] = o
                info["episode_return"][b] = core.episode_return
                info["episode_length"][b] = core.episode_length
                info["outcome"][b] = core.outcome
                info["hit"][b] = core.hit
                o = core.reset()
            obs[b] = o
            next_cp[b] = core.course.next_index
        for start, k, worker in self._remote:
            st: BatchStep = worker.wait()
            sl = slice(start, start + k)
            obs[sl], rew[sl], term[sl] = st.obs, st.rewards, st.terminated
            trunc[sl], active[sl] = st.truncated, st.active
            reset[sl], next_cp[sl] = st.info["reset"], st.info["next_checkpoint"]
            if "final_obs" in st.info:
                _ensure_final(info, b_, n, d)
                for key in ("final_obs", "episode_return", "episode_length", "outcome", "hit"):
                    info[key][sl] = st.info[key]
        return BatchStep(obs=obs, rewards=rew, terminated=term, truncated=trunc, active=active, info=info)

    def close(self) -> None:
        """Stop the worker processes (none with workers = 1)."""
        for _, _, r in getattr(self, "_remote", []):
            r.close()
        self._remote = []


def _ensure_final(info: dict[str, Any], b: int, n: int, d: int) -> None:
    """The ended episodes' arrays of a batched step's info, made at its first reset (rows of copies
    that did not reset stay zero)."""
    if "final_obs" not in info:
        info["final_obs"] = np.zeros((b, n, d), dtype=np.float32)
        info["episode_return"] = np.zeros((b, n), dtype=np.float32)
        info["episode_length"] = np.zeros((b, n), dtype=np.int64)
        info["outcome"] = np.zeros((b, n), dtype=np.int8)
        info["hit"] = np.zeros((b, n), dtype=np.int8)


__all__ = [
    "DEFAULT_PRESET",
    "DEFAULT_SCENARIO",
    "EPISODE_OUTCOMES",
    "OUTCOME_NAMES",
    "Course3DBatched",
    "Course3DCore",
    "Course3DParallelEnv",
    "Course3DPreset",
    "EpisodeConfig",
    "PresetError",
    "RewardConfig",
    "WORLDS",
    "episode_outcomes",
    "load_preset",
]
