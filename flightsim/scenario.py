"""Scenario files: the TOML schema, its validation and the loader.

A scenario describes one world (bounds, ground, obstacles), the fleet that flies in it, the course,
the sensors, the wind, the timing and the seed. 3D scenarios use NED positions (north, east, down)
in metres from a geodetic origin; 2D maps (``world.dimension = 2``) use the same file format with
two-value positions (north, east) and may give their obstacles as an occupancy grid.

Every model forbids unknown keys, is immutable once loaded, and documents each field with an
attribute docstring; ``swarm scenario schema`` prints the resulting JSON schema and
``docs/scenarios.md`` explains it. ``load_scenario`` turns every problem into one
:class:`ScenarioError` line naming the file, the key path and what was expected.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flightsim import geometry
from flightsim.models import aircraft_model_names


class ScenarioError(Exception):
    """A scenario file problem: ``FILE: KEY.PATH: what was expected``."""

    def __init__(self, file: str | Path, path: str, message: str) -> None:
        self.file = str(file)
        self.path = path
        self.message = message
        where = f"{self.file}: {path}: " if path else f"{self.file}: "
        super().__init__(where + message)


class _Model(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, strict=True, use_attribute_docstrings=True, validate_default=True
    )


# --- world -----------------------------------------------------------------------------------


class Origin(_Model):
    """Geodetic origin of the local NED frame (WGS-84)."""

    lat_deg: float = Field(ge=-89.0, le=89.0)
    """Latitude of the origin, degrees north."""
    lon_deg: float = Field(ge=-180.0, le=180.0)
    """Longitude of the origin, degrees east."""
    alt_m: float = Field(default=0.0, ge=-400.0, le=8000.0)
    """Height of the origin above the WGS-84 ellipsoid, metres. The local frame's down axis is 0 here."""


class Grid(_Model):
    """2D occupancy grid covering the world bounds; rows run north to south, columns west to east."""

    cell_m: float = Field(gt=0.0)
    """Edge length of one square cell, metres."""
    rows: list[str] = Field(min_length=1)
    """One string per row, northern-most first: '#' is an obstacle cell, '.' free."""

    def occupancy(self) -> np.ndarray:
        """Boolean array (n_rows, n_cols), True where occupied; row 0 is the northern-most."""
        return np.array([[c == "#" for c in row] for row in self.rows], dtype=bool)


class World(_Model):
    """Extent of the world."""

    dimension: Literal[2, 3] = 3
    """2 for planar maps (positions are [north, east]), 3 for full NED worlds."""
    north_m: list[float] = Field(min_length=2, max_length=2)
    """[min, max] north extent of the world, metres from the origin."""
    east_m: list[float] = Field(min_length=2, max_length=2)
    """[min, max] east extent of the world, metres from the origin."""
    ceiling_m: float | None = Field(default=None, gt=0.0)
    """3D only: highest altitude above the origin a UAV may fly, metres."""
    grid: Grid | None = None
    """2D only: obstacles as an occupancy grid spanning the bounds (in addition to any shapes)."""


class Ground(_Model):
    """A flat ground plane (3D worlds)."""

    enabled: bool = True
    """Whether the ground exists as a collision surface and ray target."""
    alt_m: float = 0.0
    """Height of the ground above the origin, metres (the plane is at down = -alt_m)."""


def _rotation_field() -> Any:
    return Field(default=0.0)


class Box(_Model):
    """An oriented box."""

    shape: Literal["box"]
    """Shape tag."""
    center_ned_m: list[float]
    """Centre, NED metres (2 values in a 2D world)."""
    size_m: list[float]
    """Full edge lengths along the box's own x, y, z axes, metres (2 values in a 2D world)."""
    rotation_deg: float | list[float] = _rotation_field()
    """Orientation: a yaw angle, or [roll, pitch, yaw] (Z-Y-X order), degrees."""


class Cylinder(_Model):
    """A capped cylinder whose axis is vertical before rotation (a tower, a pole, a 2D disc)."""

    shape: Literal["cylinder"]
    """Shape tag."""
    center_ned_m: list[float]
    """Centre of the axis, NED metres (2 values in a 2D world)."""
    radius_m: float = Field(gt=0.0)
    """Radius, metres."""
    height_m: float | None = Field(default=None, gt=0.0)
    """Length along the axis, metres (3D worlds only, required there)."""
    rotation_deg: float | list[float] = _rotation_field()
    """Orientation: a yaw angle, or [roll, pitch, yaw] (Z-Y-X order), degrees."""


