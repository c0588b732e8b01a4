"""Procedural Course3D courses: a new checkpoint loop, obstacles, start layout and wind for every seed.

:func:`generate_course` draws one :class:`~flightsim.scenario.Scenario` from a seed, a *template*
scenario (the fleet, sensors, timing, origin, ground, ceiling, checkpoint timeout and altitude layers
are the template's; default ``scenarios/course3d.toml``) and :class:`CourseGenParams`
(``flightsim/envs/presets/course3d_worlds.toml``):

1. the loop: K checkpoints and a goal spaced along a closed curve (an ellipse, a superellipse, a
   lobed curve or a figure eight, of random aspect, size and rotation, flown either way round) with
   the fleet's start as the curve's first point; legs within [leg_min_m, leg_max_m] on average,
   every heading change at a checkpoint within max_turn_deg;
2. the altitude profile: flat, a wave or a random walk between alt_min_m and alt_max_m, each leg's
   climb or descent within max_grade (the Aerosonde climbs ~10 deg at 23 m/s);
3. obstacles (towers, buildings, balloons) on the legs (so that the straight line between two
   checkpoints hits them: block_probability per leg), beside the legs (near misses a few metres
   off the line) and elsewhere in the world; every obstacle keeps checkpoint_clearance_m from every
   checkpoint sphere, start_clearance_m from the fleet's starts and min_gap_m (two turn radii of a
   fixed-wing: 2 x 55 m at 23 m/s and 35-45 deg bank) from every other obstacle, so a detour always
   exists and the turn through a checkpoint has room;
4. the start layout (line, grid or circle) at the loop's first point, heading towards checkpoint 1
   within heading_jitter_deg;
5. turbulence severity uniform in [severity_min, severity_max] with the wind at 20 ft that scales
   it at these heights, and a light steady wind.

Every course is validated by :func:`flightsim.scenario.parse_scenario` and by
:func:`course_problems` (the flyability rules above), redrawn until it passes. The same seed gives
the same course. :func:`blocked_legs` says which straight legs hit an obstacle.

Seeds. Seeds below :data:`HELDOUT_SEED_LIMIT` are reserved for test courses: :data:`TEST_SEEDS`
are the courses shipped in ``scenarios/course3d_test/`` (written by
``python -m flightsim.course_gen --write scenarios/course3d_test``). Training draws only
:func:`training_seed` values (>= the limit), so it never flies a test course.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightsim.presets import PRESETS_DIR, load_sections
from flightsim.scenario import (
    Box,
    Cylinder,
    ResolvedObstacle,
    Scenario,
    Sphere,
    aim_points_ned_m,
    load_scenario,
    parse_scenario,
    resolve_obstacle,
    resolve_obstacles,
    start_poses,
    to3,
)

FloatArray = NDArray[np.float64]

WORLDS_PRESET = PRESETS_DIR / "course3d_worlds.toml"
"""The shipped generator parameters."""
DEFAULT_TEMPLATE = Path(__file__).resolve().parents[1] / "scenarios" / "course3d.toml"
"""The template scenario (fleet, sensors, timing, origin): the paper's course."""
HELDOUT_SEED_LIMIT = 1_000_000
"""Course seeds below this are reserved for test courses; training courses use seeds >= it."""
TEST_SEEDS: tuple[int, ...] = (1, 2, 3, 4)
"""Seeds of the shipped test courses ``scenarios/course3d_test/test_NN.toml``."""
SHAPES = ("ellipse", "superellipse", "lobed", "figure8")
"""Loop shapes, in the order of the weight_* fields of :class:`LoopParams`."""
KINDS = ("tower", "building", "balloon")
"""Obstacle kinds (schema shapes cylinder, box, sphere), in the order of ObstacleParams' weights."""
_AIRFRAME_HALF_SPAN_M = 1.45  # the Aerosonde's half span: a straight leg within this of an obstacle hits it


class CourseGenError(ValueError):
    """Bad generator input, or no valid course found within max_attempts (one line)."""


