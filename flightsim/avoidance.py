"""The scripted Course3D baseline: checkpoint guidance with reactive avoidance from the 15 range rays.

:class:`AvoidancePilot` is a policy over the same observation a learned policy gets
(:func:`flightsim.policy_io.build_observations`: 54 values for 15 rays) returning the same
(yaw_cmd, pitch_cmd) in [-1, 1], so ``swarm evaluate --policy scripted`` (in-process, through the
Course3D environment) and ``swarm fly --policy scripted`` (the MAVLink policy autopilot) fly one
implementation. Numpy only.

Every decision, in the observation's heading frame (x the nose's horizontal direction, y right,
z down; metres, m/s), with the candidate headings taken about the ground track (``track_frame``):

1. *Obstacle points*: each ray that hit something (distance below the ray range) gives the point
   it hit (another UAV's airframe too, which gives the separation). Points more than
   ``vertical_window_m`` + ``vertical_window_slope`` per metre ahead below the UAV (the ground), or
   ``vertical_window_m`` + ``above_window_slope`` per metre ahead above it, are not in the way of
   level flight and are left to step 5. The window above is the wider: an up ray's hit may be a
   tower's side 50 m up, and the tower reaches down to the UAV's height.
2. *Memory*: each ray's latest hit over every ``memory_every`` decisions fills one slot, kept for
   ``memory_s`` and carried along with the UAV's own motion (its velocity, and the heading change
   read from how the checkpoint vector turned, or from the bank). The rays are 35 deg apart: a
   tower seen straight ahead falls between two rays as soon as the UAV turns away, and a
   memoryless pilot turns back into it (measured: 75 % of the UAVs through 6 training courses
   without memory, 94 % with it); a balloon can show in one decision only.
3. *Heading*: candidate headings every ``candidate_step_deg`` within +-``candidate_span_deg`` of the
   track are scored by ``goal_weight * (1 - cos(candidate - checkpoint bearing))``, plus
   ``turn_weight * (1 - cos(candidate))``, plus ``commit_weight * (1 - cos(candidate - turning))``
   where ``turning`` is the heading the UAV's bank (read from the rays' attitude) says it turns to
   (it keeps a detour on the side it started), plus, for the worst point ahead of the candidate's
   path (a turn of ``turn_radius_m`` onto it, then straight; along-track s in (0, lookahead_m))
   passing within ``clearance_m`` of it (cross-track c), ``obstacle_weight * (1 - c / clearance_m)
   * (1 - s / lookahead_m)^0.5``; the best candidate is flown with ``yaw_cmd = candidate /
   full_yaw_deg`` (clipped). The clearance stands for the obstacle's unseen extent beyond the hit
   point plus a margin. The goal term is dropped while the checkpoint lies inside a turn circle of
   ``turn_radius_m`` abeam (fly on straight to open the turn instead of orbiting it). About the
   track rather than the nose: a hard reversal swings the nose 5-10 deg per decision, and every
   point and the checkpoint with it, which made a UAV dither left-right into a tower dead ahead.
4. *Traffic* (when the caller knows the other aircraft: ``traffic``, as ADS-B In reports them;
   the evaluation passes every other UAV from truth, the policy autopilot what ADSB_VEHICLE said):
   each candidate is flown straight on at the UAV's speed and each aircraft along the turn it was
   seen flying (its velocity's turn since the last decision, held ``traffic_turn_s``, then straight
   on); a closest approach d below ``separation_m`` within ``traffic_horizon_s``, at time t, with
   less than ``traffic_vertical_m`` of height between them then, adds ``traffic_weight * (1 - d /
   separation_m) * (1 - t / horizon)^0.5`` (the worst aircraft). The rays see another UAV only
   within +-70 deg of the nose; two UAVs side by side, one detouring into the other, need this; and
   two side by side before a building, each turning round it towards the other, need the turn.
5. *Scan*: while no obstacle point is in the way within ``lookahead_m``, the chosen heading is
   swung by ``scan_amplitude_deg`` * sin(2 pi t / ``scan_period_s``) (each UAV at its own phase),
   unless the heading swung to costs more than ``scan_margin`` above the best (traffic that way).
   A 12 m tower midway between two level rays 35 deg apart shows only within ~40 m, too late to
   turn; the swing sweeps the gaps.
6. *Climb*: the flight-path angle is driven to the checkpoint's elevation (limited to
   +-``max_climb_deg``); a hit within ``floor_clearance_m`` below (the ground, a roof) commands
   the full climb, one within that above (a balloon's underside) the full descent.
   ``pitch_cmd = pitch_gain * (sin(gamma_cmd) - sin(gamma))`` (clipped), as the pitch target
   integrates it.

Measured (tuned on training-seed courses: ``generate_course(training_seed(k))``, one episode each, 6 UAVs,
UAVs through all checkpoints / UAVs crashed; then ``swarm evaluate --policy scripted`` once on the paper's
course, turbulence seeds 0-19; the one exception: the dithering that led to the track frame was found by
replaying a crash the earlier pilot had on the paper's course, seed 2):

| pilot | training courses 0-19 | paper's course |
|---|---|---|
| before this version (nose frame, snapshot memory, traffic flying straight) | 0-9: 55 / 5 of 60 | 117 / 3 of 120 |
| + headings about the track, every hit in the memory | 111 / 9 of 120 | -- |
| + the wider window above | 114 / 6 | -- |
| + the scan | 116 / 4 (two UAV pairs) | -- |
| + traffic predicted along its turn (the defaults) | 120 / 0 (0-25: 156 / 0 of 156) | **120 / 0** |

With the first four, every collision left on the training courses was between two UAVs (two side by
side at the start, turning round one building towards each other; two orbiting a missed checkpoint);
predicting each along its turn removed them. On the paper's course all 120 UAVs pass every checkpoint
with no collision: the baseline's bar (>= 5 of 6 through, none crashed); so do all 120 on the four test
courses (5 episodes each). The price is time: its completion time there is 260.8 s [255.8, 265.8] and its
flight 6.0 km per UAV, against the procedural PPO's 194.0 s and 4.8 km for its arrivals (the detours, and the scan).

State: the memory, per row of the observation batch. One instance flies one fixed set of UAVs
(the rows of every call, in the same order); call :meth:`AvoidancePilot.reset` at a new episode,
and give each separately stepped vehicle its own :meth:`AvoidancePilot.fork`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightsim.constants import G_M_S2
from flightsim.policy_io import (
    ACTION_NAMES,
    CommandConfig,
    ObservationConfig,
    obs_dim,
    observation_names,
    ray_directions_body,
)
from flightsim.presets import COURSE3D_PRESET, load_sections
from flightsim.scenario import Scenario

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class AvoidanceConfig:
    """Gains and geometry of :class:`AvoidancePilot` (defaults: the Aerosonde at 23 m/s, 15 rays of 250 m)."""

    observation: ObservationConfig = field(default_factory=ObservationConfig)
    """How the observation was scaled (the env's preset; ray_range_m the scenario's ray range)."""
    clearance_m: float = 40.0
    """A candidate heading passing within this of an obstacle point is penalised, metres (the
    obstacle's extent beyond the point it showed, plus a margin)."""
    lookahead_m: float = 220.0
    """Obstacle points farther along a candidate's line than this do not count, metres."""
    memory_s: float = 8.0
    """Obstacle points are remembered this long, carried along with the UAV's own motion, seconds
    (the 15 rays are 35 deg apart: a tower seen once falls between them when the UAV turns away)."""
    memory_every: int = 5
    """A snapshot of the obstacle points is kept every this many decisions (0: no memory)."""
    decision_dt_s: float = 0.1
    """Time between two calls (Course3D's control period), seconds: carries the memory along."""
    vertical_window_m: float = 22.0
    """Obstacle points within this height of the UAV (plus vertical_window_slope per metre
    ahead) are in the way of level flight, metres."""
    vertical_window_slope: float = 0.1
    """See vertical_window_m: growth of the window per metre ahead (the climb a detour may bring)."""
    above_window_slope: float = 0.7
    """Growth of the window above the UAV per metre ahead (vertical_window_slope below it): an up ray's
    hit may be a tower's side, which reaches down to the UAV's height, or a balloon's, which does not."""
    candidate_span_deg: float = 100.0
    """Candidate headings cover +-this about the nose, degrees."""
    candidate_step_deg: float = 5.0
    """Spacing of the candidate headings, degrees."""
    track_frame: bool = True
    """Candidate headings, the path arcs and the traffic geometry are taken about the ground track
    (the velocity's direction) instead of the nose: the turn starts along the velocity, and a nose
    that swings 5-10 deg per decision with the yaw transients of a hard reversal turned every
    obstacle point with it (measured: UAVs dithering left-right into a tower dead ahead)."""
    scan_amplitude_deg: float = 25.0
    """While no obstacle point is in the way within lookahead_m, the chosen heading is swung by
    +-this, degrees (0: off): the level rays are 35 deg apart, and a 12 m tower midway between two of
    them shows only within ~40 m; the swing sweeps the gaps."""
    scan_period_s: float = 6.0
    """Period of the swing, seconds."""
    scan_margin: float = 0.25
    """The swing is left out where the heading it swings to costs more than this above the best (the
    goal term of a 25 deg swing costs ~0.12; traffic that way costs more)."""
    goal_weight: float = 1.0
    """Weight of the heading error to the checkpoint, per (1 - cos)."""
    turn_weight: float = 0.15
    """Weight of the turn away from the nose, per (1 - cos) (keeps a detour on the side it started)."""
    obstacle_weight: float = 6.0
    """Weight of the closest obstacle point of a candidate's line."""
    commit_weight: float = 0.6
    """Weight of the change from the heading the UAV is turning to now, per (1 - cos): its bank
    angle (read from the rays' attitude in the observation) shows the last decision, which keeps a
    detour on one side instead of dithering between two."""
    bank_limit_deg: float = 45.0
    """The command mapping's bank limit (a full yaw command banks this much), degrees."""
    full_yaw_deg: float = 25.0
    """A candidate this far off the nose gets the full yaw command, degrees."""
    turn_radius_m: float = 55.0
    """Turn radius at 23 m/s and 40 deg of bank, metres (a checkpoint inside that circle abeam is not chased)."""
    max_climb_deg: float = 8.0
    """Largest commanded flight-path angle up or down, degrees (the Aerosonde sustains ~10 up)."""
    climb_per_m: float = 1.0
    """Commanded flight-path angle per the checkpoint's elevation angle (1: straight at it)."""
    altitude_lead_m: float = 150.0
    """The elevation angle is taken over at most this horizontal distance, metres: a UAV reaches its
    checkpoint's (its altitude layer's) height well before the checkpoint, and the layers keep the
    fleet apart vertically where their paths converge."""
    floor_clearance_m: float = 30.0
    """A down ray's hit less than this below the UAV commands the full climb, metres."""
    pitch_gain: float = 2.5
    """pitch_cmd per unit of (sin(gamma_cmd) - sin(gamma))."""
    separation_m: float = 25.0
    """Traffic: a candidate heading whose straight flight brings another aircraft within this
    horizontal distance is penalised, metres (the Aerosonde's 2.9 m span many times over: the
    others' turns and the turbulence move both within the horizon)."""
    traffic_vertical_m: float = 8.0
    """Traffic this far above or below at the closest approach is not in the way, metres (less than
    the altitude layers' spacing, so two UAVs on neighbouring layers pass each other)."""
    traffic_horizon_s: float = 8.0
    """Traffic conflicts are looked for this far ahead, seconds (both flying straight on)."""
    traffic_turn_s: float = 3.0
    """Traffic seen turning (its velocity's direction changing between two decisions) is predicted to
    hold that turn rate this long, then fly straight on, seconds (0: straight from now)."""
    traffic_weight: float = 3.0
    """Weight of the worst traffic conflict of a candidate: half obstacle_weight, as the other aircraft
    gives way too (and a UAV never trades a tower for a neighbour; measured on training courses 0-9:
    57 of 60 UAVs through at 3, 54 without traffic, 3 collisions in 3 courses at 6)."""

    def __post_init__(self) -> None:
        for name in ("clearance_m", "lookahead_m", "decision_dt_s", "candidate_step_deg", "full_yaw_deg",
                     "turn_radius_m", "max_climb_deg", "pitch_gain", "altitude_lead_m", "separation_m",
                     "traffic_vertical_m", "traffic_horizon_s", "scan_period_s"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.memory_every < 0:
            raise ValueError(f"memory_every must be >= 0, got {self.memory_every!r}")
        if not 0.0 < self.candidate_span_deg <= 180.0:
            raise ValueError(f"candidate_span_deg must be in (0, 180], got {self.candidate_span_deg!r}")
        for name in ("goal_weight", "turn_weight", "obstacle_weight", "commit_weight", "memory_s", "traffic_turn_s",
                     "vertical_window_m", "vertical_window_slope", "above_window_slope", "floor_clearance_m",
                     "climb_per_m", "traffic_weight", "scan_amplitude_deg", "scan_margin"):  # fmt: skip
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


class AvoidancePilot:
    """The scripted baseline as a policy callable: obs (M, 9 + 3 R) -> actions (M, 2) float32 in [-1, 1].

    ``spec`` is Course3D's (continuous actions), so evaluation and the policy autopilot check it
    like an exported policy's. See the module docstring for the law.
    """

    def __init__(
        self,
        config: AvoidanceConfig | None = None,
        n_rays: int = 15,
        ray_dirs_body: ArrayLike | None = None,
        first_uav: int = 0,
    ) -> None:
        """ray_dirs_body: (n_rays, 3) unit ray directions, body frame (default the paper's 15:
        :func:`flightsim.policy_io.ray_directions_body`), to read the attitude from the rays.
        first_uav: the fleet index of the first row of every call (each UAV's scan phase follows its
        index, so a pilot per vehicle swings as the same UAV's row of one batched pilot)."""
        self.first_uav = int(first_uav)
        self.config = config if config is not None else AvoidanceConfig()
        self.n_rays = int(n_rays)
        dirs = ray_directions_body() if ray_dirs_body is None else np.asarray(ray_dirs_body, dtype=float)
        if dirs.shape != (self.n_rays, 3):
            raise ValueError(f"expected ray_dirs_body of shape ({self.n_rays}, 3), got {dirs.shape}")
        self.ray_dirs_body = dirs
        self.spec: dict[str, Any] = {
            "env": "course3d",
            "obs_dim": obs_dim(self.n_rays),
            "act_dim": 2,
            "discrete": False,
            "n_choices": 0,
            "obs_names": list(observation_names(self.n_rays)),
            "act_names": list(ACTION_NAMES),
        }
        c = self.config
        k = int(math.floor(c.candidate_span_deg / c.candidate_step_deg))
        self._cand_rad = np.radians(np.arange(-k, k + 1) * c.candidate_step_deg)
        self._cand_u = np.stack([np.cos(self._cand_rad), np.sin(self._cand_rad)], axis=-1)  # (C, 2)
        self.reset()

    @classmethod
    def for_scenario(cls, scenario: Scenario, preset: str | Path = COURSE3D_PRESET) -> AvoidancePilot:
        """The pilot for a Course3D scenario: the preset's observation scaling and bank limit, the
        scenario's ray range and layout (what the environment and the policy autopilot observe)."""
        parts = load_sections(preset, {"command": CommandConfig, "observation": ObservationConfig},
                              ignore=("reward", "episode"))  # fmt: skip
        rays = scenario.sensors.rays
        obs = dataclasses.replace(parts["observation"], ray_range_m=rays.range_m)
        cfg = AvoidanceConfig(observation=obs, bank_limit_deg=parts["command"].bank_limit_deg)
        dirs = ray_directions_body(rays.planes_deg, rays.per_plane, rays.half_angle_deg)
        return cls(cfg, len(dirs), dirs)

    def reset(self) -> None:
        """Forget every remembered obstacle point (call it when a new episode starts)."""
        self._prev: FloatArray | None = None
        self._memory: FloatArray | None = None
        self._calls = 0
        self._prev_traffic: FloatArray | None = None

    def fork(self, uav: int = 0) -> AvoidancePilot:
        """A fresh pilot of the same configuration for the fleet's UAV ``uav`` (one per vehicle where each
        flies its own calls: the policy autopilot's)."""
        return AvoidancePilot(self.config, self.n_rays, self.ray_dirs_body, first_uav=uav)

    uses_traffic = True
    """Callers that know the other aircraft pass them as ``traffic`` (the evaluation, the policy autopilot)."""

    def __call__(self, obs: NDArray[Any], traffic: ArrayLike | None = None) -> NDArray[np.float32]:
        """Actions (M, 2) for observations (M, obs_dim) of the same M UAVs as the last call (or (2,) for one row).

        traffic: (M, K, 6) the other aircraft each UAV knows of (:func:`flightsim.policy_io.
        traffic_in_heading_frame`: relative position and own velocity in its heading frame, m and
        m/s; NaN rows none), or None (the rays alone). A call with another number of rows than the
        last starts a new memory.
        """
        x = np.asarray(obs, dtype=np.float64)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[-1] != self.spec["obs_dim"]:
            raise ValueError(f"expected observations of {self.spec['obs_dim']} values, got shape {x.shape}")
        tr = None
        if traffic is not None:
            tr = np.asarray(traffic, dtype=np.float64).reshape(len(x), -1, 6) if np.size(traffic) else None
        turn = self._traffic_turn_rates(x, tr) if tr is not None else None
        memory = self._remember(x)
        costs = self.heading_costs(x, memory)
        if tr is not None:
            costs = costs + self.config.traffic_weight * self.traffic_penalty(x, tr, turn)
        yaw = self._cand_rad[np.argmin(costs, axis=1)]
        c = self.config
        if c.scan_amplitude_deg > 0.0:
            pts, relevant = self.obstacle_points(x)
            p = np.concatenate([np.where(relevant[..., None], pts, np.nan), memory], axis=1)
            with np.errstate(invalid="ignore"):
                ahead = (p[..., 0] > 0.0) & (np.hypot(p[..., 0], p[..., 1]) < c.lookahead_m)
            uav = self.first_uav + np.arange(len(x))  # each UAV at its own phase, 2.4 rad from the last
            phase = 2.0 * math.pi * (self._calls - 1) * c.decision_dt_s / c.scan_period_s + 2.4 * uav
            swung = yaw + math.radians(c.scan_amplitude_deg) * np.sin(phase)
            # the swing stays off where it costs more than the scan margin (traffic that way)
            step = math.radians(c.candidate_step_deg)
            k = np.clip(np.round((swung - self._cand_rad[0]) / step), 0, len(self._cand_rad) - 1).astype(int)
            extra = costs[np.arange(len(x)), k] - costs.min(axis=1)
            yaw = np.where(ahead.any(axis=1) | (extra > c.scan_margin), yaw, swung)
        yaw_cmd = np.clip(yaw / math.radians(c.full_yaw_deg), -1.0, 1.0)
        out = np.stack([yaw_cmd, self.pitch_cmd(x)], axis=-1).astype(np.float32)
        return out[0] if single else out

    # --- memory ---

    def yaw_change_rad(self, prev: FloatArray, x: FloatArray) -> FloatArray:
        """(M,) heading change from observation prev to x (one decision apart), rad, positive right.

        From the checkpoint vector (fixed in the world): where the last observation's vector would be
        after flying its velocity for decision_dt_s, against where it is; from the bank
        (g tan(roll) / V) where the checkpoint changed or is too near to tell.
        """
        c = self.config
        dt = c.decision_dt_s
        vel0, rel0, _, _ = self._parts(prev)
        vel1, rel1, _, _ = self._parts(x)
        pred = rel0 - vel0 * dt
        same = np.abs(np.linalg.norm(pred, axis=-1) - np.linalg.norm(rel1, axis=-1)) < 10.0
        same &= np.hypot(rel1[:, 0], rel1[:, 1]) > 40.0
        from_cp = np.arctan2(pred[:, 1], pred[:, 0]) - np.arctan2(rel1[:, 1], rel1[:, 0])
        from_cp = (from_cp + math.pi) % (2.0 * math.pi) - math.pi
        roll, _ = self.roll_pitch_rad(x)
        speed = np.maximum(np.hypot(vel1[:, 0], vel1[:, 1]), 5.0)
        from_bank = G_M_S2 * np.tan(roll) / speed * dt
        return np.asarray(np.where(same, from_cp, from_bank))

    def _remember(self, x: FloatArray) -> FloatArray:
        """(M, P, 3) remembered obstacle points in x's heading frame (NaN: empty), after storing x's."""
        c = self.config
        m = len(x)
        slots = max(1, int(math.ceil(c.memory_s / (c.decision_dt_s * max(c.memory_every, 1)))))
        if self._prev is None or self._memory is None or self._prev.shape != x.shape:
            self._memory = np.full((m, slots, self.n_rays, 3), np.nan)
            self._calls = 0
        else:
            vel0, _, _, _ = self._parts(self._prev)
            mem = self._memory - (vel0 * c.decision_dt_s)[:, None, None, :]
            dpsi = self.yaw_change_rad(self._prev, x)[:, None, None]
            cs, sn = np.cos(dpsi), np.sin(dpsi)
            nx = cs * mem[..., 0] + sn * mem[..., 1]
            ny = -sn * mem[..., 0] + cs * mem[..., 1]
            mem[..., 0], mem[..., 1] = nx, ny
            with np.errstate(invalid="ignore"):
                mem[mem[..., 0] < -50.0] = np.nan  # well behind: no longer in the way
            self._memory = mem
        if c.memory_every > 0:
            # a slot holds each ray's latest hit over memory_every decisions: a balloon between two
            # rays shows in one decision only, and a snapshot of every k-th would miss it
            pts, relevant = self.obstacle_points(x)
            slot = (self._calls // c.memory_every) % slots
            if self._calls % c.memory_every == 0:
                self._memory[:, slot] = np.nan
            self._memory[:, slot] = np.where(relevant[..., None], pts, self._memory[:, slot])
        self._calls += 1
        self._prev = x.copy()
        return self._memory.reshape(m, -1, 3)

    # --- the observation, unscaled ---

    def _parts(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
        """vel (M, 3) m/s, cp_rel (M, 3) m, ray hit points (M, R, 3) m and hit (M, R), heading frame."""
        o = self.config.observation
        vel = x[:, 0:3] * o.velocity_scale_m_s
        rel = x[:, 3:6] * o.rel_pos_scale_m
        pts = x[:, 9:].reshape(len(x), self.n_rays, 3) * o.ray_range_m
        hit = np.linalg.norm(pts, axis=-1) < 0.995 * o.ray_range_m
        return vel, rel, pts, hit

    def roll_pitch_rad(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(M,) roll and pitch, rad, read from the rays: each ray's hit vector is its body direction
        turned by roll and pitch into the heading frame (the rotation fitted to all rays, Procrustes)."""
        _, _, pts, _ = self._parts(x)
        u = pts / np.maximum(np.linalg.norm(pts, axis=-1, keepdims=True), 1e-9)  # (M, R, 3)
        h = np.einsum("mri,rj->mij", u, self.ray_dirs_body)  # sum u b^T: R = U V^T of its SVD
        uu, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(uu @ vt))
        uu[:, :, 2] *= d[:, None]
        rot = uu @ vt  # (M, 3, 3) body -> heading frame = Ry(pitch) Rx(roll)
        return np.arctan2(rot[:, 2, 1], rot[:, 2, 2]), -np.arcsin(np.clip(rot[:, 2, 0], -1.0, 1.0))

    def obstacle_points(self, x: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Hit points (M, R, 3), heading frame, m, and (M, R) which of them are in the way of level flight."""
        c = self.config
        _, _, pts, hit = self._parts(x)
        ahead = np.maximum(np.hypot(pts[..., 0], pts[..., 1]), 0.0)
        slope = np.where(pts[..., 2] < 0.0, c.above_window_slope, c.vertical_window_slope)  # z down: < 0 above
        window = c.vertical_window_m + slope * ahead
        return pts, hit & (np.abs(pts[..., 2]) <= window)

    def heading_costs(self, x: FloatArray, memory_ned: FloatArray | None = None) -> FloatArray:
        """(M, C) cost of each candidate heading (:attr:`candidates_deg`) for observations x (M, D).

        memory_ned: (M, P, 3) remembered obstacle points in the current heading frame, m (NaN: none).
        """
        c = self.config
        _, rel, _, _ = self._parts(x)
        pts, relevant = self.obstacle_points(x)
        p = np.where(relevant[..., None], pts, np.nan)[..., :2]  # (M, R, 2)
        if memory_ned is not None:
            p = np.concatenate([p, memory_ned[..., :2]], axis=1)
        track = self.track_rad(x)
        p = _rotate_xy(p, -track)
        bearing = np.arctan2(rel[:, 1], rel[:, 0]) - track  # (M,) about the reference direction
        bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
        dist_h = np.hypot(rel[:, 0], rel[:, 1])
        # a checkpoint inside the turn circle abeam cannot be turned onto: fly on to open the turn
        inside = dist_h < 2.0 * c.turn_radius_m * np.abs(np.sin(bearing)) * 1.05
        goal_w = np.where(inside & (np.abs(bearing) > math.radians(45.0)), 0.0, c.goal_weight)
        cand = self._cand_rad[None, :]
        cost = goal_w[:, None] * (1.0 - np.cos(cand - bearing[:, None])) + c.turn_weight * (1.0 - np.cos(cand))
        roll, _ = self.roll_pitch_rad(x)
        turning = math.radians(c.full_yaw_deg) * np.tan(roll) / math.tan(math.radians(c.bank_limit_deg))
        cost = cost + c.commit_weight * (1.0 - np.cos(cand - turning[:, None]))
        d, along = self._path_distances(p)
        with np.errstate(invalid="ignore"):
            near = (along < c.lookahead_m) & (d < c.clearance_m)
        closeness = np.sqrt(np.clip(1.0 - np.nan_to_num(along, nan=c.lookahead_m) / c.lookahead_m, 0.0, 1.0))
        pen = np.where(near, (1.0 - np.nan_to_num(d) / c.clearance_m) * closeness, 0.0).max(axis=1)  # (M, C)
        return np.asarray(cost + c.obstacle_weight * pen)

    def track_rad(self, x: FloatArray) -> FloatArray:
        """(M,) the direction candidates are taken about, rad right of the nose: the ground track
        (track_frame), else 0 (the nose)."""
        if not self.config.track_frame:
            return np.zeros(len(x))
        vel, _, _, _ = self._parts(x)
        return np.asarray(np.where(np.hypot(vel[:, 0], vel[:, 1]) > 1.0, np.arctan2(vel[:, 1], vel[:, 0]), 0.0))

    def _path_distances(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Closest approach (M, P, C) of each candidate's path to points p (M, P, 2), and how far along
        the path it comes, metres (inf where the point is behind the path's start).

        A candidate's path is a turn of turn_radius_m onto its heading, then a straight line.
        """
        r = self.config.turn_radius_m
        psi = self._cand_rad  # (C,)
        sig = np.where(psi >= 0.0, 1.0, -1.0)
        span = np.abs(psi)
        qx, qy = p[..., 0:1], p[..., 1:2]  # (M, P, 1)
        # the turn: centre (0, sig r); a point at angle a along it lies at (r sin a, sig r (1 - cos a))
        rx, ry = qx, sig * (qy - sig * r)  # the point about the centre, mirrored to a right turn
        rho = np.hypot(rx, ry)
        ang = np.arctan2(rx, -ry)  # 0 at the start, growing along the turn
        on_arc = (ang >= 0.0) & (ang <= span)
        end = np.stack([r * np.sin(span), sig * r * (1.0 - np.cos(span))], axis=-1)  # (C, 2)
        d_start = np.hypot(qx, qy)
        with np.errstate(invalid="ignore"):
            d_arc = np.where(on_arc, np.abs(rho - r), np.inf)
            ex, ey = qx - end[:, 0], qy - end[:, 1]
            s = ex * self._cand_u[:, 0] + ey * self._cand_u[:, 1]
            cross = np.abs(ex * self._cand_u[:, 1] - ey * self._cand_u[:, 0])
            d_line = np.where(s > 0.0, cross, np.hypot(ex, ey))
            d_first = np.where(qx > 0.0, d_start, np.inf)  # points behind the UAV are not in its way
            d = np.minimum(np.minimum(d_arc, d_line), np.where(span > 0.0, d_first, np.inf))
            along = np.where(d == d_arc, r * ang, r * span + np.maximum(s, 0.0))
            along = np.where((qx <= 0.0) & (s <= 0.0), np.inf, along)
        return np.asarray(d), np.asarray(along)

    def _traffic_turn_rates(self, x: FloatArray, traffic: FloatArray) -> FloatArray | None:
        """(M, K) each aircraft's turn rate, rad/s (positive right), from how its velocity turned since the
        last call (its heading-frame angle's change plus the UAV's own heading change); None on a first
        call or another traffic shape. Stores traffic for the next call."""
        c = self.config
        prev, self._prev_traffic = self._prev_traffic, traffic.copy()
        if prev is None or self._prev is None or prev.shape != traffic.shape or self._prev.shape != x.shape:
            return None
        dpsi = self.yaw_change_rad(self._prev, x)[:, None]
        with np.errstate(invalid="ignore"):
            d = np.arctan2(traffic[..., 4], traffic[..., 3]) - np.arctan2(prev[..., 4], prev[..., 3]) + dpsi
            d = (d + math.pi) % (2.0 * math.pi) - math.pi
            # no faster than the bank limit turns an aircraft at 20 m/s, a little under cruise (the rest is noise)
            lim = G_M_S2 * math.tan(math.radians(c.bank_limit_deg)) / 20.0
            return np.asarray(np.clip(np.nan_to_num(d / c.decision_dt_s), -lim, lim))

    def traffic_penalty(self, x: FloatArray, traffic: FloatArray, turn_rad_s: FloatArray | None = None) -> FloatArray:
        """(M, C) worst traffic conflict of each candidate heading, 0..1 (0: none).

        Each candidate is flown straight on at the UAV's horizontal speed, each aircraft of traffic
        (M, K, 6) goes on at its velocity; their closest horizontal approach d within
        traffic_horizon_s, at time t, is a conflict when d < separation_m and the height between
        them then is below traffic_vertical_m: (1 - d / separation_m) * (1 - t / horizon)^0.5.
        """
        c = self.config
        vel, _, _, _ = self._parts(x)
        speed = np.hypot(vel[:, 0], vel[:, 1])  # (M,)
        track = self.track_rad(x)
        p0 = _rotate_xy(traffic[:, :, 0:2], -track)  # (M, K, 2) about the reference direction
        v0 = _rotate_xy(traffic[:, :, 3:5], -track)
        t = np.linspace(0.0, c.traffic_horizon_s, int(round(c.traffic_horizon_s / 0.25)) + 1)  # (T,)
        # each aircraft along its turn (held traffic_turn_s, then straight), or straight without turn rates
        w = np.zeros(p0.shape[:2]) if turn_rad_s is None else np.asarray(turn_rad_s, dtype=float)
        th = np.minimum(t, c.traffic_turn_s)  # (T,) time spent turning
        ang = w[..., None] * th  # (M, K, T) turned so far
        with np.errstate(invalid="ignore", divide="ignore"):
            small = np.abs(w[..., None]) < 1e-3
            fs = np.where(small, th, np.sin(ang) / np.where(small, 1.0, w[..., None]))  # int cos(w s) ds
            fc = np.where(small, 0.5 * w[..., None] * th**2, (1.0 - np.cos(ang)) / np.where(small, 1.0, w[..., None]))
            vx, vy = v0[..., 0:1], v0[..., 1:2]  # (M, K, 1)
            rest = t - th  # straight on after the turn, along the turned velocity
            ca, sa = np.cos(ang), np.sin(ang)
            ox = p0[..., 0:1] + vx * fs - vy * fc + (vx * ca - vy * sa) * rest  # (M, K, T)
            oy = p0[..., 1:2] + vy * fs + vx * fc + (vy * ca + vx * sa) * rest
            ux = speed[:, None, None] * self._cand_u[None, :, 0, None] * t  # (M, C, T) own x along each candidate
            uy = speed[:, None, None] * self._cand_u[None, :, 1, None] * t
            rx, ry = ox[:, :, None, :] - ux[:, None], oy[:, :, None, :] - uy[:, None]  # (M, K, C, T) relative
            # the closest approach on each sample interval, the relative motion taken as straight over it
            dx, dy = np.diff(rx, axis=-1), np.diff(ry, axis=-1)
            u = np.clip(-(rx[..., :-1] * dx + ry[..., :-1] * dy) / np.maximum(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
            d = np.hypot(rx[..., :-1] + u * dx, ry[..., :-1] + u * dy)  # (M, K, C, T - 1)
            tc = t[:-1] + u * np.diff(t)
            climb = traffic[:, :, None, 5, None] - vel[:, None, None, 2, None]  # (M, K, 1, 1) relative, m/s down
            dz = np.abs(traffic[:, :, None, 2, None] + climb * tc)
            conflict = (d < c.separation_m) & (dz < c.traffic_vertical_m)
            pen = np.where(conflict, (1.0 - d / c.separation_m) * np.sqrt(1.0 - tc / c.traffic_horizon_s), 0.0)
        return np.asarray(np.nan_to_num(pen).max(axis=(1, 3), initial=0.0))

    @property
    def candidates_deg(self) -> FloatArray:
        """(C,) the candidate headings relative to the nose, degrees (positive right)."""
        return np.asarray(np.degrees(self._cand_rad))

    def pitch_cmd(self, x: FloatArray) -> FloatArray:
        """(M,) pitch commands in [-1, 1]: flight-path angle to the checkpoint's elevation, or up over a floor."""
        c = self.config
        vel, rel, pts, hit = self._parts(x)
        speed = np.maximum(np.linalg.norm(vel, axis=-1), 1.0)
        sin_gamma = -vel[:, 2] / speed
        elev = np.arctan2(-rel[:, 2], np.minimum(np.hypot(rel[:, 0], rel[:, 1]), c.altitude_lead_m))
        lim = math.radians(c.max_climb_deg)
        gamma_cmd = np.clip(c.climb_per_m * elev, -lim, lim)
        # a floor close below (the ground, a roof: a hit below the UAV, within floor_clearance_m)
        horiz = np.hypot(pts[..., 0], pts[..., 1])
        near = hit & (horiz < 4.0 * c.floor_clearance_m)
        below = near & (pts[..., 2] > 0.0) & (pts[..., 2] < c.floor_clearance_m)
        above = near & (pts[..., 2] <= 0.0) & (pts[..., 2] > -c.floor_clearance_m)
        gamma_cmd = np.where(above.any(axis=1), -lim, gamma_cmd)
        gamma_cmd = np.where(below.any(axis=1), lim, gamma_cmd)
        return np.asarray(np.clip(c.pitch_gain * (np.sin(gamma_cmd) - sin_gamma), -1.0, 1.0))


def _rotate_xy(v: FloatArray, angle_rad: FloatArray) -> FloatArray:
    """v (M, ..., 2) turned by angle_rad (M,) about z (positive: x towards y), a copy."""
    a = np.asarray(angle_rad, dtype=float).reshape((-1,) + (1,) * (v.ndim - 2))
    cs, sn = np.cos(a), np.sin(a)
    return np.stack([cs * v[..., 0] - sn * v[..., 1], sn * v[..., 0] + cs * v[..., 1]], axis=-1)


__all__ = ["AvoidanceConfig", "AvoidancePilot"]