class Sphere(_Model):
    """A sphere (3D worlds only)."""

    shape: Literal["sphere"]
    """Shape tag."""
    center_ned_m: list[float]
    """Centre, NED metres."""
    radius_m: float = Field(gt=0.0)
    """Radius, metres."""


Obstacle = Annotated[Box | Cylinder | Sphere, Field(discriminator="shape")]


# --- fleet and course ------------------------------------------------------------------------


class StartPose(_Model):
    """Where and how one UAV starts."""

    pos_ned_m: list[float]
    """Start position, NED metres (2 values in a 2D world)."""
    heading_deg: float = Field(default=0.0, ge=-360.0, le=360.0)
    """Initial heading, degrees clockwise from north."""


class Spawn(_Model):
    """A rule that places the fleet instead of listing start positions."""

    rule: Literal["line", "grid", "circle"]
    """'line': abreast across the heading; 'grid': rows of ceil(sqrt(N)); 'circle': on a circle."""
    center_ned_m: list[float]
    """Centre of the formation, NED metres (2 values in a 2D world)."""
    spacing_m: float = Field(gt=0.0)
    """Distance between neighbours (line, grid) or circle radius (circle), metres."""
    heading_deg: float = Field(default=0.0, ge=-360.0, le=360.0)
    """Common initial heading, degrees clockwise from north."""


class Fleet(_Model):
    """The swarm."""

    count: int = Field(ge=1, le=500)
    """Number of UAVs."""
    aircraft: str = "aerosonde_uav"
    """Aircraft model: the name of a model bundled in flightsim/models/aircraft."""
    airspeed_m_s: float = Field(default=23.0, gt=0.0, le=100.0)
    """Initial (and in 2D maximum) speed, m/s."""
    min_separation_m: float = Field(default=10.0, ge=0.0)
    """Start positions closer than this are rejected as overlapping, metres."""
    starts: list[StartPose] | None = None
    """Explicit start poses, one per UAV (or use 'spawn')."""
    spawn: Spawn | None = None
    """A placement rule (or use 'starts')."""


class Checkpoint(_Model):
    """A sphere (a disc in 2D) to fly through."""

    pos_ned_m: list[float]
    """Centre, NED metres (2 values in a 2D world)."""
    radius_m: float = Field(gt=0.0)
    """Acceptance radius, metres."""


class Course(_Model):
    """What the fleet flies: ordered checkpoints and a final goal."""

    checkpoints: list[Checkpoint] = Field(default_factory=list)
    """Ordered intermediate checkpoints shared by every UAV (may be empty)."""
    goal: Checkpoint | None = None
    """The final goal shared by every UAV (or give 'goals')."""
    goals: list[Checkpoint] | None = None
    """Per-UAV final goals, one per UAV, as the 2D maps use (or give 'goal')."""
    checkpoint_timeout_s: float = Field(default=120.0, gt=0.0)
    """A UAV that takes longer than this between checkpoints times out, seconds."""
    layer_spacing_m: float = Field(default=0.0, ge=0.0)
    """3D only: altitude layers. UAV i of the fleet aims at each checkpoint's and goal's centre raised
    by ((fleet.count - 1) / 2 - i) * this, metres, so UAVs flying one policy do not all converge on one
    point (rays barely see a 3 m airframe). A UAV reaches a target by passing within its radius of its
    own layer's point; the layers must fit inside the smallest radius, so that point lies inside the
    checkpoint's sphere. 0: every UAV flies to the centre."""


# --- sensors, wind, timing -------------------------------------------------------------------


class Rays(_Model):
    """Range rays cast from the UAV's nose (default: the paper's 15 rays, 3 planes x 5)."""

    planes_deg: list[float] = Field(default_factory=lambda: [0.0, 30.0, -30.0], min_length=1)
    """Elevation of each ray plane above the body x-y plane, degrees (level, up, down)."""
    per_plane: int = Field(default=5, ge=1, le=64)
    """Rays per plane, spread evenly over [-half_angle_deg, +half_angle_deg] in azimuth."""
    half_angle_deg: float = Field(default=70.0, ge=0.0, le=180.0)
    """Azimuth of the outermost rays either side of the nose, degrees."""
    range_m: float = Field(default=250.0, gt=0.0)
    """Maximum range; a ray that hits nothing reports this, metres."""


class Gps(_Model):
    """GNSS receiver."""

    rate_hz: float = Field(default=10.0, gt=0.0)
    """Fix rate, Hz."""
    pos_noise_h_m: float = Field(default=0.8, ge=0.0)
    """Horizontal position noise (1 sigma per axis), metres."""
    pos_noise_v_m: float = Field(default=1.5, ge=0.0)
    """Vertical position noise (1 sigma), metres."""
    vel_noise_m_s: float = Field(default=0.1, ge=0.0)
    """Velocity noise (1 sigma per axis), m/s."""
    latency_s: float = Field(default=0.1, ge=0.0, le=2.0)
    """Age of a fix when it is delivered, seconds."""