# --- parameters ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopParams:
    """The checkpoint loop's shape and size."""

    checkpoints_min: int = 8
    """Fewest intermediate checkpoints (the goal comes on top)."""
    checkpoints_max: int = 16
    """Most intermediate checkpoints (the paper's course has 14)."""
    leg_min_m: float = 240.0
    """The mean leg length is drawn uniformly in [leg_min_m, leg_max_m], metres."""
    leg_max_m: float = 460.0
    """See leg_min_m, metres."""
    leg_jitter: float = 0.2
    """Each point moves along the curve by up to this fraction of the mean leg length."""
    hard_leg_min_m: float = 170.0
    """No leg shorter than this, metres (3 turn radii: room to turn after a checkpoint)."""
    hard_leg_max_m: float = 750.0
    """No leg longer than this, metres."""
    max_turn_deg: float = 110.0
    """Largest heading change at a checkpoint between its two legs (horizontal), degrees."""
    min_separation_m: float = 160.0
    """Non-consecutive targets (and the start) at least this far apart horizontally, metres."""
    aspect_min: float = 0.45
    """Ratio of the curve's minor to major axis, drawn uniformly in [aspect_min, 1]."""
    lobe_amplitude_max: float = 0.22
    """Lobed curves: amplitude of the 2nd and 3rd radial harmonics, up to this fraction of the radius."""
    weight_ellipse: float = 1.0
    """Relative frequency of ellipses."""
    weight_superellipse: float = 1.0
    """Relative frequency of superellipses (rounded rectangles, exponent 4)."""
    weight_lobed: float = 1.0
    """Relative frequency of lobed curves (radius with 2nd and 3rd harmonics)."""
    weight_figure8: float = 0.5
    """Relative frequency of figure eights (a lemniscate: turns both ways and a crossing)."""
    radius_min_m: float = 35.0
    """Checkpoint radius drawn uniformly in [radius_min_m, radius_max_m], metres (above the template's
    altitude-layer half span: 30 m for 6 UAVs at 12 m)."""
    radius_max_m: float = 45.0
    """See radius_min_m, metres."""

    def __post_init__(self) -> None:
        if not 1 <= self.checkpoints_min <= self.checkpoints_max:
            raise ValueError("expected 1 <= checkpoints_min <= checkpoints_max")
        if not 0.0 < self.hard_leg_min_m <= self.leg_min_m <= self.leg_max_m <= self.hard_leg_max_m:
            raise ValueError("expected 0 < hard_leg_min_m <= leg_min_m <= leg_max_m <= hard_leg_max_m")
        if not 0.0 <= self.leg_jitter < 0.5:
            raise ValueError(f"leg_jitter must be in [0, 0.5), got {self.leg_jitter}")
        if not 0.0 < self.aspect_min <= 1.0:
            raise ValueError(f"aspect_min must be in (0, 1], got {self.aspect_min}")
        if not 0.0 < self.radius_min_m <= self.radius_max_m:
            raise ValueError("expected 0 < radius_min_m <= radius_max_m")
        if min(self.weights) < 0.0 or sum(self.weights) <= 0.0:
            raise ValueError("shape weights must be >= 0 with a positive sum")

    @property
    def weights(self) -> tuple[float, ...]:
        """Weights of :data:`SHAPES`, in order."""
        return (self.weight_ellipse, self.weight_superellipse, self.weight_lobed, self.weight_figure8)


@dataclass(frozen=True)
class AltitudeParams:
    """The altitude profile along the loop."""

    alt_min_m: float = 80.0
    """Lowest checkpoint centre above the ground, metres (the lowest layer flies 30 m below it)."""
    alt_max_m: float = 200.0
    """Highest checkpoint centre above the ground, metres."""
    wave_amplitude_max_m: float = 60.0
    """Waves and random walks: the largest excursion from the mean altitude, metres."""
    max_grade: float = 0.15
    """Largest climb or descent per leg, metres of height per metre flown (0.15: 8.5 deg)."""
    weight_flat: float = 1.0
    """Relative frequency of flat profiles (every checkpoint at one altitude)."""
    weight_wave: float = 2.0
    """Relative frequency of waves (1-3 periods around the loop)."""
    weight_walk: float = 1.0
    """Relative frequency of random walks."""

    def __post_init__(self) -> None:
        if not 0.0 < self.alt_min_m <= self.alt_max_m:
            raise ValueError("expected 0 < alt_min_m <= alt_max_m")
        if not 0.0 < self.max_grade < 1.0:
            raise ValueError(f"max_grade must be in (0, 1), got {self.max_grade}")
        ws = (self.weight_flat, self.weight_wave, self.weight_walk)
        if min(ws) < 0.0 or sum(ws) <= 0.0:
            raise ValueError("profile weights must be >= 0 with a positive sum")


