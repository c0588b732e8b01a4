"""P2D: the paper's 2D environment (section 4.1.1), N point UAVs on an occupancy-grid map.

Frames and units. Positions are the scenario's 2D frame ``[north, east]`` in metres; headings are
radians clockwise from north (velocity = speed * [cos psi, sin psi]). One step is one decision,
``1 / timing.control_hz`` seconds; a UAV flies ``speed / timing.control_hz`` metres per step,
starting at ``fleet.airspeed_m_s``, and the time limit is ``timing.episode_limit_s *
timing.control_hz`` steps. Everything else (turn limit, speed limits, safe distances, observation,
reward) is :class:`P2DParams`, loaded from ``presets/p2d.toml``.

Action (per UAV), with ``speed_action`` (the preset's default): [a, v] in [-1, 1]^2 (continuous,
shape (2,)): the heading changes by a * max_turn_deg and the speed by v * max_speed_change_m_s,
then is clamped to [min_speed_m_s, max_speed_m_s]. Without it (``speed_action=False``, the
heading-only form): a alone (shape (1,)) at the constant fleet.airspeed_m_s. With
``discrete=True`` each component is one of ``n_choices`` evenly spaced values (index k means
-1 + 2k / (n_choices - 1)): Discrete(n) heading-only, MultiDiscrete([n, n]) with the speed action.
:func:`env_options_for` gives the options that fit a policy's spec (exported policies record it).

Worlds. ``worlds='scenario'`` (default) flies one scenario's map, starts and goals in every
episode; ``worlds='procedural'`` draws a new world (obstacles, swarm size, starts, goals:
:mod:`flightsim.envs.p2d_worlds`) at every reset of every copy, never one of the test maps. Then
N is the largest swarm size and the UAVs beyond a world's swarm never fly (``active`` False from
the start, zero observations, outcome 0).

Observation (per UAV, float32, length ``G*G + 4`` with G = ``obs_grid_size``, ``+ 3`` with ``obs_route``,
``+ 5 K`` with ``obs_neighbours = K``),
described in the world frame (``obs_body_frame=False``, the paper's). With ``obs_body_frame`` (the
preset's default) the same quantities are in the UAV's frame: the grid's row 0 lies farthest ahead
and column 0 farthest left; ``target_fwd``, ``target_right`` (goal minus position, divided by the
larger world extent), ``speed_fwd``, ``speed_right`` (= [speed / max speed, 0]), ``route_fwd``,
``route_right``; the field of view is then fixed in the grid.

- ``grid_rR_cC`` (G*G values, row-major, row 0 the northern-most): a G x G grid of cells of
  ``obs_cell_m``, north up and centred on the UAV; each value is the distance from the cell's
  centre to the nearest obstacle (obstacle cells, the world's edge, and the other UAVs still
  flying, which are moving obstacles) divided by ``obs_range_m`` and clipped to [0, 1]. Cells whose
  centre lies more than fov_deg/2 off the heading read 1. Static distances come from a table at
  1/8 of a map cell (error < 0.09 map cells); distances to UAVs are exact (with ``grid_uav_inflate``
  less safe_dist_uav_m - safe_dist_obstacle_m, floored at 0, and the names are ``igrid_rR_cC``).
- ``target_north``, ``target_east``: goal minus position, divided by the world's north and east
  extents (so in [-1, 1]).
- ``vel_north``, ``vel_east``: velocity divided by the maximum speed (max_speed_m_s with the speed
  action, so their norm is the normalised speed; the constant speed without it: (cos psi, sin psi)).
- with ``obs_route`` (the preset's default), ``route_north``, ``route_east``: unit vector from the
  UAV towards the centre of the cell ``route_lookahead_cells`` moves along the route from the UAV's
  cell (the goal itself once that is the goal's cell; zero if unreachable); the route descends a
  Dijkstra field in which cells beside obstacles cost :data:`ROUTE_WALL_COST`, so it keeps to the
  middle of passages. ``route_dist``: the shortest path's length (the progress potential) divided
  by north + east extent, clipped to [0, 1]. The planner's next waypoint; without it
  (``obs_route=False``) the observation is the paper's.
- with ``obs_neighbours = K > 0`` (the preset's default), K slots for the nearest other UAVs still
  flying within ``neighbour_range_m``, nearest first: ``nbr{i}_north``, ``nbr{i}_east`` (their
  position minus ours over the range), ``nbr{i}_vnorth``, ``nbr{i}_veast`` (their velocity minus
  ours over twice the maximum speed), ``nbr{i}_seen`` (1; an empty slot is all 0); in the UAV's
  frame ``nbr{i}_fwd``, ``_right``, ``_vfwd``, ``_vright``, ``_seen``.

Reward (per UAV, per step it flies): ``reward_step`` + ``reward_progress_per_m`` * (decrease of the
shortest-path distance to the goal, m) + ``reward_clearance`` * (change of the normalised clearance
to the nearest obstacle or UAV) + ``reward_uav_separation`` * (change of the normalised separation
from the nearest other UAV beyond the safe distance) - ``reward_turn`` * a^2 - ``reward_speed_change`` * v^2, plus
``reward_target`` on the step it reaches its goal and ``reward_collision`` on the step it crashes.
The progress and clearance terms are potential-based (differences of a function of the state), so
they shape without changing which policy is optimal.

Episode. A UAV's episode ends when it reaches its goal disc (terminated), crashes (terminated:
closer than ``safe_dist_obstacle_m`` to an obstacle cell or the world's edge at mid-step or
step end, or closer than ``safe_dist_uav_m`` to another UAV at any time in the step; both UAVs of a
pair crash), or at the time limit (truncated). Ended UAVs leave the world. The swarm's episode ends
when every UAV has ended.

Classes: :class:`P2DParallelEnv` (PettingZoo ParallelEnv, records trajectories for the metrics)
and :class:`P2DBatched` (B copies x N agents in numpy arrays, :mod:`flightsim.envs.api`); both
drive the same vectorised engine, so they give identical trajectories for the same seed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from flightsim.envs.api import BatchStep, SpaceSpec
from flightsim.envs.astar import distance_field
from flightsim.envs.grid_kernels import (
    clearance,
    distance_field_fast,
    distance_table_fast,
    geodesic_potential,
    local_grid,
    neighbours,
    route_next,
)
from flightsim.envs.p2d_maps import GridFrame, MapLayout, _dilate, paper_map_layout, reference_path, scenario_toml
from flightsim.envs.p2d_worlds import WorldParams, WorldStream, default_world_params
from flightsim.episode import EpisodeRecorder, Outcome, Trajectory
from flightsim.presets import build, read_toml
from flightsim.scenario import Scenario, goals, load_scenario, parse_scenario, start_poses

PRESET_PATH = Path(__file__).resolve().parent / "presets" / "p2d.toml"
"""The default parameter preset."""

F64 = NDArray[np.float64]

# outcome codes in the arrays (info["outcome"])
FLYING, DONE, CRASHED, TIMEOUT = 0, 1, 2, 3
HIT_NONE, HIT_OBSTACLE, HIT_UAV = 0, 1, 3
"""Codes of :attr:`hit` (``info["hit"]``): a crash into an obstacle (or the map's edge) or into another UAV
(obstacles first); flightsim.episode.hit_code's ('ground', 2, does not occur in 2D)."""
HIT_KINDS = {HIT_OBSTACLE: "obstacle", HIT_UAV: "uav"}
"""Each crash code's :data:`flightsim.episode.COLLISION_KINDS` name."""
OUTCOME_NAMES: tuple[Outcome, ...] = ("running", "done", "crashed", "timeout")
"""Metrics outcome of each code."""

_TABLE_PER_CELL = 8  # static-distance table samples per map cell and axis


# --- parameters ------------------------------------------------------------------------------


@dataclass(frozen=True)
class P2DParams:
    """P2D parameters; the values live in ``presets/p2d.toml`` (no defaults here, on purpose)."""

    max_turn_deg: float
    """Largest heading change per step, degrees: the action [-1, 1] maps to [-max, +max]."""
    speed_action: bool
    """True: the action is [heading change, speed change] (shape (2,)); False: heading change only
    (shape (1,)), flown at the scenario's fleet.airspeed_m_s."""
    min_speed_m_s: float
    """Speed action: the slowest a UAV flies, m/s (> 0: fixed-wing UAVs cannot hover)."""
    max_speed_m_s: float
    """Speed action: the fastest a UAV flies, m/s; velocities in the observation are divided by it."""
    speed_setpoint: bool
    """Speed action: the second action value commands a speed, [-1, 1] -> [min_speed_m_s, max_speed_m_s],
    which the UAV reaches at up to max_speed_change_m_s per step (True); or it is the speed change
    itself, v * max_speed_change_m_s (False: the speed integrates the actions)."""
    max_speed_change_m_s: float
    """Speed action: largest speed change per step, m/s: the action's second value [-1, 1] maps to
    [-max, +max] (the new speed is then clamped to [min_speed_m_s, max_speed_m_s])."""
    safe_dist_uav_m: float
    """Two UAVs closer than this at any time within a step both crash, metres."""
    safe_dist_obstacle_m: float
    """A UAV closer than this to an obstacle cell or the world's edge crashes, metres (< half a map cell)."""
    obs_grid_size: int
    """G: the local observation grid is G x G cells (odd)."""
    obs_cell_m: float
    """Edge length of one local-grid cell, metres."""
    obs_range_m: float
    """Distances in the grid are divided by this and clipped to [0, 1], metres."""
    fov_deg: float
    """Field of view centred on the heading, degrees (360: all cells seen); unseen cells read 1."""
    obs_body_frame: bool
    """Observe in the UAV's own frame (True): grid row 0 farthest ahead and column 0 farthest left,
    target and route as [forward, right], velocity as [speed, 0] over max speed (a policy learns
    "turn towards the route" as a sign, not as a cross product of two world-frame vectors); or in
    the world frame, north up, as the paper (False)."""
    obs_route: bool
    """Add the planner's route to the observation (``route_north``, ``route_east``: unit vector along
    a wall-averse grid route to the goal, ``route_dist``: the shortest path's length over north +
    east extent): what a ground station that knows the map uplinks as the next waypoint. False: the
    paper's local grid, target and velocity only (the form the map-1 policies shipped before issue 15 fly)."""
    grid_uav_inflate: bool
    """In the local grid, the other UAVs read nearer by safe_dist_uav_m - safe_dist_obstacle_m (floored
    at 0; grid names ``igrid_rR_cC``): a UAV at its crash distance then reads as a wall at the wall's
    crash distance. Without it (``grid_rR_cC``) a UAV 1.2 m away looks like a wall 1.2 m away, safe
    for a wall (0.3 m) and 0.2 m from a crash for a UAV (1 m)."""
    obs_neighbours: int
    """K: observe the K nearest other UAVs still flying within ``neighbour_range_m`` (nearest first),
    5 values each: relative position (theirs minus ours) over the range, relative velocity over twice
    the maximum speed (both in the UAV's frame with ``obs_body_frame``, else [north, east]) and 1 (0
    for an empty slot, whose other values are 0). The grid shows where the other UAVs are but not
    where they are going; two UAVs merging onto one route cannot tell who yields without it. 0: none
    (the form the policies before it fly)."""
    neighbour_range_m: float
    """Range of the neighbour observation, metres."""
    route_lookahead_cells: int
    """The route vector points at the centre of the cell this many route moves on from the UAV's cell
    (larger: smoother, cuts corners more)."""
    reward_collision: float
    """Reward on the step a UAV crashes (negative)."""
    reward_target: float
    """Reward on the step a UAV reaches its goal."""
    reward_step: float
    """Reward on every step a UAV flies (negative: a time penalty)."""
    reward_progress_per_m: float
    """Reward per metre by which the distance to the goal decreased in the step (potential-based)."""
    progress_geodesic: bool
    """Measure that distance along the shortest grid path around obstacles (True) or straight (False)."""
    reward_clearance: float
    """Reward per unit change of the normalised clearance min(d_nearest, cap) / cap (potential-based)."""
    reward_uav_separation: float
    """Reward per unit change of the normalised separation from the nearest other UAV flying,
    clip((d - safe_dist_uav_m) / separation_cap_m, 0, 1) (potential-based). The clearance term cannot
    shape this: its distance is capped at one map cell, where two UAVs (safe_dist_uav_m apart) have
    already crashed."""
    separation_cap_m: float
    """Separation normalisation: the margin beyond safe_dist_uav_m where the separation term saturates, metres."""
    clearance_cap_m: float
    """Clearance normalisation and cap, metres (at most one map cell)."""
    reward_turn: float
    """Penalty factor on (heading change / max turn)^2, subtracted every step."""
    reward_speed_change: float
    """Speed action: penalty factor on (speed change / max speed change)^2, subtracted every step."""
    start_jitter_m: float
    """Starts move by up to this each episode (uniform in a disc), metres."""
    heading_jitter_deg: float
    """Initial headings move by up to +- this each episode, degrees."""
    ray_count: int
    """Rays recorded per UAV and step for the OHP metric (not observed)."""
    ray_fov_deg: float
    """Angle the recorded rays span, centred on the heading, degrees."""
    ray_range_m: float
    """Range of the recorded rays, metres."""

    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> P2DParams:
        """Load a preset file (default :data:`PRESET_PATH`); every field required, unknown keys rejected."""
        p = Path(path) if path is not None else PRESET_PATH
        return cls.from_mapping(read_toml(p), source=str(p))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<params>") -> P2DParams:
        """Build from a flat mapping of field -> value (:func:`flightsim.presets.build`: every field
        required, names, types and :meth:`check` verified); PresetError (a ValueError) otherwise."""
        return build(cls, data, source, require_all=True)

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickle (a training checkpoint's environment): fields added since the checkpoint was written
        take the value under which the environment behaves as it did then (:data:`ADDED_FIELDS`)."""
        for name, value in {**ADDED_FIELDS, **state}.items():
            object.__setattr__(self, name, value)

    def replace(self, **overrides: Any) -> P2DParams:
        """A copy with some fields changed (checked like a preset)."""
        return P2DParams.from_mapping({**dataclasses.asdict(self), **overrides}, source="overrides")

    def check(self) -> None:
        """Raise ValueError on values outside their meaningful range."""
        if not 0.0 < self.max_turn_deg <= 180.0:
            raise ValueError(f"max_turn_deg must be in (0, 180], got {self.max_turn_deg}")
        if self.obs_neighbours < 0:
            raise ValueError(f"obs_neighbours must be >= 0, got {self.obs_neighbours}")
        if self.neighbour_range_m <= 0.0:
            raise ValueError(f"neighbour_range_m must be positive, got {self.neighbour_range_m}")
        if self.separation_cap_m <= 0.0:
            raise ValueError(f"separation_cap_m must be positive, got {self.separation_cap_m}")
        if self.route_lookahead_cells < 0:
            raise ValueError(f"route_lookahead_cells must be >= 0, got {self.route_lookahead_cells}")
        if self.obs_grid_size < 1 or self.obs_grid_size % 2 == 0:
            raise ValueError(f"obs_grid_size must be odd and positive, got {self.obs_grid_size}")
        for name in ("obs_cell_m", "obs_range_m", "clearance_cap_m", "ray_range_m"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0.0 < self.fov_deg <= 360.0:
            raise ValueError(f"fov_deg must be in (0, 360], got {self.fov_deg}")
        if self.ray_count < 1:
            raise ValueError(f"ray_count must be at least 1, got {self.ray_count}")
        if self.safe_dist_uav_m < 0.0 or self.safe_dist_obstacle_m < 0.0:
            raise ValueError("safe distances must be >= 0")
        if not 0.0 < self.min_speed_m_s <= self.max_speed_m_s:
            raise ValueError(
                f"need 0 < min_speed_m_s <= max_speed_m_s, got {self.min_speed_m_s} and {self.max_speed_m_s}"
            )
        if self.max_speed_change_m_s < 0.0:
            raise ValueError(f"max_speed_change_m_s must be >= 0, got {self.max_speed_change_m_s}")


ADDED_FIELDS: dict[str, Any] = {
    "obs_neighbours": 0,
    "neighbour_range_m": 6.0,
    "reward_uav_separation": 0.0,
    "separation_cap_m": 1.5,
    "grid_uav_inflate": False,
}
"""P2DParams fields added after training checkpoints were written, with the value that reproduces the
environment without them (a checkpoint resumes as it was trained)."""


@functools.lru_cache(maxsize=8)
def default_params() -> P2DParams:
    """The shipped preset."""
    return P2DParams.from_toml(PRESET_PATH)


def _resolve_params(params: P2DParams | str | Path | None, overrides: dict[str, Any]) -> P2DParams:
    if params is None:
        p = default_params()
    elif isinstance(params, P2DParams):
        p = params
    else:
        p = P2DParams.from_toml(params)
    return p.replace(**overrides) if overrides else p


@functools.lru_cache(maxsize=4)
def _default_scenario() -> Scenario:
    # paper map 1 with 6 UAVs, generated in memory (identical to scenarios/p2d/map01_n6.toml)
    return parse_scenario(tomllib.loads(scenario_toml(paper_map_layout(1), "map01_n6", 6)), "map01_n6 (generated)")


def _resolve_scenario(scenario: Scenario | str | Path | None) -> Scenario:
    if scenario is None:
        return _default_scenario()
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if scn.dim != 2:
        raise ValueError(f"scenario {scn.name!r} is {scn.dim}D; P2D needs a 2D map (world.dimension = 2)")
    return scn


# --- the map: static geometry ----------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _distance_table(occ_bytes: bytes, shape: tuple[int, int], reach_cells: int) -> NDArray[np.float32]:
    """Distance (in cells) from sample points to the nearest occupied cell, up to reach_cells + ~1.

    Samples are at ((u + 0.5) / S, (v + 0.5) / S) in cell coordinates, S = _TABLE_PER_CELL.
    Exact by separability: d^2 = min over columns c of dx(c)^2 + min over occupied rows r of dy(r)^2.
    """
    occ = np.frombuffer(occ_bytes, dtype=bool).reshape(shape)
    h, w = shape
    s = _TABLE_PER_CELL
    y = (np.arange(h * s) + 0.5) / s
    x = (np.arange(w * s) + 0.5) / s
    ry = np.floor(y).astype(np.int64)
    cx = np.floor(x).astype(np.int64)
    k = reach_cells + 1
    g = np.full((h * s, w), np.inf)
    for off in range(-k, k + 1):
        r = ry + off
        ok = (r >= 0) & (r < h)
        rc = np.clip(r, 0, h - 1)
        dy = np.maximum(np.abs(y - (rc + 0.5)) - 0.5, 0.0)
        g = np.minimum(g, np.where(occ[rc] & ok[:, None], (dy * dy)[:, None], np.inf))
    d2 = np.full((h * s, w * s), np.inf)
    for off in range(-k, k + 1):
        c = cx + off
        ok = (c >= 0) & (c < w)
        cc = np.clip(c, 0, w - 1)
        dx = np.maximum(np.abs(x - (cc + 0.5)) - 0.5, 0.0)
        d2 = np.minimum(d2, np.where(ok[None, :], g[:, cc] + (dx * dx)[None, :], np.inf))
    return np.minimum(np.sqrt(d2), float(k)).astype(np.float32)


@functools.lru_cache(maxsize=256)
def _geodesic(occ_bytes: bytes, shape: tuple[int, int], goal_cell: tuple[int, int]) -> F64:
    occ = np.frombuffer(occ_bytes, dtype=bool).reshape(shape)
    return distance_field(occ, goal_cell)


# --- array kernels shared by one map and the engine's per-copy stacks ---------------------------
#
# The lookups take a stack of worlds (K, ...) and ``sel``, the world index of each position
# (broadcast against pos.shape[:-1]); a single map passes its arrays as a stack of one and sel 0.


def _padded_rc(frame: GridFrame, pad: int, pos_m: F64) -> tuple[F64, F64]:
    """(..., 2) metres -> (row, col) float coordinates in padded cells."""
    rows = (frame.north_max_m - pos_m[..., 0]) / frame.cell_m + pad
    cols = (pos_m[..., 1] - frame.east_min_m) / frame.cell_m + pad
    return rows, cols


def _clearance_m(occ_pad: NDArray[np.bool_], sel: Any, frame: GridFrame, pad: int, pos_m: F64) -> F64:
    """(...) distance of points (..., 2) to the nearest obstacle cell or the world's edge, capped at one
    cell, metres (the 3 x 3 padded cells around each point: :func:`grid_kernels.clearance`)."""
    lead = pos_m.shape[:-1]
    world = np.broadcast_to(np.asarray(sel, dtype=np.int64), lead).reshape(-1)
    out = clearance(occ_pad, world, pos_m.reshape(-1, 2), frame.north_max_m, frame.east_min_m, frame.cell_m, pad)
    return out.reshape(lead)


def _static_distance_m(table: NDArray[np.float32], sel: Any, frame: GridFrame, pad: int, pos_m: F64) -> F64:
    rows, cols = _padded_rc(frame, pad, pos_m)
    s = _TABLE_PER_CELL
    h, w = table.shape[1:]
    u = np.clip(np.floor(rows * s).astype(np.int64), 0, h - 1)
    v = np.clip(np.floor(cols * s).astype(np.int64), 0, w - 1)
    return np.asarray(table[sel, u, v].astype(np.float64) * frame.cell_m)


def _occupied_at(occ_pad: NDArray[np.bool_], sel: Any, frame: GridFrame, pad: int, pos_m: F64) -> NDArray[np.bool_]:
    rows, cols = _padded_rc(frame, pad, pos_m)
    hp, wp = occ_pad.shape[1:]
    r = np.clip(np.floor(rows).astype(np.int64), 0, hp - 1)
    c = np.clip(np.floor(cols).astype(np.int64), 0, wp - 1)
    return np.asarray(occ_pad[sel, r, c])


def _potential_m(geo: F64, goals_m: F64, sel: Any, frame: GridFrame, geodesic: bool, pos_m: F64) -> F64:
    """(..., N, 2) -> (..., N): geo (K, N, H + 2, W + 2) padded fields, goals_m (K, N, 2); sel the
    world index of each leading position (an int or an array broadcastable to pos_m's leading shape).

    Geodesic: :func:`flightsim.envs.grid_kernels.geodesic_potential` (min over the 3 x 3 cells around
    the point of field + distance to the cell's centre); otherwise the straight-line distance.
    """
    if not geodesic:
        d = pos_m - goals_m[sel, np.arange(pos_m.shape[-2])]
        return np.asarray(np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2))
    lead = pos_m.shape[:-2]
    world = np.broadcast_to(np.asarray(sel, dtype=np.int64).reshape(np.shape(sel)[: len(lead)] or ()), lead)
    flat = pos_m.reshape(-1, *pos_m.shape[-2:])
    out = geodesic_potential(geo, world.reshape(-1), flat, frame.north_max_m, frame.east_min_m, frame.cell_m)
    return out.reshape(pos_m.shape[:-1])


ROUTE_WALL_COST = 3.0
"""Route field: entering a free cell next to an obstacle (8-neighbourhood) costs this many times a
free cell, so the route runs down the middle of passages rather than along walls."""


def _route_table(occupied: NDArray[np.bool_], goal_cells: NDArray[np.int64], steps: int) -> NDArray[np.int32]:
    """(N, (H + 2) * (W + 2)) flat padded index of the cell ``steps`` moves down each goal's route
    field from every cell (the goal cell, occupied and unreachable cells map to themselves).

    The route field is the grid's Dijkstra field with :data:`ROUTE_WALL_COST` on cells beside
    obstacles (:func:`flightsim.envs.grid_kernels.route_next` walks it).
    """
    # cells within one cell of an obstacle or the world's edge
    wall = _dilate(np.pad(occupied, 1, constant_values=True), 1)[1:-1, 1:-1]
    cost = np.where(wall, ROUTE_WALL_COST, 1.0)
    return np.stack([
        route_next(occupied, distance_field_fast(occupied, (int(gc[0]), int(gc[1])), cell_cost=cost), cost, steps)
        for gc in goal_cells
    ])  # fmt: skip


class P2DMap:
    """One world's static geometry for P2D: occupancy, starts, goals, distance tables, A* references.

    Built from a scenario (``P2DMap(scenario, params)``) or from a procedural world
    (:meth:`from_layout`). Grid coordinates used inside: (row, col) floats in cells of the *padded*
    grid, which adds ``pad`` occupied cells around the map so that the world's edge acts as an obstacle.
    """

    scenario: Scenario | None
    """The scenario (None for a procedural world)."""
    seed: int
    """The scenario's seed (start-jitter streams default to it); the generator seed of a procedural world."""

    def __init__(self, scn: Scenario, params: P2DParams, count: int | None = None) -> None:
        self.scenario = scn
        self.seed = scn.seed
        frame = GridFrame.of(scn)
        assert scn.world.grid is not None
        n_all = scn.fleet.count
        n = n_all if count is None else count
        if not 1 <= n <= n_all:
            raise ValueError(f"count must be in 1..{n_all} (the scenario's fleet.count), got {count}")
        poses = start_poses(scn)[:n]
        gls = goals(scn)[:n]
        w = scn.world
        self._setup(
            params,
            frame,
            scn.world.grid.occupancy(),
            starts_m=np.array([p.pos_ned_m[:2] for p in poses], dtype=float),
            headings_rad=np.radians([p.heading_deg for p in poses]),
            goals_m=np.array([g.pos_ned_m[:2] for g in gls], dtype=float),
            goal_radius_m=np.array([g.radius_m for g in gls], dtype=float),
            airspeed_m_s=scn.fleet.airspeed_m_s,
            control_hz=scn.timing.control_hz,
            episode_limit_s=scn.timing.episode_limit_s,
            span_m=np.array([w.north_m[1] - w.north_m[0], w.east_m[1] - w.east_m[0]]),
            where=f"scenario {scn.name!r}",
        )
        table = _distance_table(self.occ_pad.tobytes(), self.occ_pad.shape, self.reach_cells)
        fields = []
        for gc in self.frame.cell_of(self.goals_m):
            fields.append(_geodesic(self.occupied.tobytes(), self.occupied.shape, (int(gc[0]), int(gc[1]))))
        self._finish(table, fields)

    @classmethod
    def from_layout(cls, layout: MapLayout, params: P2DParams, world: WorldParams) -> P2DMap:
        """A procedural world (:func:`flightsim.envs.p2d_worlds.generate_world`) flown with ``world``'s timing."""
        m = cls.__new__(cls)
        m.scenario = None
        m.seed = layout.seed
        f = layout.frame
        m._setup(
            params,
            f,
            layout.occupied,
            starts_m=np.asarray(layout.starts_m, dtype=float),
            headings_rad=np.radians(layout.headings_deg),
            goals_m=np.asarray(layout.goals_m, dtype=float),
            goal_radius_m=np.full(len(layout.goals_m), world.goal_radius_m),
            airspeed_m_s=world.airspeed_m_s,
            control_hz=world.control_hz,
            episode_limit_s=world.episode_limit_s,
            span_m=np.array([f.n_rows * f.cell_m, f.n_cols * f.cell_m]),
            where=f"procedural world {layout.seed}",
        )
        table = distance_table_fast(m.occ_pad, _TABLE_PER_CELL, m.reach_cells)
        if layout.goal_fields is not None:
            fields = list(layout.goal_fields)
        else:
            fields = [distance_field_fast(m.occupied, (int(gc[0]), int(gc[1]))) for gc in f.cell_of(m.goals_m)]
        m._finish(table, fields)
        return m

    def _setup(
        self,
        params: P2DParams,
        frame: GridFrame,
        occupied: NDArray[np.bool_],
        *,
        starts_m: F64,
        headings_rad: F64,
        goals_m: F64,
        goal_radius_m: F64,
        airspeed_m_s: float,
        control_hz: float,
        episode_limit_s: float,
        span_m: F64,
        where: str,
    ) -> None:
        self.params = params
        self.frame = frame
        self.occupied: NDArray[np.bool_] = occupied
        self.n_agents = len(starts_m)
        self.starts_m: F64 = starts_m
        """(N, 2) start positions, metres."""
        self.headings_rad: F64 = headings_rad
        """(N,) initial headings, radians clockwise from north."""
        self.goals_m: F64 = goals_m
        """(N, 2) goal positions, metres."""
        self.goal_radius_m: F64 = goal_radius_m
        """(N,) goal acceptance radii, metres."""
        self.dt_s = 1.0 / control_hz
        """Seconds per step."""
        self.airspeed_m_s = float(airspeed_m_s)
        """Initial speed (the only one without the speed action), m/s."""
        self.speed_m = airspeed_m_s * self.dt_s
        """Distance flown per step at the initial speed, metres."""
        self.max_steps = max(1, round(episode_limit_s * control_hz))
        """Time limit, steps."""
        self.span_m = span_m
        """(2,) north and east extents of the world, metres."""
        cell = frame.cell_m
        if params.clearance_cap_m > cell + 1e-9:
            raise ValueError(f"clearance_cap_m ({params.clearance_cap_m}) must be at most a map cell ({cell} m)")
        if params.safe_dist_obstacle_m > 0.5 * cell:
            raise ValueError(f"safe_dist_obstacle_m must be at most half a map cell ({0.5 * cell} m)")
        if params.speed_action and not params.min_speed_m_s <= airspeed_m_s <= params.max_speed_m_s:
            raise ValueError(
                f"{where}: fleet.airspeed_m_s {airspeed_m_s} (the initial speed) is outside the speed action's "
                f"[min_speed_m_s, max_speed_m_s] = [{params.min_speed_m_s}, {params.max_speed_m_s}]"
            )
        fastest = (params.max_speed_m_s if params.speed_action else airspeed_m_s) * self.dt_s
        if fastest >= 4.0 * params.safe_dist_obstacle_m:
            # obstacles are tested at mid-step and step end: every point of the step lies within a
            # quarter step of a tested point, so a step of less than 4 safe distances cannot skip a cell
            raise ValueError(
                f"{where}: a step of {fastest:g} m (speed / control_hz) could pass through an obstacle unseen; "
                f"it must be under 4 * safe_dist_obstacle_m = {4.0 * params.safe_dist_obstacle_m:g} m"
            )
        half_grid_m = (params.obs_grid_size // 2) * params.obs_cell_m
        self.reach_cells = math.ceil(params.obs_range_m / cell)
        self.pad = math.ceil(half_grid_m / cell) + self.reach_cells + 2
        self.occ_pad = np.pad(self.occupied, self.pad, constant_values=True)

    def _finish(self, table: NDArray[np.float32], fields_cells: list[F64]) -> None:
        self._table = table
        # geodesic distance fields, one per UAV, padded by one inf cell for the 3x3 lookups
        geo = []
        for g, f in zip(self.goals_m, fields_cells, strict=True):
            gc = self.frame.cell_of(g)
            # metres from a cell centre to the goal: path to the goal cell's centre, then on to the goal
            off = float(np.hypot(*(self.frame.center_m(gc) - g)))
            geo.append(np.pad(f * self.frame.cell_m + off, 1, constant_values=np.inf))
        self._geo = np.stack(geo)  # (N, H + 2, W + 2)
        # route look-ahead: flat padded index of the cell route_lookahead_cells moves down the route from each cell
        self._route_next = (
            _route_table(self.occupied, self.frame.cell_of(self.goals_m), self.params.route_lookahead_cells)
            if self.params.obs_route
            else None
        )
        self._ref: dict[int, tuple[F64, float]] = {}

    # lookups (one world) -----------------------------------------------------------------------

    def clearance_m(self, pos_m: F64) -> F64:
        """(..., 2) -> (...) exact distance to the nearest obstacle cell or world edge, capped at one cell, metres."""
        return _clearance_m(self.occ_pad[None], 0, self.frame, self.pad, pos_m)

    def static_distance_m(self, pos_m: F64) -> F64:
        """(..., 2) -> (...) distance to the nearest obstacle cell or world edge from the table, metres.

        Accurate to 1/8 of a cell times sqrt(2)/2; valid up to ``reach_cells`` cells (larger values clipped).
        """
        return _static_distance_m(self._table[None], 0, self.frame, self.pad, pos_m)

    def occupied_at(self, pos_m: F64) -> NDArray[np.bool_]:
        """(..., 2) -> (...) True where the point lies in an obstacle cell or outside the world."""
        return _occupied_at(self.occ_pad[None], 0, self.frame, self.pad, pos_m)

    def potential_m(self, pos_m: F64) -> F64:
        """(B, N, 2) -> (B, N) distance to each UAV's goal, metres: shortest grid path or straight line.

        Geodesic: min over the free cells c around the position of field[c] + |pos - centre(c)|,
        a continuous interpolation of the grid's Dijkstra field (inf when no free cell is near).
        """
        return _potential_m(self._geo[None], self.goals_m[None], 0, self.frame, self.params.progress_geodesic, pos_m)

    def goal_field_cells(self, i: int) -> F64:
        """(H, W) UAV i's geodesic distance field to its goal's cell, in cells (inf where unreachable)."""
        return np.asarray((self._geo[i, 1:-1, 1:-1] - float(np.hypot(*(self.frame.center_m(
            self.frame.cell_of(self.goals_m[i])) - self.goals_m[i])))) / self.frame.cell_m)  # fmt: skip

    def reference_path(self, i: int) -> tuple[F64, float]:
        """UAV i's A* reference from its start to its goal: (K, 2) [north, east] metres and length, m."""
        if i not in self._ref:
            self._ref[i] = reference_path(self.occupied, self.frame, self.starts_m[i], self.goals_m[i])
        pts, length = self._ref[i]
        return pts.copy(), length


# --- the vectorised engine -------------------------------------------------------------------


def _wrap(angle_rad: F64) -> F64:
    """Angles to [-pi, pi)."""
    return np.asarray((angle_rad + math.pi) % (2.0 * math.pi) - math.pi)


class _Engine:
    """B copies x N UAVs as arrays; no Python loop over agents (resets loop over copies only).

    Every copy has its own world in stacked arrays (the same map in all of them for a scenario;
    a new procedural world at each reset of a copy with ``streams``). UAVs beyond a world's swarm
    size are never active (``present`` False): they fly, observe and collide with nothing.
    """

    def __init__(self, maps: list[P2DMap], streams: list[WorldStream] | None = None,
                 world: WorldParams | None = None) -> None:  # fmt: skip
        m = maps[0]
        p = m.params
        self.map = m
        self.p = p
        self.streams = streams
        self.world = world
        b = len(maps)
        n = max(x.n_agents for x in maps) if streams is None else max(world.swarm_sizes)  # type: ignore[union-attr]
        self.B, self.N = b, n
        g = p.obs_grid_size
        half = g // 2
        rr, cc = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
        # local grid cell centres relative to the UAV, [north, east] metres, row 0 northern-most
        self.offsets_m = np.stack([(half - rr) * p.obs_cell_m, (cc - half) * p.obs_cell_m], axis=-1).reshape(-1, 2)
        self.offset_bearing = np.arctan2(self.offsets_m[:, 1], self.offsets_m[:, 0])
        self.offset_is_centre = np.all(self.offsets_m == 0.0, axis=1)
        self.obs_dim = g * g + 4 + (3 if p.obs_route else 0) + NEIGHBOUR_WIDTH * p.obs_neighbours
        self.pair_reach_m = p.obs_range_m + half * p.obs_cell_m * math.sqrt(2.0) + 1e-9
        self.max_turn_rad = math.radians(p.max_turn_deg)
        self.speed_action = p.speed_action
        # velocities in the observation are divided by the fastest speed: the speed action's maximum,
        # or the fixed speed without it (so they read (cos psi, sin psi))
        self.not_self = ~np.eye(n, dtype=bool)
        self.frame, self.pad = m.frame, m.pad
        self.max_steps = m.max_steps
        self.dt_s = m.dt_s
        self.span_m = m.span_m
        # per-copy worlds
        self.maps: list[P2DMap] = list(maps)
        self.occ_pad = np.zeros((b, *m.occ_pad.shape), dtype=bool)
        self.table = np.zeros((b, *m._table.shape), dtype=np.float32)
        self.geo = np.zeros((b, n, *m._geo.shape[1:]))
        hp, wp = m._geo.shape[1:]
        self.route_next = np.zeros((b, n, hp * wp), dtype=np.int32) if p.obs_route else None
        self.goal_flat = np.zeros((b, n), dtype=np.int64)
        self.goals_m = np.zeros((b, n, 2))
        self.goal_radius_m = np.zeros((b, n))
        self.starts_m = np.zeros((b, n, 2))
        self.headings0 = np.zeros((b, n))
        self.airspeed = np.zeros(b)
        self.present = np.zeros((b, n), dtype=bool)
        for k, mk in enumerate(maps):
            self._load(k, mk)
        self.pos = np.zeros((b, n, 2))
        self.heading = np.zeros((b, n))
        self.speed = np.zeros((b, n))
        self.active = np.zeros((b, n), dtype=bool)
        self.steps = np.zeros(b, dtype=np.int64)
        self.phi = np.zeros((b, n))
        self.clear = np.zeros((b, n))
        self.sep = np.zeros((b, n))
        self.obs = np.zeros((b, n, self.obs_dim), dtype=np.float32)
        self.ep_return = np.zeros((b, n))
        self.ep_len = np.zeros((b, n), dtype=np.int64)
        self.outcome = np.zeros((b, n), dtype=np.int8)
        self.hit = np.zeros((b, n), dtype=np.int8)
        """(B, N) what each crashed UAV hit: HIT_NONE, HIT_OBSTACLE (an obstacle cell or the map's edge) or HIT_UAV."""
        self.rngs = [np.random.default_rng([m.seed if streams is None else 0, i]) for i in range(b)]

    def _load(self, b: int, m: P2DMap) -> None:
        """Put world m into copy b's slots (UAVs beyond its swarm: absent, parked on UAV 0's start)."""
        if m.occ_pad.shape != self.occ_pad.shape[1:] or m.frame != self.frame:
            raise ValueError("every copy's world must have the same grid and frame")
        k = m.n_agents
        self.maps[b] = m
        self.occ_pad[b] = m.occ_pad
        self.table[b] = m._table
        self.geo[b, :k] = m._geo
        self.geo[b, k:] = m._geo[0]
        if self.route_next is not None:
            assert m._route_next is not None
            self.route_next[b, :k] = m._route_next
            self.route_next[b, k:] = m._route_next[0]
        gc = m.frame.cell_of(m.goals_m)
        gf = (gc[:, 0] + 1) * (m._geo.shape[2]) + gc[:, 1] + 1
        self.goal_flat[b, :k], self.goal_flat[b, k:] = gf, gf[0]
        self.goals_m[b, :k], self.goals_m[b, k:] = m.goals_m, m.goals_m[0]
        self.goal_radius_m[b, :k], self.goal_radius_m[b, k:] = m.goal_radius_m, m.goal_radius_m[0]
        self.starts_m[b, :k], self.starts_m[b, k:] = m.starts_m, m.starts_m[0]
        self.headings0[b, :k], self.headings0[b, k:] = m.headings_rad, m.headings_rad[0]
        self.airspeed[b] = m.airspeed_m_s
        self.present[b] = np.arange(self.N) < k

    def seed(self, seed: int) -> None:
        """Copy b draws its start jitter from default_rng([seed, b]) (and its worlds from its stream)."""
        self.rngs = [np.random.default_rng([int(seed), i]) for i in range(self.B)]
        if self.streams is not None:
            for i, s in enumerate(self.streams):
                s.reseed(int(seed), i)

    # world lookups for copies -------------------------------------------------------------------

    def _sel(self, idx: NDArray[np.int64] | slice, ndim: int) -> NDArray[np.int64]:
        """World index of copies idx, shaped (b, 1, ...) for lookups with ndim dimensions."""
        return np.arange(self.B)[idx].reshape((-1,) + (1,) * (ndim - 1))

    def clearance_m(self, pos: F64, idx: NDArray[np.int64] | slice = slice(None)) -> F64:
        return _clearance_m(self.occ_pad, self._sel(idx, pos.ndim - 1), self.frame, self.pad, pos)

    def potential_m(self, pos: F64, idx: NDArray[np.int64] | slice = slice(None)) -> F64:
        return _potential_m(self.geo, self.goals_m, self._sel(idx, 2), self.frame, self.p.progress_geodesic, pos)

    # observation -------------------------------------------------------------------------------

    def _uav_nearest_m(self, pos: F64, others: NDArray[np.bool_]) -> F64:
        """(B, N) distance from each UAV to the nearest other UAV in ``others`` (B, N) (inf if none)."""
        if self.N == 1:
            return np.full(pos.shape[:2], np.inf)
        rel = pos[:, :, None, :] - pos[:, None, :, :]
        d = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
        valid = others[:, None, :] & self.not_self[None]
        return np.asarray(np.where(valid, d, np.inf).min(axis=2))

    def observe(self, idx: NDArray[np.int64] | slice = slice(None)) -> NDArray[np.float32]:
        """Observations (b, N, obs_dim) of copies idx from the current state (zeros for absent UAVs)."""
        p = self.p
        pos = self.pos[idx]
        heading = self.heading[idx]
        active = self.active[idx]
        cos_h, sin_h = np.cos(heading), np.sin(heading)
        if p.obs_body_frame:
            # grid offsets are [forward, right]: world = fwd * (cos, sin) + right * (-sin, cos)
            f, r = self.offsets_m[:, 0], self.offsets_m[:, 1]
            off = np.stack([f * cos_h[..., None] - r * sin_h[..., None], f * sin_h[..., None] + r * cos_h[..., None]],
                           axis=-1)  # (b, N, G*G, 2)  # fmt: skip
        else:
            off = np.broadcast_to(self.offsets_m, (*pos.shape[:2], *self.offsets_m.shape))
        # static obstacles from the table, then the other UAVs still flying (moving obstacles); UAVs
        # farther than pair_reach_m cannot bring any cell below obs_range (they would read 1 anyway)
        fr = self.frame
        inflate = p.safe_dist_uav_m - p.safe_dist_obstacle_m if p.grid_uav_inflate else 0.0
        dist = local_grid(self.table, np.arange(self.B)[idx], pos, off, active, fr.north_max_m, fr.east_min_m,
                          fr.cell_m, self.pad, _TABLE_PER_CELL, self.pair_reach_m + inflate, inflate)  # fmt: skip
        grid = np.clip(dist / p.obs_range_m, 0.0, 1.0)
        if p.fov_deg < 360.0:
            bearing = self.offset_bearing[None, None]
            if not p.obs_body_frame:
                bearing = bearing - heading[..., None]
            seen = (np.abs(_wrap(bearing)) <= math.radians(0.5 * p.fov_deg)) | self.offset_is_centre
            grid = np.where(seen, grid, 1.0)
        speed = self.speed[idx] / p.max_speed_m_s if self.speed_action else np.ones(pos.shape[:2])
        to_goal = self.goals_m[idx] - pos
        if p.obs_body_frame:
            target = np.clip(self._to_body(to_goal, cos_h, sin_h) / float(np.max(self.span_m)), -1.0, 1.0)
            vel = np.stack([speed, np.zeros_like(speed)], axis=-1)
        else:
            target = np.clip(to_goal / self.span_m, -1.0, 1.0)
            vel = np.stack([cos_h, sin_h], axis=-1) * speed[..., None]
        parts = [grid, target, vel]
        if self.route_next is not None:
            route = self._route_obs(pos, idx)
            if p.obs_body_frame:
                route[..., :2] = self._to_body(route[..., :2], cos_h, sin_h)
            parts.append(route)
        if p.obs_neighbours:
            parts.append(self._neighbour_obs(pos, active, idx, cos_h, sin_h))
        out = np.concatenate(parts, axis=-1).astype(np.float32)
        if self.streams is not None:
            out[~self.present[idx]] = 0.0
        return out

    @staticmethod
    def _to_body(v_ne: F64, cos_h: F64, sin_h: F64) -> F64:
        """(..., 2) [north, east] -> [forward, right] for headings with these cos / sin (...)."""
        n, e = v_ne[..., 0], v_ne[..., 1]
        return np.stack([n * cos_h + e * sin_h, -n * sin_h + e * cos_h], axis=-1)

    def _neighbour_obs(self, pos: F64, active: NDArray[np.bool_], idx: NDArray[np.int64] | slice,
                       cos_h: F64, sin_h: F64) -> F64:  # fmt: skip
        """(b, N, 5 K) the K nearest other flying UAVs within neighbour_range_m, nearest first: relative
        position / range, relative velocity / (2 max speed) (the UAV's frame with obs_body_frame), 1;
        empty slots all 0 (:func:`grid_kernels.neighbours`)."""
        p = self.p
        b, n = pos.shape[:2]
        speed = self.speed[idx] if self.speed_action else self.airspeed[idx][:, None] * np.ones(n)
        out = neighbours(pos, cos_h, sin_h, speed, active, p.obs_neighbours, p.neighbour_range_m,
                         2.0 * p.max_speed_m_s, p.obs_body_frame)  # fmt: skip
        return out.reshape(b, n, p.obs_neighbours * NEIGHBOUR_WIDTH)

    def _route_obs(self, pos: F64, idx: NDArray[np.int64] | slice) -> F64:
        """(b, N, 3) route_north, route_east (unit vector towards the look-ahead cell of the route from
        the UAV's cell; the goal itself once that is the goal's cell; zero where unreachable) and route_dist."""
        sel = self._sel(idx, 2)
        # the state's potential is this distance already (step and reset set it for self.pos first)
        if self.p.progress_geodesic:
            dist = self.phi[idx]
        else:
            dist = _potential_m(self.geo, self.goals_m, sel, self.frame, True, pos)
        f = self.frame
        wp = self.geo.shape[3]
        hp = self.geo.shape[2]
        rows = np.clip(np.floor((f.north_max_m - pos[..., 0]) / f.cell_m).astype(np.int64), -1, hp - 2)
        cols = np.clip(np.floor((pos[..., 1] - f.east_min_m) / f.cell_m).astype(np.int64), -1, wp - 2)
        agent = np.arange(self.N)[None, :]
        assert self.route_next is not None
        tgt = self.route_next[sel, agent, (rows + 1) * wp + cols + 1]
        aim = np.stack([f.north_max_m - (tgt // wp - 1 + 0.5) * f.cell_m,
                        f.east_min_m + (tgt % wp - 1 + 0.5) * f.cell_m], axis=-1)  # fmt: skip
        aim = np.where((tgt == self.goal_flat[idx])[..., None], self.goals_m[idx], aim)
        d = aim - pos
        norm = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
        ok = np.isfinite(dist) & (norm > 1e-6)
        unit = np.where(ok[..., None], d / np.where(ok, norm, 1.0)[..., None], 0.0)
        scale = float(self.span_m[0] + self.span_m[1])
        rd = np.where(np.isfinite(dist), np.minimum(dist / scale, 1.0), 1.0)
        return np.concatenate([unit, rd[..., None]], axis=-1)

    # reset and step ----------------------------------------------------------------------------

    def reset_copies(self, idx: NDArray[np.int64]) -> None:
        """Start a new episode in copies idx: a new world first (procedural), start jitter from the copy's generator."""
        if len(idx) == 0:
            return
        p = self.p
        n = self.N
        for b in idx:
            if self.streams is not None:
                assert self.world is not None
                self._load(int(b), P2DMap.from_layout(self.streams[b].next_world(), p, self.world))
            u = self.rngs[b].random((n, 3))
            r = p.start_jitter_m * np.sqrt(u[:, 0])
            a = 2.0 * math.pi * u[:, 1]
            self.pos[b] = self.starts_m[b] + np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
            self.heading[b] = _wrap(self.headings0[b] + math.radians(p.heading_jitter_deg) * (2.0 * u[:, 2] - 1.0))
        self.speed[idx] = self.airspeed[idx, None]
        self.active[idx] = self.present[idx]
        self.steps[idx] = 0
        self.ep_return[idx] = 0.0
        self.ep_len[idx] = 0
        self.outcome[idx] = FLYING
        self.hit[idx] = HIT_NONE
        pos = self.pos[idx]
        self.phi[idx] = self.potential_m(pos, idx)
        d_uav = self._uav_nearest_m(pos, self.active[idx])
        d_near = np.minimum(self.clearance_m(pos, idx), d_uav)
        self.clear[idx] = np.minimum(d_near, p.clearance_cap_m) / p.clearance_cap_m
        self.sep[idx] = self._separation_norm(d_uav)
        self.obs[idx] = self.observe(idx)

    def _separation_norm(self, d_uav_m: F64) -> F64:
        """(B, N) separation potential from the distance to the nearest other UAV (inf: none -> 1)."""
        p = self.p
        return np.asarray(np.clip((d_uav_m - p.safe_dist_uav_m) / p.separation_cap_m, 0.0, 1.0))

    def step(
        self, a: F64, dv: F64 | None = None
    ) -> tuple[F64, NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
        """Advance every copy by one step with heading-change actions a (B, N) in [-1, 1] and, with the
        speed action, speed-change actions dv (B, N) in [-1, 1].

        Returns rewards (B, N), terminated (B, N), truncated (B, N) (True on the step the UAV's
        episode ends) and acted (B, N) (the UAVs that were flying at the start of the step).
        """
        p = self.p
        acted = self.active.copy()
        a = np.where(acted, np.clip(np.nan_to_num(a), -1.0, 1.0), 0.0)
        heading = np.where(acted, _wrap(self.heading + a * self.max_turn_rad), self.heading)
        if self.speed_action:
            s = np.where(acted, np.clip(np.nan_to_num(np.zeros_like(a) if dv is None else dv), -1.0, 1.0), 0.0)
            if p.speed_setpoint:
                cmd = p.min_speed_m_s + 0.5 * (s + 1.0) * (p.max_speed_m_s - p.min_speed_m_s)
                change = np.clip(cmd - self.speed, -p.max_speed_change_m_s, p.max_speed_change_m_s)
                speed = np.clip(self.speed + change, p.min_speed_m_s, p.max_speed_m_s)
            else:
                speed = np.clip(self.speed + s * p.max_speed_change_m_s, p.min_speed_m_s, p.max_speed_m_s)
            speed = np.where(acted, speed, self.speed)
            step_m = speed * self.dt_s
        else:
            s = np.zeros_like(a)
            speed = self.speed
            step_m = self.speed * self.dt_s
        vel = step_m[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        vel = np.where(acted[..., None], vel, 0.0)
        old = self.pos
        new = old + vel
        # crashes: obstacles at mid-step and step end; UAV pairs at their closest approach in the step
        clear_end = self.clearance_m(new)
        clear_min = np.minimum(clear_end, self.clearance_m(old + 0.5 * vel))
        crash = acted & (clear_min < p.safe_dist_obstacle_m)
        crash_obstacle = crash.copy()
        if self.N > 1:
            dp = old[:, :, None, :] - old[:, None, :, :]
            dvel = vel[:, :, None, :] - vel[:, None, :, :]
            vv = dvel[..., 0] ** 2 + dvel[..., 1] ** 2
            pv = dp[..., 0] * dvel[..., 0] + dp[..., 1] * dvel[..., 1]
            t = np.clip(np.where(vv > 0.0, -pv / np.where(vv > 0.0, vv, 1.0), 0.0), 0.0, 1.0)
            cn = dp[..., 0] + t * dvel[..., 0]
            ce = dp[..., 1] + t * dvel[..., 1]
            close = np.sqrt(cn * cn + ce * ce) < p.safe_dist_uav_m
            pair = acted[:, :, None] & acted[:, None, :] & self.not_self[None]
            crash |= (close & pair).any(axis=2)
        # goal: the step's segment passes within the goal radius
        seg_n, seg_e = vel[..., 0], vel[..., 1]
        gn = self.goals_m[..., 0] - old[..., 0]
        ge = self.goals_m[..., 1] - old[..., 1]
        ss = seg_n * seg_n + seg_e * seg_e
        ts = np.clip(np.where(ss > 0.0, (gn * seg_n + ge * seg_e) / np.where(ss > 0.0, ss, 1.0), 0.0), 0.0, 1.0)
        dn, de = gn - ts * seg_n, ge - ts * seg_e
        reached = acted & ~crash & (np.sqrt(dn * dn + de * de) <= self.goal_radius_m)
        self.steps += acted.any(axis=1)
        truncated = acted & ~crash & ~reached & (self.steps[:, None] >= self.max_steps)
        # shaping: potential differences
        phi_new = self.potential_m(new)
        ok = np.isfinite(phi_new) & np.isfinite(self.phi)
        progress = np.where(ok, self.phi - np.where(ok, phi_new, 0.0), 0.0)
        d_uav = self._uav_nearest_m(new, acted)
        d_near = np.minimum(clear_end, d_uav)
        clear_new = np.minimum(d_near, p.clearance_cap_m) / p.clearance_cap_m
        sep_new = self._separation_norm(d_uav)
        reward = (
            p.reward_step
            + p.reward_progress_per_m * progress
            + p.reward_clearance * (clear_new - self.clear)
            + p.reward_uav_separation * (sep_new - self.sep)
            - p.reward_turn * a * a
            + p.reward_target * reached
            + p.reward_collision * crash
        )
        if self.speed_action:
            if p.speed_setpoint:  # the speed change flown, as a fraction of the largest
                dvn = (speed - self.speed) / max(p.max_speed_change_m_s, 1e-12)
                reward = reward - p.reward_speed_change * dvn * dvn
            else:
                reward = reward - p.reward_speed_change * s * s
        reward = np.where(acted, reward, 0.0)
        terminated = crash | reached
        # state update (agents that had ended stay frozen)
        self.pos = np.where(acted[..., None], new, old)
        self.heading = heading
        self.speed = speed
        self.phi = np.where(acted, phi_new, self.phi)
        self.clear = np.where(acted, clear_new, self.clear)
        self.sep = np.where(acted, sep_new, self.sep)
        self.active = acted & ~terminated & ~truncated
        self.ep_return += reward
        self.ep_len += acted
        self.outcome = np.where(reached, DONE, np.where(crash, CRASHED, np.where(truncated, TIMEOUT, self.outcome)))
        self.outcome = self.outcome.astype(np.int8)
        self.hit = np.where(crash, np.where(crash_obstacle, HIT_OBSTACLE, HIT_UAV), self.hit).astype(np.int8)
        self.obs = np.where(acted[..., None], self.observe(), self.obs)
        return reward, terminated, truncated, acted

    # rays for the recorded trajectories --------------------------------------------------------

    def rays_m(self, b: int) -> F64:
        """(N, R) ray distances of copy b: obstacle cells, the world's edge and other flying UAVs
        (discs of radius safe_dist_uav_m / 2), sampled every 0.05 m up to ray_range_m."""
        p = self.p
        pos, heading, active = self.pos[b], self.heading[b], self.active[b]
        half = math.radians(0.5 * p.ray_fov_deg)
        ang = heading[:, None] + (np.linspace(-half, half, p.ray_count) if p.ray_count > 1 else np.zeros(1))
        s = np.arange(1, int(math.ceil(p.ray_range_m / 0.05)) + 1) * 0.05
        s = np.minimum(s, p.ray_range_m)
        pts = pos[:, None, None, :] + s[None, None, :, None] * np.stack([np.cos(ang), np.sin(ang)], -1)[:, :, None]
        hit = _occupied_at(self.occ_pad, b, self.frame, self.pad, pts)  # (N, R, S)
        if self.N > 1:
            d = pts[:, None] - pos[None, :, None, None, :]  # (i, j, R, S, 2)
            near = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2) < 0.5 * p.safe_dist_uav_m
            valid = active[None, :] & self.not_self
            hit |= (near & valid[:, :, None, None]).any(axis=1)
        first = np.where(hit.any(axis=-1), s[np.argmax(hit, axis=-1)], p.ray_range_m)
        return np.asarray(first)


def _spaces(engine: _Engine, discrete: bool, n_choices: int) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Space]:
    g2 = engine.p.obs_grid_size**2
    route_low = [-1.0, -1.0, 0.0] if engine.p.obs_route else []
    nbr_low = [-1.0, -1.0, -1.0, -1.0, 0.0] * engine.p.obs_neighbours
    low = np.concatenate([np.zeros(g2), -np.ones(4), route_low, nbr_low]).astype(np.float32)
    obs_space = gymnasium.spaces.Box(low=low, high=np.ones(engine.obs_dim, dtype=np.float32), dtype=np.float32)
    k = 2 if engine.speed_action else 1
    act_space: gymnasium.spaces.Space
    if discrete:
        act_space = gymnasium.spaces.MultiDiscrete([n_choices] * k) if k > 1 else gymnasium.spaces.Discrete(n_choices)
    else:
        act_space = gymnasium.spaces.Box(low=-1.0, high=1.0, shape=(k,), dtype=np.float32)
    return obs_space, act_space


ROUTE_NAMES: tuple[str, ...] = ("route_north", "route_east", "route_dist")
"""Names of the route components of the observation (``obs_route``, world frame)."""
BODY_NAMES: tuple[str, ...] = ("target_fwd", "target_right", "speed_fwd", "speed_right")
"""Names of the target and velocity components in the UAV's frame (``obs_body_frame``)."""
BODY_ROUTE_NAMES: tuple[str, ...] = ("route_fwd", "route_right", "route_dist")
"""Names of the route components in the UAV's frame."""

NEIGHBOUR_WIDTH = 5
"""Values per observed neighbour (``obs_neighbours``)."""


def neighbour_names(k: int, body: bool) -> tuple[str, ...]:
    """Observation names of K neighbour slots: ``nbr{i}_fwd, _right, _vfwd, _vright, _seen`` in the
    UAV's frame, ``nbr{i}_north, _east, _vnorth, _veast, _seen`` in the world frame."""
    comps = ("fwd", "right", "vfwd", "vright", "seen") if body else ("north", "east", "vnorth", "veast", "seen")
    return tuple(f"nbr{i}_{c}" for i in range(k) for c in comps)


ACT_NAMES: tuple[str, ...] = ("heading_change", "speed_change")
"""Names of the action components (the speed action has both, the heading-only form the first)."""


def _spec(engine: _Engine, discrete: bool, n_choices: int) -> SpaceSpec:
    g = engine.p.obs_grid_size
    body = engine.p.obs_body_frame
    cell = "igrid" if engine.p.grid_uav_inflate else "grid"
    names = tuple(f"{cell}_r{r}_c{c}" for r in range(g) for c in range(g))
    names += BODY_NAMES if body else ("target_north", "target_east", "vel_north", "vel_east")
    if engine.p.obs_route:
        names += BODY_ROUTE_NAMES if body else ROUTE_NAMES
    names += neighbour_names(engine.p.obs_neighbours, body)
    k = 2 if engine.speed_action else 1
    return SpaceSpec(
        env="p2d",
        obs_dim=engine.obs_dim,
        act_dim=k,
        discrete=discrete,
        n_choices=n_choices if discrete else 0,
        obs_names=names,
        act_names=ACT_NAMES[:k],
    )


def env_options_for(spec: Mapping[str, Any] | SpaceSpec) -> dict[str, Any]:
    """The P2D options that give a policy's spec (a SpaceSpec or its dict, e.g. a sidecar's "spec").

    ``{"discrete", "n_choices" (discrete only), "speed_action", "obs_route", "obs_body_frame",
    "obs_neighbours", "grid_uav_inflate"}``: a policy whose actions are [heading change, speed change] flies the speed
    action, one with a heading change only the heading-only form (the map-1 policies shipped before
    issue 15); one whose observation names include ``route_north`` / ``route_fwd`` observes the
    route, ``target_fwd`` the UAV's frame, ``nbr{i}_seen`` for i < K its K nearest neighbours, and
    ``igrid_r0_c0`` the grid with inflated UAVs.
    """
    d = dict(spec) if isinstance(spec, Mapping) else dataclasses.asdict(spec)
    names = tuple(d.get("act_names") or ())
    act_dim = int(d.get("act_dim") or len(names) or 1)
    if act_dim not in (1, 2) or (names and names != ACT_NAMES[:act_dim]):
        raise ValueError(f"not a P2D action spec: act_dim {act_dim}, act_names {list(names)} "
                         f"(expected {list(ACT_NAMES[:1])} or {list(ACT_NAMES)})")  # fmt: skip
    out: dict[str, Any] = {"discrete": bool(d.get("discrete", False)), "speed_action": act_dim == 2}
    obs_names = tuple(d.get("obs_names") or ())
    out["obs_route"] = bool({ROUTE_NAMES[0], BODY_ROUTE_NAMES[0]} & set(obs_names))
    out["obs_body_frame"] = BODY_NAMES[0] in obs_names
    out["obs_neighbours"] = sum(1 for x in obs_names if x.startswith("nbr") and x.endswith("_seen"))
    out["grid_uav_inflate"] = bool(obs_names) and obs_names[0].startswith("igrid_")
    if out["discrete"]:
        out["n_choices"] = int(d.get("n_choices") or 5)
    return out


def _check_choices(discrete: bool, n_choices: int) -> None:
    if discrete and n_choices < 2:
        raise ValueError(f"n_choices must be at least 2, got {n_choices}")


def discrete_to_turn(choice: NDArray[Any], n_choices: int) -> F64:
    """Discrete choice indices -> actions in [-1, 1] (k -> -1 + 2k / (n - 1)); heading and speed alike."""
    k = np.clip(np.asarray(choice, dtype=np.int64), 0, n_choices - 1)
    return np.asarray(-1.0 + 2.0 * k / (n_choices - 1))


WORLDS = ("scenario", "procedural")
"""Where the worlds come from: one scenario file, or a new procedural world every episode."""


def _build_engine(
    scenario: Scenario | str | Path | None,
    num_envs: int,
    count: int | None,
    params: P2DParams | str | Path | None,
    max_steps: int | None,
    worlds: str,
    world_params: WorldParams | str | Path | None,
    overrides: dict[str, Any],
) -> _Engine:
    world_names = {f.name for f in dataclasses.fields(WorldParams)}
    world_over = {k: v for k, v in overrides.items() if k in world_names}
    p = _resolve_params(params, {k: v for k, v in overrides.items() if k not in world_names})
    if worlds == "scenario":
        if world_over or world_params is not None:
            raise ValueError(f"world parameters {sorted(world_over) or ['world_params']} need worlds='procedural'")
        m = P2DMap(_resolve_scenario(scenario), p, count)
        if max_steps is not None:
            m.max_steps = int(max_steps)
        return _Engine([m] * num_envs)
    if worlds != "procedural":
        raise ValueError(f"worlds must be one of {', '.join(WORLDS)}, got {worlds!r}")
    if scenario is not None:
        raise ValueError("worlds='procedural' draws its own worlds: pass no scenario")
    if count is not None:
        raise ValueError("worlds='procedural' draws the swarm size: set swarm_sizes instead of count")
    if isinstance(world_params, WorldParams):
        wp = world_params
    else:
        wp = default_world_params() if world_params is None else WorldParams.from_toml(world_params)
    if world_over:
        wp = wp.replace(**world_over)
    streams = [WorldStream(wp, 0, b) for b in range(num_envs)]
    maps = [P2DMap.from_layout(s.next_world(), p, wp) for s in streams]
    e = _Engine(maps, streams, wp)
    if max_steps is not None:
        e.max_steps = int(max_steps)
    return e


def _split_actions(engine: _Engine, a: NDArray[Any], discrete: bool, n_choices: int) -> tuple[F64, F64 | None]:
    """Env-shaped actions (B, N, act_dim) or (B, N) -> heading changes (B, N) and speed changes (B, N) or None."""
    b, n = engine.B, engine.N
    k = 2 if engine.speed_action else 1
    arr = np.asarray(a)
    if arr.size != b * n * k:
        raise ValueError(
            f"P2D actions: expected {b} x {n} x {k} values "
            f"({'[heading change, speed change]' if k == 2 else 'heading change'} per UAV), got shape {arr.shape}"
        )
    arr = arr.reshape(b, n, k)
    x = discrete_to_turn(arr, n_choices) if discrete else arr.astype(np.float64)
    return x[..., 0], (x[..., 1] if k == 2 else None)


# --- PettingZoo ParallelEnv ------------------------------------------------------------------


class P2DParallelEnv(ParallelEnv):  # type: ignore[misc]
    """The P2D swarm as a PettingZoo ParallelEnv (agents ``uav_0`` .. ``uav_{N-1}``); see the module docstring.

    scenario: a 2D scenario (path or :class:`Scenario`; default: paper map 1 with 6 UAVs).
    count: fly only the scenario's first ``count`` UAVs. discrete / n_choices: discrete choices
    instead of the continuous action. params: a :class:`P2DParams` or preset path; any other
    keyword overrides a P2DParams field (``speed_action=False``: the heading-only form) or, with
    ``worlds='procedural'``, a :class:`~flightsim.envs.p2d_worlds.WorldParams` field
    (``swarm_sizes=[6]``). max_steps: override the time limit, steps. record: also record ray
    distances for :meth:`trajectories` (positions are always recorded). worlds: 'scenario' or
    'procedural' (a new world at every reset, no scenario; ``world_params`` a WorldParams or
    preset path; ``possible_agents`` are the largest swarm, ``agents`` the world's).
    """

    metadata: dict[str, Any] = {"name": "p2d_v0", "render_modes": []}
    outcome_names = OUTCOME_NAMES
    """Name of each ``info["outcome"]`` code: the infos hold numbers only, so that wrappers which make
    tensors of every info value (TorchRL's PettingZooWrapper, and so BenchMARL) take them."""

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        *,
        count: int | None = None,
        discrete: bool = False,
        n_choices: int = 5,
        params: P2DParams | str | Path | None = None,
        max_steps: int | None = None,
        record: bool = True,
        render_mode: str | None = None,
        worlds: str = "scenario",
        world_params: WorldParams | str | Path | None = None,
        **overrides: Any,
    ) -> None:
        _check_choices(discrete, n_choices)
        if render_mode is not None:
            raise ValueError(f"P2DParallelEnv has no render modes, got {render_mode!r}")
        self.render_mode = None
        self._engine = _build_engine(scenario, 1, count, params, max_steps, worlds, world_params, overrides)
        self.params = self._engine.p
        self.worlds = worlds
        self.discrete = discrete
        self.n_choices = n_choices
        self.possible_agents: list[str] = [f"uav_{i}" for i in range(self._engine.N)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space, act_space = _spaces(self._engine, discrete, n_choices)
        self._obs_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self._act_spaces = dict.fromkeys(self.possible_agents, act_space)
        self.observation_spaces = self._obs_spaces
        self.action_spaces = self._act_spaces
        self.spec: SpaceSpec = _spec(self._engine, discrete, n_choices)
        """What a policy needs to know: observation layout and action kind."""
        self.record = record
        self._rec = EpisodeRecorder(self._engine.N)

    @property
    def map(self) -> P2DMap:
        """The world flown now (a procedural env's changes at every reset)."""
        return self._engine.maps[0]

    def observation_space(self, agent: str) -> gymnasium.spaces.Space:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Space:
        return self._act_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        """Start an episode; seed reseeds the start jitter and the world stream (default: the scenario's seed)."""
        if seed is not None:
            self._engine.seed(seed)
        self._engine.reset_copies(np.array([0]))
        present = self._engine.present[0]
        self.agents = [a for i, a in enumerate(self.possible_agents) if present[i]]
        e = self._engine
        self._rec = EpisodeRecorder(e.N)
        self._rec.record(0.0, e.pos[0].copy(), e.rays_m(0) if self.record else None, np.zeros(e.N, np.int64))
        obs = self._engine.obs[0]
        return {a: obs[self._index[a]].copy() for a in self.agents}, {a: {"outcome": FLYING} for a in self.agents}

    @property
    def max_steps(self) -> int:
        """The episode limit, steps (the current world's: procedural worlds size it by their route)."""
        return int(self._engine.max_steps)

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, NDArray[np.float32]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Step the live UAVs; a live UAV missing from actions flies straight on at its speed."""
        e = self._engine
        k = 2 if e.speed_action else 1
        turn = np.zeros((1, e.N))
        dv = np.zeros((1, e.N))
        for agent, act in actions.items():
            v = np.asarray(act).reshape(-1)
            if v.size != k:
                raise ValueError(f"{agent}: action of {v.size} value(s), expected {k} "
                                 f"({', '.join(ACT_NAMES[:k])})")  # fmt: skip
            x = discrete_to_turn(v, self.n_choices) if self.discrete else v.astype(np.float64)
            turn[0, self._index[agent]] = x[0]
            if k == 2:
                dv[0, self._index[agent]] = x[1]
        live = list(self.agents)
        reward64, term, trunc, _ = e.step(turn, dv if k == 2 else None)
        reward = reward64.astype(np.float32)  # as P2DBatched returns them
        t_s = len(self._rec.times_s) * self.map.dt_s
        self._rec.record(t_s, e.pos[0].copy(), e.rays_m(0) if self.record else None, np.zeros(e.N, np.int64))
        crashed = term[0] & (e.outcome[0] == CRASHED)
        for i in np.flatnonzero(crashed & (self._rec.end < 0)):  # a P2D crash is its one collision
            self._rec.note_collision(int(i), HIT_KINDS[int(e.hit[0, i])])
        self._rec.end_where(term[0] | trunc[0])
        obs = {a: e.obs[0, self._index[a]].copy() for a in live}
        rew = {a: float(reward[0, self._index[a]]) for a in live}
        terminated = {a: bool(term[0, self._index[a]]) for a in live}
        truncated = {a: bool(trunc[0, self._index[a]]) for a in live}
        infos = {a: {"outcome": int(e.outcome[0, self._index[a]])} for a in live}
        self.agents = [a for a in live if e.active[0, self._index[a]]]
        return obs, rew, terminated, truncated, infos

    def close(self) -> None:
        pass

    # for the metrics and plots -----------------------------------------------------------------

    def reference_path(self, i: int) -> tuple[F64, float]:
        """UAV i's A* reference: (K, 2) [north, east] metres from its start to its goal, and its length, m."""
        return self.map.reference_path(i)

    @property
    def positions_m(self) -> F64:
        """(N, 2) current positions, metres."""
        return np.asarray(self._engine.pos[0].copy())

    @property
    def headings_rad(self) -> F64:
        """(N,) current headings, radians clockwise from north."""
        return np.asarray(self._engine.heading[0].copy())

    @property
    def speeds_m_s(self) -> F64:
        """(N,) current speeds, m/s."""
        return np.asarray(self._engine.speed[0].copy())

    def trajectories(self) -> list[Trajectory]:
        """The current (or last) episode as one :class:`Trajectory` per UAV of the world, samples at each step.

        A UAV's samples run from the start to the step its episode ended (all steps so far while it
        flies). segment is all zeros (P2D has no intermediate checkpoints); ray_dist_m holds the
        recorded rays when ``record`` is on; reference_length_m is the A* reference length.
        """
        m = self.map
        k = m.n_agents
        outcomes = [OUTCOME_NAMES[int(self._engine.outcome[0, i])] for i in range(k)]
        ends = [int(self._rec.end[i]) if self._rec.end[i] >= 0 else len(self._rec.times_s) - 1 for i in range(k)]
        reached = [[self._rec.times_s[ends[i]]] if outcomes[i] == "done" else [] for i in range(k)]
        return self._rec.trajectories(outcomes, reached, m.goals_m, [m.reference_path(i)[1] for i in range(k)])


def rollout(
    env: P2DParallelEnv,
    policy: Callable[[dict[str, NDArray[np.float32]]], dict[str, Any]],
    seed: int | None = None,
) -> tuple[list[Trajectory], dict[str, float]]:
    """Fly one episode with ``policy(obs dict) -> action dict``; returns the trajectories and each UAV's return."""
    obs, _ = env.reset(seed=seed)
    returns = dict.fromkeys(env.agents, 0.0)
    while env.agents:
        obs, rew, _, _, _ = env.step(policy(obs))
        for a, r in rew.items():
            returns[a] += r
    return env.trajectories(), returns


# --- batched arrays --------------------------------------------------------------------------


class P2DBatched:
    """B copies of the P2D swarm stepped together with arrays (the training fast path).

    See :mod:`flightsim.envs.api` for the shapes and the auto-reset semantics. Copy b draws its start
    jitter from ``default_rng([seed, b])`` (and, procedural, its worlds from
    ``default_rng([seed, b, 1])``), so copy 0 replays a :class:`P2DParallelEnv` reset with the same
    seed. terminated / truncated are True on the step an agent's episode ends; ``active`` marks the
    agents that acted in the step. ``info`` holds ``reset`` (B,) copies that ended and restarted in
    this step, and for those copies ``final_obs`` (B, N, obs_dim), ``episode_return`` (B, N),
    ``episode_length`` (B, N) steps, ``outcome`` (B, N) codes (1 done, 2 crashed, 3 timeout;
    :data:`OUTCOME_NAMES`; 0 for UAVs beyond a procedural world's swarm, which never fly) and ``hit``
    (B, N) what a crashed UAV hit (:data:`HIT_OBSTACLE`, :data:`HIT_UAV`; 0 none); rows
    of copies that did not reset are undefined. Same options as :class:`P2DParallelEnv` (but no recording).
    """

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        num_envs: int = 1,
        *,
        count: int | None = None,
        discrete: bool = False,
        n_choices: int = 5,
        params: P2DParams | str | Path | None = None,
        max_steps: int | None = None,
        worlds: str = "scenario",
        world_params: WorldParams | str | Path | None = None,
        **overrides: Any,
    ) -> None:
        _check_choices(discrete, n_choices)
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self._engine = _build_engine(scenario, num_envs, count, params, max_steps, worlds, world_params, overrides)
        self.params = self._engine.p
        self.worlds = worlds
        self.num_envs = num_envs
        self.num_agents = self._engine.N
        self.discrete = discrete
        self.n_choices = n_choices
        self.spec = _spec(self._engine, discrete, n_choices)
        self.observation_space, self.action_space = _spaces(self._engine, discrete, n_choices)

    @property
    def map(self) -> P2DMap:
        """Copy 0's world."""
        return self._engine.maps[0]

    @property
    def present(self) -> NDArray[np.bool_]:
        """(B, N) the UAVs of each copy's current world (all True for a scenario)."""
        return np.asarray(self._engine.present.copy())

    def reset(self, seed: int | None = None) -> NDArray[np.float32]:
        """Reset every copy; returns obs (B, N, obs_dim)."""
        if seed is not None:
            self._engine.seed(seed)
        self._engine.reset_copies(np.arange(self.num_envs))
        return self._engine.obs.copy()

    def step(self, actions: NDArray[Any]) -> BatchStep:
        """Step with actions (B, N, act_dim) floats in [-1, 1] ((B, N) allowed for act_dim 1), or int
        choices when discrete ((B, N) heading-only, (B, N, 2) with the speed action)."""
        turn, dv = _split_actions(self._engine, actions, self.discrete, self.n_choices)
        e = self._engine
        reward, term, trunc, acted = e.step(turn, dv)
        done = ~e.active.any(axis=1)
        info: dict[str, Any] = {"reset": done}
        if done.any():
            idx = np.flatnonzero(done)
            info["final_obs"] = e.obs.copy()
            info["episode_return"] = e.ep_return.astype(np.float32)
            info["episode_length"] = e.ep_len.copy()
            info["outcome"] = e.outcome.copy()
            info["hit"] = e.hit.copy()
            e.reset_copies(idx)
        return BatchStep(
            obs=e.obs.copy(),
            rewards=reward.astype(np.float32),
            terminated=term,
            truncated=trunc,
            active=acted,
            info=info,
        )

    def reference_path(self, i: int) -> tuple[F64, float]:
        """UAV i's A* reference path ((K, 2) metres) and its length, metres (copy 0's world)."""
        return self.map.reference_path(i)

    def close(self) -> None:
        pass


__all__ = [
    "ACT_NAMES",
    "CRASHED",
    "DONE",
    "FLYING",
    "OUTCOME_NAMES",
    "PRESET_PATH",
    "TIMEOUT",
    "WORLDS",
    "P2DBatched",
    "P2DMap",
    "P2DParallelEnv",
    "P2DParams",
    "default_params",
    "discrete_to_turn",
    "env_options_for",
    "rollout",
]