class Imu(_Model):
    """Gyroscope and accelerometer."""

    gyro_noise_rad_s: float = Field(default=0.003, ge=0.0)
    """Gyro white noise (1 sigma per axis per sample), rad/s."""
    gyro_bias_rad_s: float = Field(default=0.002, ge=0.0)
    """Gyro turn-on bias (1 sigma per axis, constant per run), rad/s."""
    accel_noise_m_s2: float = Field(default=0.05, ge=0.0)
    """Accelerometer white noise (1 sigma per axis per sample), m/s^2."""
    accel_bias_m_s2: float = Field(default=0.05, ge=0.0)
    """Accelerometer turn-on bias (1 sigma per axis, constant per run), m/s^2."""


class Baro(_Model):
    """Barometric altimeter."""

    rate_hz: float = Field(default=20.0, gt=0.0)
    """Sample rate, Hz."""
    noise_m: float = Field(default=0.3, ge=0.0)
    """Altitude noise (1 sigma), metres."""
    bias_m: float = Field(default=0.5, ge=0.0)
    """Altitude turn-on bias (1 sigma, constant per run), metres."""


class Airspeed(_Model):
    """Pitot airspeed sensor."""

    rate_hz: float = Field(default=20.0, gt=0.0)
    """Sample rate, Hz."""
    noise_m_s: float = Field(default=0.3, ge=0.0)
    """Airspeed noise (1 sigma), m/s."""


class Sensors(_Model):
    """The sensors every UAV carries."""

    rays: Rays = Field(default_factory=Rays)
    """Range-ray layout."""
    gps: Gps = Field(default_factory=Gps)
    """GNSS receiver."""
    imu: Imu = Field(default_factory=Imu)
    """Inertial measurement unit."""
    baro: Baro = Field(default_factory=Baro)
    """Barometer."""
    airspeed: Airspeed = Field(default_factory=Airspeed)
    """Airspeed sensor."""


class Wind(_Model):
    """Wind, applied through JSBSim's own atmosphere model."""

    mean_ned_m_s: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3)
    """Steady wind velocity (the direction the air moves towards), NED m/s."""
    turbulence_severity: int = Field(default=0, ge=0, le=7)
    """MIL-F-8785C / MIL-HDBK-1797 turbulence severity level: 0 none, 1-7 increasing."""
    turbulence_wind_20ft_m_s: float = Field(default=0.0, ge=0.0, le=50.0)
    """Wind speed at 20 ft that scales low-altitude turbulence, m/s."""


class Timing(_Model):
    """Simulation rates and limits."""

    physics_hz: float = Field(default=120.0, ge=10.0, le=2000.0)
    """Physics (JSBSim) step rate, Hz."""
    control_hz: float = Field(default=10.0, gt=0.0, le=500.0)
    """Control / RL decision rate, Hz; must divide physics_hz."""
    episode_limit_s: float = Field(default=600.0, gt=0.0)
    """Episode time limit, seconds."""


class Scenario(_Model):
    """A complete scenario file."""

    name: str = Field(min_length=1)
    """Short identifier, used in run folder names."""
    description: str = ""
    """Free text."""
    seed: int = Field(default=0, ge=0)
    """Seed for every random draw in the scenario (noise, spawn jitter, turbulence)."""
    origin: Origin
    """Geodetic origin of the local NED frame."""
    world: World
    """World extent."""
    ground: Ground = Field(default_factory=Ground)
    """The ground plane (3D)."""
    obstacles: list[Obstacle] = Field(default_factory=list)
    """Static obstacles."""
    fleet: Fleet
    """The swarm."""
    course: Course
    """Checkpoints and goals."""
    sensors: Sensors = Field(default_factory=Sensors)
    """Sensor models."""
    wind: Wind = Field(default_factory=Wind)
    """Wind."""
    timing: Timing = Field(default_factory=Timing)
    """Rates and limits."""

    @property
    def dim(self) -> int:
        """Number of position components (2 or 3)."""
        return self.world.dimension


# --- resolved geometry -----------------------------------------------------------------------