@dataclass(frozen=True)
class ObstacleParams:
    """Where obstacles go and what they are."""

    block_probability: float = 0.65
    """Chance that a leg gets an obstacle across its straight line (a direct flight hits it)."""
    near_max: int = 2
    """Up to this many obstacles beside each leg (drawn uniformly in 0..near_max)."""
    near_offset_min_m: float = 4.0
    """A near obstacle's surface passes this far from the leg's line at least, metres."""
    near_offset_max_m: float = 35.0
    """... and at most, metres."""
    field_min: int = 0
    """Fewest obstacles placed anywhere in the world (inside and around the loop)."""
    field_max: int = 6
    """Most obstacles placed anywhere in the world."""
    weight_tower: float = 0.4
    """Relative frequency of towers (vertical cylinders from the ground, taller than the flight band)."""
    weight_building: float = 0.35
    """Relative frequency of buildings (boxes on the ground, any yaw)."""
    weight_balloon: float = 0.25
    """Relative frequency of tethered balloons (spheres at flight height)."""
    tower_radius_min_m: float = 6.0
    """Tower radius drawn uniformly in [min, max], metres."""
    tower_radius_max_m: float = 15.0
    """See tower_radius_min_m, metres."""
    tower_height_min_m: float = 230.0
    """Tower height drawn uniformly in [min, max], metres (above the highest layer: fly around them)."""
    tower_height_max_m: float = 300.0
    """See tower_height_min_m, metres."""
    building_side_min_m: float = 20.0
    """Building footprint edges drawn uniformly in [min, max], metres."""
    building_side_max_m: float = 60.0
    """See building_side_min_m, metres."""
    building_height_min_m: float = 60.0
    """Height of buildings off the legs, drawn uniformly in [min, max], metres; a building across a
    leg rises 20-80 m above the leg there (fly around or over it)."""
    building_height_max_m: float = 220.0
    """See building_height_min_m, metres."""
    balloon_radius_min_m: float = 10.0
    """Balloon radius drawn uniformly in [min, max], metres."""
    balloon_radius_max_m: float = 22.0
    """See balloon_radius_min_m, metres."""
    checkpoint_clearance_m: float = 40.0
    """Every obstacle's surface is at least this far from every checkpoint sphere (and its goal), metres."""
    start_clearance_m: float = 120.0
    """... at least this far from every UAV's start, metres."""
    min_gap_m: float = 110.0
    """... and at least this far from every other obstacle (bounding circles of the footprints,
    horizontal), metres: two turn radii of a fixed-wing at 23 m/s and 40 deg bank."""
    tries_per_obstacle: int = 25
    """Positions tried for one obstacle before it is left out."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.block_probability <= 1.0:
            raise ValueError(f"block_probability must be in [0, 1], got {self.block_probability}")
        if self.near_max < 0 or not 0 <= self.field_min <= self.field_max:
            raise ValueError("expected near_max >= 0 and 0 <= field_min <= field_max")
        ws = (self.weight_tower, self.weight_building, self.weight_balloon)
        if min(ws) < 0.0 or sum(ws) <= 0.0:
            raise ValueError("obstacle weights must be >= 0 with a positive sum")
        for lo, hi in (
            ("near_offset_min_m", "near_offset_max_m"),
            ("tower_radius_min_m", "tower_radius_max_m"),
            ("tower_height_min_m", "tower_height_max_m"),
            ("building_side_min_m", "building_side_max_m"),
            ("building_height_min_m", "building_height_max_m"),
            ("balloon_radius_min_m", "balloon_radius_max_m"),
        ):
            if not 0.0 <= getattr(self, lo) <= getattr(self, hi):
                raise ValueError(f"expected 0 <= {lo} <= {hi}")
        if self.tries_per_obstacle < 1:
            raise ValueError("tries_per_obstacle must be >= 1")


@dataclass(frozen=True)
class StartParams:
    """The fleet's start layout."""

    weight_line: float = 1.0
    """Relative frequency of a line abreast."""
    weight_grid: float = 1.0
    """Relative frequency of a grid (rows of ceil(sqrt(N)))."""
    weight_circle: float = 1.0
    """Relative frequency of a circle (every UAV on the same heading)."""
    spacing_min_m: float = 25.0
    """Neighbour spacing (line, grid) or circle radius drawn uniformly in [min, max], metres."""
    spacing_max_m: float = 45.0
    """See spacing_min_m, metres."""
    heading_jitter_deg: float = 40.0
    """The common start heading is the bearing to checkpoint 1 plus up to +-this, degrees."""

    def __post_init__(self) -> None:
        ws = (self.weight_line, self.weight_grid, self.weight_circle)
        if min(ws) < 0.0 or sum(ws) <= 0.0:
            raise ValueError("start weights must be >= 0 with a positive sum")
        if not 0.0 < self.spacing_min_m <= self.spacing_max_m:
            raise ValueError("expected 0 < spacing_min_m <= spacing_max_m")
        if not 0.0 <= self.heading_jitter_deg <= 180.0:
            raise ValueError("heading_jitter_deg must be in [0, 180]")


@dataclass(frozen=True)
class WindParams:
    """Turbulence and steady wind."""

    severity_min: int = 0
    """Turbulence severity (MIL-F-8785C, 0-7) drawn uniformly in [severity_min, severity_max]."""
    severity_max: int = 4
    """See severity_min (the paper's course flies 2; the issue's hard case is 4)."""
    w20_per_severity_m_s: float = 3.75
    """Wind at 20 ft (which sets the turbulence intensity below 1000 ft) per severity level, m/s:
    severity 2 gives the shipped course's 7.5 m/s."""
    w20_jitter: float = 0.25
    """... times a factor drawn uniformly in [1 - jitter, 1 + jitter]."""
    mean_wind_max_m_s: float = 3.0
    """Steady horizontal wind speed drawn uniformly in [0, this], any direction, m/s."""

    def __post_init__(self) -> None:
        if not 0 <= self.severity_min <= self.severity_max <= 7:
            raise ValueError("expected 0 <= severity_min <= severity_max <= 7")
        if self.w20_per_severity_m_s < 0.0 or not 0.0 <= self.w20_jitter < 1.0 or self.mean_wind_max_m_s < 0.0:
            raise ValueError("expected w20_per_severity_m_s >= 0, 0 <= w20_jitter < 1, mean_wind_max_m_s >= 0")


@dataclass(frozen=True)
class WorldParams:
    """World bounds and retries."""

    bounds_margin_m: float = 350.0
    """The world's bounds lie this far beyond the outermost checkpoint or start, metres."""
    max_attempts: int = 200
    """Courses drawn from one seed until one passes every check."""

    def __post_init__(self) -> None:
        if self.bounds_margin_m <= 0.0 or self.max_attempts < 1:
            raise ValueError("expected bounds_margin_m > 0 and max_attempts >= 1")


@dataclass(frozen=True)
class CourseGenParams:
    """Every generator parameter (the sections of ``course3d_worlds.toml``)."""

    loop: LoopParams = field(default_factory=LoopParams)
    """The checkpoint loop."""
    altitude: AltitudeParams = field(default_factory=AltitudeParams)
    """The altitude profile."""
    obstacles: ObstacleParams = field(default_factory=ObstacleParams)
    """Obstacles."""
    start: StartParams = field(default_factory=StartParams)
    """The start layout."""
    wind: WindParams = field(default_factory=WindParams)
    """Turbulence and wind."""
    world: WorldParams = field(default_factory=WorldParams)
    """Bounds and retries."""


def load_params(path: str | Path = WORLDS_PRESET) -> CourseGenParams:
    """Read generator parameters ([loop], [altitude], [obstacles], [start], [wind], [world]; each optional)."""
    sections = {
        "loop": LoopParams,
        "altitude": AltitudeParams,
        "obstacles": ObstacleParams,
        "start": StartParams,
        "wind": WindParams,
        "world": WorldParams,
    }
    return CourseGenParams(**load_sections(path, sections))


