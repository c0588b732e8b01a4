"""A classical P2D pilot (the non-learned baseline): follow the shortest path, avoid the other UAVs.

Each step, every UAV flying scores a fan of candidate actions (``heading_choices`` heading changes
x ``speed_choices`` speed changes with the speed action, headings only without it) by flying each
``horizon_steps`` steps ahead (the heading change held for ``turn_steps`` steps, then straight, at
the candidate's new speed) and keeps the cheapest. The cost of a candidate:

* the geodesic distance to the goal at its end (the grid's Dijkstra field, i.e. the A* path:
  :meth:`flightsim.envs.p2d.P2DMap.potential_m`), or a bonus when it reaches the goal disc;
* ``crash_cost`` if any sampled point (every half step) comes within ``safe_dist_obstacle_m`` +
  ``obstacle_margin_m`` of an obstacle, plus ``obstacle_weight`` x the shortfall below
  ``obstacle_clear_m`` (keeping off walls);
* for the other UAVs, extrapolated at their current velocity (velocity obstacles sampled at the
  same points): ``crash_cost`` / k at look-ahead step k if closer than ``safe_dist_uav_m`` +
  ``uav_margin_m``, plus ``uav_weight`` x the squared shortfall below ``uav_clear_m``;
* ``turn_weight`` x (heading change)^2.

Speed comes in through the cost only: a candidate that slows down gets less far (costlier) but may
let another UAV pass first. Ties are broken by the order of the fan (straight first).

It knows the map (as any A* planner does) and the positions and velocities of the UAVs still
flying (as a MAVLink ground station or ADS-B would), nothing else. Its settings are fixed from the
environment's safe distances and were set on procedural training worlds (seeds at or above
:data:`flightsim.envs.p2d_worlds.HELDOUT_SEED_LIMIT`), never on the paper's maps or the held-out ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from flightsim.envs.p2d import P2DParallelEnv

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class PilotSettings:
    """The scripted P2D pilot's settings (see the module docstring)."""

    heading_choices: int = 9
    """Heading changes tried, evenly spaced over [-1, 1] (odd: straight is one of them)."""
    speed_choices: int = 3
    """Speed changes tried with the speed action, evenly spaced over [-1, 1] (odd)."""
    horizon_steps: int = 6
    """Steps each candidate is flown ahead."""
    turn_steps: int = 2
    """Steps the candidate's heading change is held, then straight."""
    goal_bonus_m: float = 100.0
    """Cost taken off a candidate that reaches the goal disc (metres of path), less 1 per step to it."""
    crash_cost: float = 1000.0
    """Cost of a predicted crash with another UAV at look-ahead step 1 (divided by the step: less certain later)."""
    obstacle_cost: float = 3000.0
    """Cost of a predicted crash into an obstacle (certain: the map does not move)."""
    obstacle_margin_m: float = 0.05
    """A point within safe_dist_obstacle_m + this of an obstacle counts as a crash, metres."""
    obstacle_clear_m: float = 0.6
    """Clearance below which the obstacle shortfall is charged, metres."""
    obstacle_weight: float = 2.0
    """Cost per metre of obstacle shortfall (summed over the sampled points)."""
    uav_margin_m: float = 0.2
    """Another UAV within safe_dist_uav_m + this counts as a crash, metres."""
    uav_clear_m: float = 2.5
    """Distance to another UAV below which the shortfall is charged, metres."""
    uav_weight: float = 1.0
    """Cost per squared metre of UAV shortfall (summed over the sampled points and UAVs)."""
    turn_weight: float = 0.05
    """Cost per (heading change)^2."""