@dataclass(frozen=True)
class ResolvedObstacle:
    """An obstacle in full 3D NED form: 2D obstacles become tall prisms through the plane."""

    shape: str
    center_ned_m: np.ndarray
    """(3,) centre, NED metres."""
    rot_ned_body: np.ndarray
    """(3, 3) rotation from the shape's frame to NED."""
    size_m: np.ndarray | None = None
    """(3,) box edge lengths, metres."""
    radius_m: float = 0.0
    height_m: float = 0.0

    def contains(self, points_ned_m: np.ndarray) -> np.ndarray:
        """True where points (..., 3) are inside."""
        if self.shape == "box":
            assert self.size_m is not None
            return geometry.inside_box(points_ned_m, self.center_ned_m, self.size_m, self.rot_ned_body)
        if self.shape == "cylinder":
            return geometry.inside_cylinder(
                points_ned_m, self.center_ned_m, self.radius_m, self.height_m, self.rot_ned_body
            )
        return geometry.inside_sphere(points_ned_m, self.center_ned_m, self.radius_m)

    def distance_m(self, points_ned_m: np.ndarray) -> np.ndarray:
        """(...,) distance from points (..., 3), NED metres, to the surface (0 inside), metres."""
        if self.shape == "box":
            assert self.size_m is not None
            return geometry.distance_box(points_ned_m, self.center_ned_m, self.size_m, self.rot_ned_body)
        if self.shape == "cylinder":
            return geometry.distance_cylinder(
                points_ned_m, self.center_ned_m, self.radius_m, self.height_m, self.rot_ned_body
            )
        return geometry.distance_sphere(points_ned_m, self.center_ned_m, self.radius_m)


# a 2D obstacle is extruded this far either side of the plane (down = 0)
_PLANAR_HEIGHT_M = 1000.0


def _angles(rotation_deg: float | list[float]) -> tuple[float, float, float]:
    if isinstance(rotation_deg, list):
        if len(rotation_deg) == 1:
            return 0.0, 0.0, math.radians(rotation_deg[0])
        r, p, y = (math.radians(a) for a in rotation_deg)
        return r, p, y
    return 0.0, 0.0, math.radians(rotation_deg)


def to3(v: list[float] | np.ndarray) -> np.ndarray:
    """A 2- or 3-value position as (3,) NED (a 2D position lies in the plane down = 0)."""
    a = np.asarray(v, dtype=float)
    return a if a.shape == (3,) else np.array([a[0], a[1], 0.0])


def resolve_obstacle(ob: Box | Cylinder | Sphere, planar: bool = False) -> ResolvedObstacle:
    """One obstacle shape as a :class:`ResolvedObstacle`; planar: a 2D world's shape, extruded."""
    rot = geometry.rotation_ned_from_body(*_angles(getattr(ob, "rotation_deg", 0.0)))
    c = to3(ob.center_ned_m)
    if isinstance(ob, Box):
        size = np.array([*ob.size_m, _PLANAR_HEIGHT_M]) if planar else np.asarray(ob.size_m, float)
        return ResolvedObstacle("box", c, rot, size_m=size)
    if isinstance(ob, Cylinder):
        h = _PLANAR_HEIGHT_M if planar else float(ob.height_m or 0.0)
        return ResolvedObstacle("cylinder", c, rot, radius_m=ob.radius_m, height_m=h)
    return ResolvedObstacle("sphere", c, np.eye(3), radius_m=ob.radius_m)


def resolve_obstacles(scn: Scenario) -> list[ResolvedObstacle]:
    """Every obstacle (shapes and grid cells) as :class:`ResolvedObstacle` in 3D NED."""
    out = [resolve_obstacle(ob, scn.dim == 2) for ob in scn.obstacles]
    grid = scn.world.grid
    if grid is not None:
        occ = grid.occupancy()
        n_max, e_min = scn.world.north_m[1], scn.world.east_m[0]
        for r, col in zip(*np.nonzero(occ), strict=True):
            c = np.array([n_max - (r + 0.5) * grid.cell_m, e_min + (col + 0.5) * grid.cell_m, 0.0])
            size = np.array([grid.cell_m, grid.cell_m, _PLANAR_HEIGHT_M])
            out.append(ResolvedObstacle("box", c, np.eye(3), size_m=size))
    return out