def resolve_params(params: str | Path | CourseGenParams | None) -> CourseGenParams:
    """A :class:`CourseGenParams` from itself, a preset path or None (the shipped preset)."""
    if isinstance(params, CourseGenParams):
        return params
    return load_params(WORLDS_PRESET if params is None else params)


def training_seed(episode_seed: int) -> int:
    """The course seed of a training episode seeded ``episode_seed`` (>= 0): never a test seed."""
    if episode_seed < 0:
        raise CourseGenError(f"episode seeds must be >= 0, got {episode_seed}")
    return HELDOUT_SEED_LIMIT + int(episode_seed)


# --- drawing ---------------------------------------------------------------------------------------


def _unit_curve(shape: str, aspect: float, rng: np.random.Generator, lobe_max: float) -> FloatArray:
    """(S, 2) a closed curve (north, east) of unit major semi-axis, densely sampled, counter-clockwise."""
    t = np.linspace(0.0, 2.0 * math.pi, 2001)[:-1]
    if shape == "ellipse":
        x, y = np.cos(t), aspect * np.sin(t)
    elif shape == "superellipse":
        c, s = np.cos(t), np.sin(t)
        x = np.sign(c) * np.abs(c) ** 0.5
        y = aspect * np.sign(s) * np.abs(s) ** 0.5
    elif shape == "lobed":
        a2, a3 = rng.uniform(0.0, lobe_max, 2)
        p2, p3 = rng.uniform(0.0, 2.0 * math.pi, 2)
        r = 1.0 + a2 * np.cos(2.0 * t + p2) + a3 * np.cos(3.0 * t + p3)
        x, y = r * np.cos(t), aspect * r * np.sin(t)
    else:  # figure8: a lemniscate of Gerono, the lobes at x = +-1
        x, y = np.sin(t), max(aspect, 0.6) * np.sin(t) * np.cos(t) * 2.0
    return np.stack([x, y], axis=-1)