class P2DPilot:
    """``pilot(obs dict) -> action dict`` for a :class:`~flightsim.envs.p2d.P2DParallelEnv` (it reads the
    env's state, not the observations): actions of the env's form ([heading, speed] changes, or heading only)."""

    def __init__(self, env: P2DParallelEnv, settings: PilotSettings | None = None) -> None:
        if env.discrete:
            raise ValueError("the scripted P2D pilot flies continuous actions (discrete=False)")
        self.env = env
        self.s = settings or PilotSettings()
        p = env.params
        self.speed_action = env.spec.act_dim == 2
        a = np.linspace(-1.0, 1.0, self.s.heading_choices)
        a = a[np.argsort(np.abs(a), kind="stable")]  # straight first: ties keep it
        v = np.linspace(-1.0, 1.0, self.s.speed_choices) if self.speed_action else np.zeros(1)
        v = v[np.argsort(-v, kind="stable")]  # fastest first
        aa, vv = np.meshgrid(a, v, indexing="ij")
        # each (heading, speed) change is tried with two continuations after turn_steps: straight on,
        # or the same turn held to the horizon (a way out of a pocket that straight on would hit)
        self.cand_a = np.concatenate([aa.ravel(), aa.ravel()])  # (C,)
        self.cand_v = np.concatenate([vv.ravel(), vv.ravel()])
        self.cand_hold = np.repeat([False, True], aa.size)
        self.max_turn = math.radians(p.max_turn_deg)

    def __call__(self, obs: dict[str, Any]) -> dict[str, NDArray[np.float32]]:
        env, s = self.env, self.s
        m, p = env.map, env.params
        names = [a for a in env.possible_agents if a in obs]
        if not names:
            return {}
        live = np.array([a in env.agents for a in env.possible_agents])
        pos, hd, sp = env.positions_m, env.headings_rad, env.speeds_m_s
        n = len(pos)
        dt = m.dt_s
        c = len(self.cand_a)
        h = s.horizon_steps
        # candidate speeds and headings per UAV: (N, C)
        if self.speed_action:
            speed = np.clip(sp[:, None] + self.cand_v[None] * p.max_speed_change_m_s, p.min_speed_m_s, p.max_speed_m_s)
        else:
            speed = np.repeat(sp[:, None], c, axis=1)
        # sampled points every half step: (N, C, 2h, 2)
        pts = np.zeros((n, c, 2 * h, 2))
        cur = np.repeat(pos[:, None, :], c, axis=1)
        head = np.repeat(hd[:, None], c, axis=1)
        for k in range(h):
            if k < s.turn_steps:
                head = head + self.cand_a[None] * self.max_turn
            else:
                head = head + np.where(self.cand_hold, self.cand_a, 0.0)[None] * self.max_turn
            step = (speed * dt)[..., None] * np.stack([np.cos(head), np.sin(head)], axis=-1)
            pts[:, :, 2 * k] = cur + 0.5 * step
            cur = cur + step
            pts[:, :, 2 * k + 1] = cur
        # the goal: geodesic distance at the end, or a bonus for reaching the disc
        ends = pts[:, :, -1].transpose(1, 0, 2)  # (C, N, 2)
        cost = m.potential_m(ends).T.copy()  # (N, C)
        cost = np.where(np.isfinite(cost), cost, 1e6)
        dg = np.linalg.norm(pts - m.goals_m[:, None, None, :], axis=-1)  # (N, C, 2h)
        reach = dg <= m.goal_radius_m[:, None, None]
        first = np.where(reach.any(axis=-1), np.argmax(reach, axis=-1), -1)
        cost = np.where(first >= 0, -s.goal_bonus_m + 0.5 * first, cost)
        # points after the goal is reached do not count (the UAV has left the world)
        valid = np.ones((n, c, 2 * h), dtype=bool)
        if reach.any():
            idx = np.arange(2 * h)[None, None]
            valid = ~((first[..., None] >= 0) & (idx > first[..., None]))
        # obstacles
        clear = m.clearance_m(pts)  # (N, C, 2h)
        hit = (clear < p.safe_dist_obstacle_m + s.obstacle_margin_m) & valid
        cost = cost + s.obstacle_cost * hit.any(axis=-1)
        cost = cost + s.obstacle_weight * (np.maximum(s.obstacle_clear_m - clear, 0.0) * valid).sum(axis=-1)
        # other UAVs flying on at their velocity: (N_j, 2h, 2)
        others = live.copy()
        if others.sum() > 1:
            vel = (sp * dt)[:, None] * np.stack([np.cos(hd), np.sin(hd)], axis=-1)
            t = (np.arange(2 * h) + 1) * 0.5
            traj = pos[:, None, :] + t[None, :, None] * vel[:, None, :]  # (N, 2h, 2)
            d = np.linalg.norm(pts[:, :, None, :, :] - traj[None, None, :, :, :], axis=-1)  # (N, C, N_j, 2h)
            pair = others[None, :] & ~np.eye(n, dtype=bool)
            d = np.where(pair[:, None, :, None] & valid[:, :, None, :], d, np.inf)
            close = d < p.safe_dist_uav_m + s.uav_margin_m
            cost = cost + (s.crash_cost / t[None, None, None, :] * close).max(axis=(2, 3))
            short = np.maximum(s.uav_clear_m - np.where(np.isfinite(d), d, s.uav_clear_m), 0.0)
            cost = cost + s.uav_weight * (short**2).sum(axis=(2, 3))
        cost = cost + s.turn_weight * self.cand_a[None] ** 2
        best = np.argmin(cost, axis=1)  # first minimum: straight and fast win ties
        out = {}
        for a in names:
            i = env.possible_agents.index(a)
            act = [self.cand_a[best[i]], self.cand_v[best[i]]] if self.speed_action else [self.cand_a[best[i]]]
            out[a] = np.array(act, dtype=np.float32)
        return out