def start_poses(scn: Scenario) -> list[StartPose]:
    """The fleet's start poses, one per UAV, from 'starts' or the 'spawn' rule."""
    fleet = scn.fleet
    if fleet.starts is not None:
        return list(fleet.starts)
    spawn = fleet.spawn
    assert spawn is not None
    n = fleet.count
    c = np.asarray(spawn.center_ned_m, dtype=float)
    hdg = math.radians(spawn.heading_deg)
    fwd = np.array([math.cos(hdg), math.sin(hdg)])
    right = np.array([-math.sin(hdg), math.cos(hdg)])
    offsets: list[np.ndarray] = []
    if spawn.rule == "line":
        offsets = [right * spawn.spacing_m * (i - (n - 1) / 2) for i in range(n)]
    elif spawn.rule == "grid":
        cols = math.ceil(math.sqrt(n))
        rows = math.ceil(n / cols)
        for i in range(n):
            r, k = divmod(i, cols)
            offsets.append(
                right * spawn.spacing_m * (k - (cols - 1) / 2) - fwd * spawn.spacing_m * (r - (rows - 1) / 2)
            )
    else:
        for i in range(n):
            a = 2 * math.pi * i / n
            offsets.append(spawn.spacing_m * np.array([math.cos(a), math.sin(a)]))
    poses = []
    for off in offsets:
        p = c.copy()
        p[:2] += off
        poses.append(StartPose(pos_ned_m=[float(x) for x in p], heading_deg=spawn.heading_deg))
    return poses


def layer_offsets_m(scn: Scenario) -> NDArray[np.float64]:
    """(fleet.count,) NED down-offset of each UAV's aim points (course.layer_spacing_m), metres."""
    n = scn.fleet.count
    return np.asarray((np.arange(n) - (n - 1) / 2.0) * scn.course.layer_spacing_m, dtype=np.float64)


def aim_points_ned_m(scn: Scenario) -> NDArray[np.float64]:
    """(fleet.count, K + 1, 3): where UAV i aims for each of the K checkpoints and its goal, NED metres.

    The centres, shifted by each UAV's altitude layer (:func:`layer_offsets_m`); reaching is judged
    against these points with the checkpoints' radii.
    """
    g = goals(scn)
    cps = [to3(c.pos_ned_m) for c in scn.course.checkpoints]
    pts = np.array([[*cps, to3(gi.pos_ned_m)] for gi in g], dtype=float).reshape(len(g), len(cps) + 1, 3)
    pts[:, :, 2] += layer_offsets_m(scn)[:, None]
    return pts


def goals(scn: Scenario) -> list[Checkpoint]:
    """The final goal of each UAV (one per UAV)."""
    if scn.course.goals is not None:
        return list(scn.course.goals)
    assert scn.course.goal is not None
    return [scn.course.goal] * scn.fleet.count


def coverage(scn: Scenario, samples: int = 200) -> float:
    """Fraction of the world's ground area covered by obstacle footprints, in [0, 1].

    Exact for grid-only 2D maps; otherwise estimated on a samples x samples raster (and, in 3D,
    at 12 heights between the ground and the ceiling or the obstacles' top).
    """
    w = scn.world
    obstacles = resolve_obstacles(scn)
    if not obstacles:
        return 0.0
    if w.grid is not None and not scn.obstacles:
        return float(w.grid.occupancy().mean())
    n = np.linspace(w.north_m[0], w.north_m[1], samples + 1)
    e = np.linspace(w.east_m[0], w.east_m[1], samples + 1)
    n = 0.5 * (n[1:] + n[:-1])
    e = 0.5 * (e[1:] + e[:-1])
    nn, ee = np.meshgrid(n, e, indexing="ij")
    if scn.dim == 2:
        downs = [0.0]
    else:
        top = w.ceiling_m if w.ceiling_m is not None else 500.0
        downs = list(-np.linspace(scn.ground.alt_m, top, 12))
    covered = np.zeros(nn.shape, dtype=bool)
    for d in downs:
        pts = np.stack([nn, ee, np.full_like(nn, d)], axis=-1)
        for ob in obstacles:
            covered |= ob.contains(pts)
    return float(covered.mean())


# --- loading and checks ----------------------------------------------------------------------


def _fmt_path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("box", "cylinder", "sphere") and out.startswith("obstacles"):
            continue  # pydantic adds the union tag to the location; the user never wrote it
        else:
            out += ("." if out else "") + str(part)
    return out


def _model_at(loc: tuple[int | str, ...], data: Any) -> type[BaseModel] | None:
    """The model class that owns the last key of loc, to suggest known keys."""
    model: Any = Scenario
    node: Any = data
    for part in loc[:-1]:
        if isinstance(part, int):
            node = node[part] if isinstance(node, list) and part < len(node) else None
            continue
        if model is Scenario and part == "obstacles":
            model = "obstacles"
        elif model == "obstacles" and part in ("box", "cylinder", "sphere"):
            model = {"box": Box, "cylinder": Cylinder, "sphere": Sphere}[part]
            continue
        elif isinstance(model, type) and issubclass(model, BaseModel) and part in model.model_fields:
            ann = model.model_fields[part].annotation
            model = _first_model(ann)
        else:
            return None
        node = node.get(part) if isinstance(node, dict) else None
    return model if isinstance(model, type) else None