def _resample(curve: FloatArray, n: int, offset: float, jitter: float, rng: np.random.Generator) -> FloatArray:
    """n points (n, 2) along the closed curve at equal arc spacing (jittered), the first at offset (0-1)."""
    seg = np.linalg.norm(np.diff(np.vstack([curve, curve[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    per = s[-1]
    u = (np.arange(n) + offset + rng.uniform(-jitter, jitter, n) * (np.arange(n) > 0)) / n
    target = (u % 1.0) * per
    closed = np.vstack([curve, curve[:1]])
    return np.stack([np.interp(target, s, closed[:, k]) for k in range(2)], axis=-1)


def _turn_deg(p: FloatArray) -> FloatArray:
    """(n - 2,) horizontal heading change at each inner point of a polyline (n, 2+), degrees."""
    d = np.diff(p[:, :2], axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.asarray(np.degrees(np.abs((np.diff(h) + math.pi) % (2.0 * math.pi) - math.pi)))


def _draw_loop(rng: np.random.Generator, p: LoopParams) -> tuple[FloatArray, str] | None:
    """(K + 2, 2) start, K checkpoints and the goal (north, east) metres about 0, or None if it failed the checks."""
    k = int(rng.integers(p.checkpoints_min, p.checkpoints_max + 1))
    w = np.asarray(p.weights)
    shape = SHAPES[int(rng.choice(len(SHAPES), p=w / w.sum()))]
    aspect = float(rng.uniform(p.aspect_min, 1.0))
    curve = _unit_curve(shape, aspect, rng, p.lobe_amplitude_max)
    n = k + 2  # start, checkpoints, goal; the goal -> start gap is one more spacing
    perimeter = float(np.linalg.norm(np.diff(np.vstack([curve, curve[:1]]), axis=0), axis=1).sum())
    leg = float(rng.uniform(p.leg_min_m, p.leg_max_m))
    scale = leg * (n + 1) / perimeter
    pts = _resample(curve, n + 1, float(rng.uniform(0.0, 1.0)), p.leg_jitter, rng)[:n] * scale
    if rng.uniform() < 0.5:
        pts[:, 1] = -pts[:, 1]  # clockwise
    rot = float(rng.uniform(0.0, 2.0 * math.pi))
    c, s = math.cos(rot), math.sin(rot)
    pts = pts @ np.array([[c, s], [-s, c]])
    pts -= pts.mean(axis=0)
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if legs.min() < p.hard_leg_min_m or legs.max() > p.hard_leg_max_m:
        return None
    if _turn_deg(pts).max() > p.max_turn_deg:
        return None
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    far = np.abs(np.arange(n)[:, None] - np.arange(n)[None]) > 1
    if (d[far] < p.min_separation_m).any():
        return None
    return pts, shape


def _draw_altitudes(rng: np.random.Generator, pts: FloatArray, p: AltitudeParams) -> FloatArray:
    """(K + 2,) altitude of each point above the ground, metres, within the grade limit per leg."""
    n = len(pts)
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(legs)]) / max(legs.sum(), 1.0)
    kinds = np.array([p.weight_flat, p.weight_wave, p.weight_walk])
    kind = int(rng.choice(3, p=kinds / kinds.sum()))
    amp = float(rng.uniform(0.0, p.wave_amplitude_max_m))
    amp = min(amp, 0.5 * (p.alt_max_m - p.alt_min_m))
    mid = float(rng.uniform(p.alt_min_m + amp, p.alt_max_m - amp))
    if kind == 0:
        alt = np.full(n, mid)
    elif kind == 1:
        periods = int(rng.integers(1, 4))
        alt = mid + amp * np.sin(2.0 * math.pi * periods * s + rng.uniform(0.0, 2.0 * math.pi))
    else:
        walk = np.cumsum(rng.normal(0.0, 1.0, n))
        walk -= walk.mean()
        alt = mid + amp * walk / max(float(np.abs(walk).max()), 1e-9)
    alt = np.clip(alt, p.alt_min_m, p.alt_max_m)
    for j in range(1, n):  # the grade limit, leg by leg
        lim = p.max_grade * legs[j - 1]
        alt[j] = np.clip(alt[j], alt[j - 1] - lim, alt[j - 1] + lim)
    return np.asarray(alt)


def _footprint_radius(ob: dict[str, Any]) -> float:
    """Horizontal bounding-circle radius of an obstacle table, metres."""
    if ob["shape"] == "box":
        return 0.5 * math.hypot(ob["size_m"][0], ob["size_m"][1])
    return float(ob["radius_m"])


def _across_half_width(ob: dict[str, Any], normal: FloatArray) -> float:
    """Half extent of an obstacle across a leg (along the horizontal unit normal), metres."""
    if ob["shape"] != "box":
        return float(ob["radius_m"])
    yaw = math.radians(ob["rotation_deg"])
    ux = np.array([math.cos(yaw), math.sin(yaw)])
    uy = np.array([-math.sin(yaw), math.cos(yaw)])
    hx, hy = 0.5 * ob["size_m"][0], 0.5 * ob["size_m"][1]
    return float(hx * abs(ux @ normal) + hy * abs(uy @ normal))


def _r(x: float) -> float:
    return round(float(x), 1)


def _draw_kind(rng: np.random.Generator, p: ObstacleParams) -> str:
    w = np.array([p.weight_tower, p.weight_building, p.weight_balloon])
    return KINDS[int(rng.choice(3, p=w / w.sum()))]


def _shape_table(
    rng: np.random.Generator, kind: str, p: ObstacleParams, ground_alt_m: float, line_alt_m: float | None
) -> dict[str, Any]:
    """An obstacle table with its centre at (0, 0) horizontally; line_alt_m: the leg's height there (on a leg)."""
    if kind == "tower":
        r = rng.uniform(p.tower_radius_min_m, p.tower_radius_max_m)
        h = rng.uniform(p.tower_height_min_m, p.tower_height_max_m)
        return {"shape": "cylinder", "center_ned_m": [0.0, 0.0, _r(-(ground_alt_m + h / 2))],
                "radius_m": _r(r), "height_m": _r(h)}  # fmt: skip
    if kind == "building":
        a, b = rng.uniform(p.building_side_min_m, p.building_side_max_m, 2)
        if line_alt_m is None:
            h = rng.uniform(p.building_height_min_m, p.building_height_max_m)
        else:
            h = max(line_alt_m - ground_alt_m + rng.uniform(20.0, 80.0), p.building_height_min_m)
        return {"shape": "box", "center_ned_m": [0.0, 0.0, _r(-(ground_alt_m + h / 2))],
                "size_m": [_r(a), _r(b), _r(h)], "rotation_deg": _r(rng.uniform(-90.0, 90.0))}  # fmt: skip
    r = rng.uniform(p.balloon_radius_min_m, p.balloon_radius_max_m)
    alt = line_alt_m if line_alt_m is not None else rng.uniform(ground_alt_m + 60.0, ground_alt_m + 220.0)
    return {"shape": "sphere", "center_ned_m": [0.0, 0.0, _r(-alt)], "radius_m": _r(r)}


@dataclass
class _Placer:
    """Checks candidate obstacles against the course (clearances, gaps, bounds) and collects them."""

    targets_ned_m: FloatArray
    """(K + 1, 3) checkpoint and goal centres."""
    radii_m: FloatArray
    """(K + 1,) their radii."""
    starts_ned_m: FloatArray
    """(N, 3) UAV starts."""
    north_m: tuple[float, float]
    east_m: tuple[float, float]
    ceiling_m: float
    ground_alt_m: float
    p: ObstacleParams
    tables: list[dict[str, Any]] = field(default_factory=list)

    def fits(self, ob: dict[str, Any]) -> bool:
        c = np.asarray(ob["center_ned_m"], dtype=float)
        rb = _footprint_radius(ob)
        inside_n = self.north_m[0] + rb < c[0] < self.north_m[1] - rb
        if not (inside_n and self.east_m[0] + rb < c[1] < self.east_m[1] - rb):
            return False
        top_alt = -c[2] + (ob["radius_m"] if ob["shape"] == "sphere" else 0.5 * _height(ob))
        if top_alt > self.ceiling_m - 5.0:
            return False
        if ob["shape"] == "sphere" and -c[2] - ob["radius_m"] < self.ground_alt_m + 15.0:
            return False
        res = _resolve_one(ob)
        if (res.distance_m(self.targets_ned_m) < self.radii_m + self.p.checkpoint_clearance_m).any():
            return False
        if (res.distance_m(self.starts_ned_m) < self.p.start_clearance_m).any():
            return False
        for other in self.tables:
            gap = np.hypot(*(c[:2] - np.asarray(other["center_ned_m"][:2]))) - rb - _footprint_radius(other)
            if gap < self.p.min_gap_m:
                return False
        return True

    def add(self, ob: dict[str, Any]) -> bool:
        if self.fits(ob):
            self.tables.append(ob)
            return True
        return False


def _height(ob: dict[str, Any]) -> float:
    return float(ob["size_m"][2]) if ob["shape"] == "box" else float(ob["height_m"])


def _resolve_one(ob: dict[str, Any]) -> ResolvedObstacle:
    """The ResolvedObstacle of one 3D obstacle table."""
    model: Box | Cylinder | Sphere
    if ob["shape"] == "box":
        model = Box.model_validate(ob)
    elif ob["shape"] == "cylinder":
        model = Cylinder.model_validate(ob)
    else:
        model = Sphere.model_validate(ob)
    return resolve_obstacle(model)


def _place_on_legs(rng: np.random.Generator, placer: _Placer, path_ned_m: FloatArray) -> None:
    """Obstacles across and beside each leg of the path (K + 2, 3): start, checkpoints, goal."""
    p = placer.p
    for j in range(len(path_ned_m) - 1):
        a, b = path_ned_m[j], path_ned_m[j + 1]
        d = b[:2] - a[:2]
        length = float(np.linalg.norm(d))
        along = d / length
        normal = np.array([-along[1], along[0]])
        jobs = ["block"] if rng.uniform() < p.block_probability else []
        jobs += ["near"] * int(rng.integers(0, p.near_max + 1))
        for job in jobs:
            kind = _draw_kind(rng, p)
            for _ in range(p.tries_per_obstacle):
                t = float(rng.uniform(0.2, 0.8))
                line = a + t * (b - a)
                line_alt = -float(line[2])
                at_line = job == "block" or kind == "balloon"
                ob = _shape_table(rng, kind, p, placer.ground_alt_m, line_alt if at_line else None)
                half = _across_half_width(ob, normal)
                if job == "block":
                    off = float(rng.uniform(-0.6, 0.6)) * (half if ob["shape"] != "box" else min(ob["size_m"][:2]) / 2)
                    if ob["shape"] == "sphere":
                        off *= 0.7
                        ob["center_ned_m"][2] = _r(line[2] + rng.uniform(-0.5, 0.5) * ob["radius_m"])
                else:
                    side = float(rng.choice([-1.0, 1.0]))
                    off = side * (half + rng.uniform(p.near_offset_min_m, p.near_offset_max_m))
                c = line[:2] + off * normal
                ob["center_ned_m"][0], ob["center_ned_m"][1] = _r(c[0]), _r(c[1])
                if placer.add(ob):
                    break


def _place_field(rng: np.random.Generator, placer: _Placer) -> None:
    p = placer.p
    for _ in range(int(rng.integers(p.field_min, p.field_max + 1))):
        kind = _draw_kind(rng, p)
        for _ in range(p.tries_per_obstacle):
            ob = _shape_table(rng, kind, p, placer.ground_alt_m, None)
            ob["center_ned_m"][0] = _r(rng.uniform(*placer.north_m))
            ob["center_ned_m"][1] = _r(rng.uniform(*placer.east_m))
            if placer.add(ob):
                break


def _snap(lo: float, hi: float, step: float = 50.0) -> list[float]:
    return [float(math.floor(lo / step) * step), float(math.ceil(hi / step) * step)]


def _try_course(seed: int, rng: np.random.Generator, template: Scenario, params: CourseGenParams) -> Scenario | None:
    drawn = _draw_loop(rng, params.loop)
    if drawn is None:
        return None
    pts, shape = drawn
    ground = template.ground.alt_m if template.ground.enabled else 0.0
    alt = _draw_altitudes(rng, pts, params.altitude) + ground
    n_cp = len(pts) - 2
    radii = np.round(rng.uniform(params.loop.radius_min_m, params.loop.radius_max_m, n_cp + 1), 1)
    # the start layout at the first point, heading towards checkpoint 1
    sp = params.start
    w = np.array([sp.weight_line, sp.weight_grid, sp.weight_circle])
    rule = ("line", "grid", "circle")[int(rng.choice(3, p=w / w.sum()))]
    spacing = float(rng.uniform(sp.spacing_min_m, sp.spacing_max_m))
    bearing = math.degrees(math.atan2(pts[1, 1] - pts[0, 1], pts[1, 0] - pts[0, 0]))
    heading = (bearing + rng.uniform(-sp.heading_jitter_deg, sp.heading_jitter_deg) + 180.0) % 360.0 - 180.0
    spawn = {"rule": rule, "center_ned_m": [_r(pts[0, 0]), _r(pts[0, 1]), _r(-alt[0])],
             "spacing_m": _r(spacing), "heading_deg": _r(heading)}  # fmt: skip
    # wind
    wp = params.wind
    severity = int(rng.integers(wp.severity_min, wp.severity_max + 1))
    w20 = wp.w20_per_severity_m_s * severity * rng.uniform(1.0 - wp.w20_jitter, 1.0 + wp.w20_jitter)
    speed, direction = rng.uniform(0.0, wp.mean_wind_max_m_s), rng.uniform(0.0, 2.0 * math.pi)
    wind = {"mean_ned_m_s": [_r(speed * math.cos(direction)), _r(speed * math.sin(direction)), 0.0],
            "turbulence_severity": severity, "turbulence_wind_20ft_m_s": _r(w20)}  # fmt: skip
    margin = params.world.bounds_margin_m
    north = _snap(float(pts[:, 0].min()) - margin, float(pts[:, 0].max()) + margin)
    east = _snap(float(pts[:, 1].min()) - margin, float(pts[:, 1].max()) + margin)
    ceiling = template.world.ceiling_m if template.world.ceiling_m is not None else 400.0
    path = np.column_stack([np.round(pts, 1), -np.round(alt, 1)])
    data: dict[str, Any] = {
        "name": f"{template.name}_gen{seed}",
        "description": f"procedural Course3D (flightsim.course_gen, seed {seed}): {shape} loop, "
        f"{n_cp} checkpoints and a goal, turbulence severity {severity}",
        "seed": int(seed),
        "origin": template.origin.model_dump(),
        "world": {"dimension": 3, "north_m": north, "east_m": east, "ceiling_m": ceiling},
        "ground": template.ground.model_dump(),
        "fleet": {
            "count": template.fleet.count,
            "aircraft": template.fleet.aircraft,
            "airspeed_m_s": template.fleet.airspeed_m_s,
            "min_separation_m": template.fleet.min_separation_m,
            "spawn": spawn,
        },
        "course": {
            "checkpoint_timeout_s": template.course.checkpoint_timeout_s,
            "layer_spacing_m": template.course.layer_spacing_m,
            "checkpoints": [{"pos_ned_m": [float(x) for x in path[i]], "radius_m": float(radii[i - 1])}
                            for i in range(1, n_cp + 1)],  # fmt: skip
            "goal": {"pos_ned_m": [float(x) for x in path[-1]], "radius_m": float(radii[-1])},
        },
        "sensors": template.sensors.model_dump(),
        "wind": wind,
        "timing": template.timing.model_dump(),
    }
    try:
        bare = parse_scenario(data, f"<course seed {seed}>")
    except ValueError:
        return None  # e.g. a start outside the world or overlapping: draw again
    starts = np.array([to3(s.pos_ned_m) for s in start_poses(bare)])
    placer = _Placer(
        path[1:], radii, starts, (north[0], north[1]), (east[0], east[1]), ceiling, ground, params.obstacles
    )
    _place_on_legs(rng, placer, path)
    _place_field(rng, placer)
    data["obstacles"] = placer.tables
    try:
        scn = parse_scenario(data, f"<course seed {seed}>")
    except ValueError:
        return None
    return scn if not course_problems(scn, params) else None


def generate_course(
    seed: int, template: str | Path | Scenario | None = None, params: str | Path | CourseGenParams | None = None
) -> Scenario:
    """One validated course for a seed (>= 0); the same seed, template and params give the same course.

    template: the scenario whose fleet, sensors, timing, origin, ground, ceiling, checkpoint timeout
    and altitude layers the course keeps (a path or a Scenario; default the paper's course).
    params: generator parameters (a preset path or CourseGenParams; default the shipped preset).
    """
    if int(seed) != seed or seed < 0:
        raise CourseGenError(f"course seeds must be integers >= 0, got {seed!r}")
    tpl = template if isinstance(template, Scenario) else load_scenario(template or DEFAULT_TEMPLATE)
    prm = resolve_params(params)
    if tpl.dim != 3:
        raise CourseGenError(f"template {tpl.name!r} is 2D; Course3D courses need a 3D template")
    half = (tpl.fleet.count - 1) / 2.0 * tpl.course.layer_spacing_m
    if half >= prm.loop.radius_min_m:
        raise CourseGenError(
            f"the template's altitude layers span +-{half:g} m, expected less than loop.radius_min_m "
            f"({prm.loop.radius_min_m:g} m)"
        )
    rng = np.random.default_rng([int(seed), 0x3D])
    for _ in range(prm.world.max_attempts):
        scn = _try_course(int(seed), rng, tpl, prm)
        if scn is not None:
            return scn
    raise CourseGenError(f"no valid course for seed {seed} within world.max_attempts = {prm.world.max_attempts}")


# --- checks and measures ---------------------------------------------------------------------------


def course_path_ned_m(scn: Scenario) -> FloatArray:
    """(K + 2, 3) the fleet's start centre (mean start), the checkpoint centres and the goal, NED metres."""
    starts = np.array([to3(s.pos_ned_m) for s in start_poses(scn)])
    aims = aim_points_ned_m(scn)
    centres = aims.mean(axis=0)  # the layers are symmetric about the centres
    return np.vstack([starts.mean(axis=0), centres])


def blocked_legs(scn: Scenario, step_m: float = 1.0, layers: bool = False) -> NDArray[np.bool_]:
    """(K + 1,) True where the straight line of a leg (start -> checkpoint 1, ..., last -> goal) hits an obstacle.

    A line within the airframe's half span (1.45 m) of an obstacle's surface hits it. layers: test
    every UAV's altitude-layer line instead of the centres' (True if any layer's line hits).
    """
    obstacles = resolve_obstacles(scn)
    path = course_path_ned_m(scn)
    lines = [path]
    if layers:
        starts = np.array([to3(s.pos_ned_m) for s in start_poses(scn)])
        lines = [np.vstack([starts[i], a]) for i, a in enumerate(aim_points_ned_m(scn))]
    out = np.zeros(len(path) - 1, dtype=bool)
    for pl in lines:
        for j in range(len(pl) - 1):
            n = max(2, int(math.ceil(np.linalg.norm(pl[j + 1] - pl[j]) / step_m)) + 1)
            pts = pl[j] + np.linspace(0.0, 1.0, n)[:, None] * (pl[j + 1] - pl[j])
            out[j] |= any(bool((ob.distance_m(pts) < _AIRFRAME_HALF_SPAN_M).any()) for ob in obstacles)
    return out


def course_problems(scn: Scenario, params: CourseGenParams | None = None) -> list[str]:
    """What makes a course unflyable by the generator's rules ([] if none): leg lengths, turns at the
    checkpoints, obstacle clearance from checkpoints and starts, gaps between obstacles, bounds."""
    prm = params if params is not None else CourseGenParams()
    lp, op = prm.loop, prm.obstacles
    out: list[str] = []
    path = course_path_ned_m(scn)
    legs = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    if legs.min() < lp.hard_leg_min_m:
        out.append(f"leg {int(legs.argmin())} is {legs.min():.0f} m, shorter than {lp.hard_leg_min_m:g} m")
    turns = _turn_deg(path[:, :2])
    if turns.size and turns.max() > lp.max_turn_deg + 1e-6:
        out.append(f"checkpoint {int(turns.argmax()) + 1} turns {turns.max():.0f} deg, more than {lp.max_turn_deg:g}")
    obstacles = resolve_obstacles(scn)
    cps = [*scn.course.checkpoints, *([scn.course.goal] if scn.course.goal is not None else [])]
    centres = np.array([to3(c.pos_ned_m) for c in cps])
    radii = np.array([c.radius_m for c in cps])
    starts = np.array([to3(s.pos_ned_m) for s in start_poses(scn)])
    for i, ob in enumerate(obstacles):
        gap = ob.distance_m(centres) - radii
        if gap.min() < op.checkpoint_clearance_m - 0.5:
            out.append(f"obstacle {i} is {gap.min():.0f} m from checkpoint {int(gap.argmin()) + 1}'s sphere")
        ds = ob.distance_m(starts)
        if ds.min() < op.start_clearance_m - 0.5:
            out.append(f"obstacle {i} is {ds.min():.0f} m from UAV {int(ds.argmin())}'s start")
    tables = [o.model_dump() for o in scn.obstacles]
    for i in range(len(tables)):
        for j in range(i):
            ci, cj = np.asarray(tables[i]["center_ned_m"][:2]), np.asarray(tables[j]["center_ned_m"][:2])
            gap = float(np.hypot(*(ci - cj))) - _footprint_radius(tables[i]) - _footprint_radius(tables[j])
            if gap < op.min_gap_m - 0.5:
                out.append(f"obstacles {j} and {i} leave a {gap:.0f} m gap, less than {op.min_gap_m:g} m")
    return out


def course_toml(scn: Scenario, comment: str = "") -> str:
    """The scenario file text of a (generated) 3D scenario; loading it gives the same scenario."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)  # the shortest text that reads back as the same float
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r}")

    def table(name: str, d: dict[str, Any], lines: list[str]) -> None:
        plain = {k: v for k, v in d.items() if not isinstance(v, dict) and not _is_tables(v)}
        lines.append(f"[{name}]" if not name.startswith("[") else name)
        lines += [f"{k} = {val(v)}" for k, v in plain.items() if v is not None]
        lines.append("")
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{name.strip('[]')}.{k}", v, lines)
            elif _is_tables(v):
                for item in v:
                    table(f"[[{name.strip('[]')}.{k}]]", item, lines)

    data = scn.model_dump(exclude_none=True)
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    lines += [f"{k} = {val(data[k])}" for k in ("name", "description", "seed")] + [""]
    for key in ("origin", "world", "ground", "fleet", "course", "wind", "timing", "sensors"):
        table(key, data[key], lines)
    for ob in data["obstacles"]:
        table("[[obstacles]]", ob, lines)
    return "\n".join(lines).rstrip() + "\n"


def _is_tables(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def shipped_course_path(directory: str | Path, seed: int) -> Path:
    """Where the shipped test course of a seed lives: DIR/test_NN.toml."""
    return Path(directory) / f"test_{seed:02d}.toml"


def write_test_courses(directory: str | Path, seeds: tuple[int, ...] = TEST_SEEDS) -> list[Path]:
    """Write the test courses of ``seeds`` (all below HELDOUT_SEED_LIMIT) as scenario files; returns their paths."""
    out = []
    for seed in seeds:
        if not 0 <= seed < HELDOUT_SEED_LIMIT:
            raise CourseGenError(f"test course seeds must be in [0, {HELDOUT_SEED_LIMIT}), got {seed}")
        scn = generate_course(seed).model_copy(update={"name": f"course3d_test_{seed:02d}"})
        blocked = blocked_legs(scn)
        comment = (
            f"Course3D test course: flightsim.course_gen.generate_course({seed}) with the shipped preset and\n"
            f"scenarios/course3d.toml as template; a held-out seed that training never draws. Do not edit by hand\n"
            f"(python -m flightsim.course_gen --write scenarios/course3d_test). {int(blocked.sum())} of "
            f"{blocked.size} straight legs hit an obstacle."
        )
        path = shipped_course_path(directory, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(course_toml(scn, comment))
        out.append(path)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Procedural Course3D courses: write test courses or print statistics")
    ap.add_argument("--write", metavar="DIR", help="write the test courses (TEST_SEEDS) to DIR")
    ap.add_argument("--stats", metavar="N", type=int, default=0, help="print statistics of N training courses")
    args = ap.parse_args(argv)
    if args.write:
        for p in write_test_courses(args.write):
            print(p)
    if args.stats:
        blocked = []
        for k in range(args.stats):
            scn = generate_course(training_seed(k))
            b = blocked_legs(scn)
            blocked.append(b.mean())
            print(f"{scn.name}: {len(scn.course.checkpoints)} checkpoints, {len(scn.obstacles)} obstacles, "
                  f"{int(b.sum())}/{b.size} legs blocked, severity {scn.wind.turbulence_severity}")  # fmt: skip
        mean, lo, hi = np.mean(blocked), np.min(blocked), np.max(blocked)
        print(f"blocked-leg fraction: mean {mean:.3f}, min {lo:.3f}, max {hi:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