def _first_model(ann: Any) -> Any:
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in getattr(ann, "__args__", ()) or ():
        m = _first_model(arg)
        if m is not None:
            return m
    return None


def _describe(err: dict[str, Any], data: Any) -> str:
    kind = err["type"]
    got = err.get("input")
    if kind == "missing":
        return "missing required key"
    if kind == "extra_forbidden":
        model = _model_at(tuple(err["loc"]), data)
        key = str(err["loc"][-1])
        if model is not None:
            known = sorted(model.model_fields)
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            return f"unknown key{hint}; expected one of: {', '.join(known)}"
        return "unknown key"
    if kind == "union_tag_invalid":
        return f"unknown shape {err['ctx'].get('tag')!r}; expected one of: box, cylinder, sphere"
    if kind == "union_tag_not_found":
        return "missing key 'shape'; expected one of: box, cylinder, sphere"
    msg = str(err["msg"]).replace("Input should be", "expected").replace("Value should", "expected")
    if msg.startswith("List should"):
        msg = "expected a list" + msg[len("List should") :].replace(" have", " with", 1)
    return f"{msg}, got {got!r}" if not isinstance(got, dict) else msg


def _check_vec(path: str, v: list[float], dim: int) -> None:
    if len(v) != dim:
        raise _Fail(path, f"expected {dim} values for a {dim}D world, got {len(v)}")
    if not all(math.isfinite(x) for x in v):
        raise _Fail(path, f"expected finite numbers, got {v!r}")


class _Fail(Exception):
    def __init__(self, path: str, message: str) -> None:
        self.path, self.message = path, message
        super().__init__(f"{path}: {message}")


def _inside_any(p3: np.ndarray, obstacles: list[ResolvedObstacle]) -> int | None:
    for i, ob in enumerate(obstacles):
        if bool(ob.contains(p3)):
            return i
    return None


def _in_bounds(scn: Scenario, v: list[float]) -> bool:
    w = scn.world
    ok = w.north_m[0] <= v[0] <= w.north_m[1] and w.east_m[0] <= v[1] <= w.east_m[1]
    if scn.dim == 3:
        alt = -v[2]
        ok = ok and (not scn.ground.enabled or alt >= scn.ground.alt_m)
        ok = ok and (w.ceiling_m is None or alt <= w.ceiling_m)
    return ok


def _bounds_text(scn: Scenario) -> str:
    w = scn.world
    s = f"north {w.north_m}, east {w.east_m}"
    if scn.dim == 3:
        s += f", altitude [{scn.ground.alt_m if scn.ground.enabled else '-inf'}, {w.ceiling_m or 'inf'}]"
    return s


def _semantic_checks(scn: Scenario) -> None:
    dim = scn.dim
    w = scn.world
    for key, rng in (("world.north_m", w.north_m), ("world.east_m", w.east_m)):
        if not rng[0] < rng[1]:
            raise _Fail(key, f"expected [min, max] with min < max, got {rng!r}")
    if dim == 2:
        if w.ceiling_m is not None:
            raise _Fail("world.ceiling_m", "only allowed in a 3D world (world.dimension = 3)")
    elif w.grid is not None:
        raise _Fail("world.grid", "only allowed in a 2D world (world.dimension = 2)")
    if w.ceiling_m is not None and scn.ground.enabled and w.ceiling_m <= scn.ground.alt_m:
        raise _Fail("world.ceiling_m", f"expected a ceiling above the ground ({scn.ground.alt_m} m)")
    if w.grid is not None:
        g = w.grid
        width = len(g.rows[0])
        for i, row in enumerate(g.rows):
            if len(row) != width:
                raise _Fail(f"world.grid.rows[{i}]", f"expected {width} cells like row 0, got {len(row)}")
            bad = set(row) - {"#", "."}
            if bad:
                raise _Fail(f"world.grid.rows[{i}]", f"expected only '#' and '.', got {sorted(bad)!r}")
        span_n = (w.north_m[1] - w.north_m[0]) / g.cell_m
        span_e = (w.east_m[1] - w.east_m[0]) / g.cell_m
        if not (math.isclose(span_n, len(g.rows)) and math.isclose(span_e, width)):
            raise _Fail(
                "world.grid",
                f"expected {span_n:g} rows x {span_e:g} columns to span the world bounds, got {len(g.rows)} x {width}",
            )

    for i, ob in enumerate(scn.obstacles):
        base = f"obstacles[{i}]"
        _check_vec(f"{base}.center_ned_m", ob.center_ned_m, dim)
        if isinstance(ob, Sphere) and dim == 2:
            raise _Fail(f"{base}.shape", "a sphere is not allowed in a 2D world; use a cylinder (a disc)")
        if isinstance(ob, Box):
            _check_vec(f"{base}.size_m", ob.size_m, dim)
            if min(ob.size_m) <= 0:
                raise _Fail(f"{base}.size_m", f"expected positive edge lengths, got {ob.size_m!r}")
        if isinstance(ob, Cylinder):
            if dim == 3 and ob.height_m is None:
                raise _Fail(f"{base}.height_m", "missing required key (3D cylinders need a height)")
            if dim == 2 and ob.height_m is not None:
                raise _Fail(f"{base}.height_m", "only allowed in a 3D world")
        rot = getattr(ob, "rotation_deg", 0.0)
        if isinstance(rot, list) and len(rot) != (1 if dim == 2 else 3) and not (dim == 3 and len(rot) == 1):
            want = "a yaw angle" if dim == 2 else "a yaw angle or [roll, pitch, yaw]"
            raise _Fail(f"{base}.rotation_deg", f"expected {want}, got {rot!r}")

    obstacles = resolve_obstacles(scn)
    fleet = scn.fleet
    if fleet.aircraft not in aircraft_model_names():
        raise _Fail(
            "fleet.aircraft",
            f"unknown aircraft model {fleet.aircraft!r}; bundled: {', '.join(aircraft_model_names())}",
        )
    if (fleet.starts is None) == (fleet.spawn is None):
        raise _Fail("fleet", "expected exactly one of 'starts' or 'spawn'")
    if fleet.starts is not None:
        if len(fleet.starts) != fleet.count:
            raise _Fail("fleet.starts", f"expected {fleet.count} start poses (fleet.count), got {len(fleet.starts)}")
        for i, s in enumerate(fleet.starts):
            _check_vec(f"fleet.starts[{i}].pos_ned_m", s.pos_ned_m, dim)
        where = "fleet.starts[{}].pos_ned_m"
    else:
        assert fleet.spawn is not None
        _check_vec("fleet.spawn.center_ned_m", fleet.spawn.center_ned_m, dim)
        where = "fleet.spawn (UAV {})"
    poses = start_poses(scn)
    pts = np.array([to3(p.pos_ned_m) for p in poses])
    for i, p in enumerate(poses):
        if not _in_bounds(scn, p.pos_ned_m):
            raise _Fail(where.format(i), f"start {p.pos_ned_m} is outside the world ({_bounds_text(scn)})")
        hit = _inside_any(pts[i], obstacles)
        if hit is not None:
            raise _Fail(where.format(i), f"start {p.pos_ned_m} is inside obstacle {_ob_name(scn, hit)}")
    if len(pts) > 1:
        d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
        np.fill_diagonal(d, np.inf)
        ii, jj = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[ii, jj] < max(fleet.min_separation_m, 1e-9):
            a, b = sorted((int(ii), int(jj)))
            raise _Fail(
                where.format(b),
                f"start overlaps UAV {a}: {d[ii, jj]:.2f} m apart, expected at least "
                f"{fleet.min_separation_m:g} m (fleet.min_separation_m)",
            )

    course = scn.course
    if (course.goal is None) == (course.goals is None):
        raise _Fail("course", "expected exactly one of 'goal' or 'goals'")
    if course.goals is not None and len(course.goals) != fleet.count:
        raise _Fail("course.goals", f"expected {fleet.count} goals (fleet.count), got {len(course.goals)}")
    points: list[tuple[str, Checkpoint]] = [(f"course.checkpoints[{i}]", c) for i, c in enumerate(course.checkpoints)]
    if course.goal is not None:
        points.append(("course.goal", course.goal))
    points += [(f"course.goals[{i}]", g) for i, g in enumerate(course.goals or [])]
    for path, cp in points:
        _check_vec(f"{path}.pos_ned_m", cp.pos_ned_m, dim)
        if not _in_bounds(scn, cp.pos_ned_m):
            raise _Fail(f"{path}.pos_ned_m", f"{cp.pos_ned_m} is outside the world ({_bounds_text(scn)})")
        hit = _inside_any(to3(cp.pos_ned_m), obstacles)
        if hit is not None:
            raise _Fail(f"{path}.pos_ned_m", f"{cp.pos_ned_m} is inside obstacle {_ob_name(scn, hit)}")
    if course.layer_spacing_m > 0.0:
        if dim != 3:
            raise _Fail("course.layer_spacing_m", "altitude layers need a 3D world (world.dimension = 3)")
        half = (fleet.count - 1) / 2.0 * course.layer_spacing_m
        r_min = min(cp.radius_m for _, cp in points)
        if half >= r_min:
            raise _Fail(
                "course.layer_spacing_m",
                f"the layers of {fleet.count} UAVs span +-{half:g} m, expected less than the smallest "
                f"checkpoint radius ({r_min:g} m)",
            )
        for i, off in enumerate(layer_offsets_m(scn)):
            for path, cp in points:
                p = to3(cp.pos_ned_m) + np.array([0.0, 0.0, off])
                if not _in_bounds(scn, list(p)) or _inside_any(p, obstacles) is not None:
                    raise _Fail(
                        "course.layer_spacing_m",
                        f"UAV {i}'s layer of {path} ({-off:+g} m) is outside the world or inside an obstacle",
                    )

    t = scn.timing
    ratio = t.physics_hz / t.control_hz
    if t.control_hz > t.physics_hz or not math.isclose(ratio, round(ratio)):
        raise _Fail(
            "timing.control_hz",
            f"expected a rate that divides physics_hz ({t.physics_hz:g} Hz), got {t.control_hz:g} Hz",
        )
    if scn.dim == 3 and len(scn.sensors.rays.planes_deg) * scn.sensors.rays.per_plane == 0:
        raise _Fail("sensors.rays", "expected at least one ray")


def _ob_name(scn: Scenario, index: int) -> str:
    if index < len(scn.obstacles):
        return f"obstacles[{index}] ({scn.obstacles[index].shape})"
    return "world.grid cell"


def parse_scenario(data: dict[str, Any], file: str | Path = "<scenario>") -> Scenario:
    """Validate an already-parsed TOML table; raises :class:`ScenarioError`."""
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as exc:
        errs = exc.errors()
        first = errs[0]
        more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
        raise ScenarioError(file, _fmt_path(tuple(first["loc"])), _describe(dict(first), data) + more) from None
    try:
        _semantic_checks(scn)
    except _Fail as fail:
        raise ScenarioError(file, fail.path, fail.message) from None
    return scn


def apply_overrides(
    data: dict[str, Any], assignments: Sequence[str], file: str | Path = "<scenario>"
) -> dict[str, Any]:
    """A copy of a parsed scenario table with ``KEY.PATH=VALUE`` assignments applied (before validation).

    KEY.PATH names a table entry with dots (``wind.turbulence_severity``; a list element by its
    index from 0: ``obstacles.3.radius_m``); VALUE is a TOML value (``4``, ``2.5``, ``true``,
    ``[1.0, 2.0, -100.0]``, ``"text"``; a bare word is a string). Tables the file leaves out are
    created (validation then says whether the names are known); a list element must exist. Raises
    :class:`ScenarioError` naming the assignment.
    """
    out = copy.deepcopy(data)
    for text in assignments:
        key, sep, raw = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(file, "", f"override {text!r}: expected KEY.PATH=VALUE")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        *parents, last = key.split(".")
        node: Any = out
        for i, part in enumerate(parents):
            node = _override_child(node, part, ".".join(parents[: i + 1]), file, text)
        if isinstance(node, list):
            _override_child(node, last, key, file, text)
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ScenarioError(file, key, f"override {text!r}: {'.'.join(parents)!r} is not a table")
    return out


def _override_child(node: Any, part: str, where: str, file: str | Path, text: str) -> Any:
    """The entry ``part`` of a table (created when missing) or list on an override's path, or a ScenarioError."""
    if isinstance(node, dict):
        return node.setdefault(part, {})  # a table the file leaves out (validation checks the name)
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise ScenarioError(file, where, f"override {text!r}: expected an index 0..{len(node) - 1}")
        return node[int(part)]
    raise ScenarioError(file, where, f"override {text!r}: {where!r} is not a table")


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read and validate a scenario TOML file, with :func:`apply_overrides` assignments (KEY.PATH=VALUE)
    applied first; raises :class:`ScenarioError` with one clear line."""
    p = Path(path)
    if not p.exists():
        raise ScenarioError(p, "", "no such file")
    if p.is_dir():
        raise ScenarioError(p, "", "is a directory, expected a scenario .toml file")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(p, "", f"not a UTF-8 text file (byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(p, "", f"cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(p, "", f"not valid TOML: {exc}") from None
    if overrides:
        data = apply_overrides(data, overrides, p)
    return parse_scenario(data, p)
