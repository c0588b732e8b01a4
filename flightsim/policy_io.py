"""What a path-planning policy sees and what its actions mean: the observation builder and the
command -> attitude-setpoint mapping of the paper's 3D task (section 4.1.2).

Shared unchanged by the Course3D environment (fed from flightsim truth and rays) and the MAVLink
policy autopilot (fed from telemetry and DISTANCE_SENSOR readings), so a policy trained in the fast
path flies the same over MAVLink. Numpy only: no gymnasium, torch or MAVLink here.

Observation (per UAV, ``9 + 3 R`` values, 54 for the paper's R = 15 rays), in the *observation
frame* (see :class:`ObservationConfig`), each component scaled and clipped to ``[-clip, clip]``:

====== ================= ===========================================================================
index  name              meaning
====== ================= ===========================================================================
0-2    vel_{x,y,z}       ground velocity / velocity_scale_m_s
3-5    cp_rel_{x,y,z}    (next checkpoint - UAV position) / rel_pos_scale_m
6-8    cp_dir_{x,y,z}    unit vector from the UAV to the next checkpoint (zeros when on top of it)
9-...  ray{k}_{x,y,z}    ray k's hit vector (origin to hit, or to the ray's end) / ray_range_m
...    nbr{i}_...        with ``traffic_slots = K > 0`` (not in the paper): K slots of 7 for the K
                         nearest other aircraft within ``traffic_range_m`` (traffic, as ADS-B In
                         reports it), nearest first: ``nbr{i}_{x,y,z}`` its position minus ours /
                         traffic_range_m, ``nbr{i}_{vx,vy,vz}`` its ground velocity minus ours /
                         (2 velocity_scale_m_s), ``nbr{i}_seen`` 1 (an empty slot is all 0)
====== ================= ===========================================================================

Traffic. The 15 rays rarely see another UAV (an airframe box of ~3 m between rays 35 deg apart), so
a policy of the paper's observation is blind to the swarm until a collision; most of the shipped
Course3D policies' collisions are mid-air pairs. The traffic slots give the policy what the
scripted avoidance pilot flies around (:mod:`flightsim.avoidance`) and what a PX4 vehicle's ADS-B
In receiver forwards (ADSB_VEHICLE, :mod:`autopilot.traffic`).

Frame choice. The default ``"heading"`` frame has x along the nose projected on the horizontal
plane, y to the right (horizontal), z down: NED turned by the yaw angle only. Compared with NED it
makes the observation independent of where on the map and in which direction a leg is flown (the
policy learns one 'checkpoint 30 deg to the right and a little above' for every leg). Compared with
the body frame it keeps gravity's direction fixed, which is the frame the actions act in (yaw-rate
turns about the vertical, pitch up/down); in the body frame a checkpoint level and to the side shows
up 'below' in a 45 deg bank, and the ray vectors, fixed in the body, would carry their distances
only. In the heading frame the rays also encode roll and pitch (a ray that hits nothing points along
its attitude-rotated direction) and the velocity's z is the climb rate, so the 54 values contain the
attitude without adding it. In wings-level, zero-pitch flight the two frames coincide. ``"body"``
(x forward, y right wing, z down) is available for comparison.

Actions. Two components, yaw and pitch commands, each in [-1, 1] (continuous) or {-1, 0, +1}
(discrete, as the paper's left/keep/right and down/keep/up). :class:`AttitudeCommander` turns them
into an :class:`AttitudeSetpoints`: a yaw-rate command whose coordinated-turn bank
``roll = atan(V * yaw_rate / g)`` is the roll setpoint, and an integrated pitch target. A full
yaw command is scaled to the airframe's bank limit (``yaw_rate = g tan(bank_limit) / V``, below the
paper's 100 deg/s cap), so continuous commands stay proportional instead of saturating the bank at
a quarter of the stick; a full pitch command moves the pitch target at ``pitch_rate_deg_s``
(also capped at 100 deg/s) within +-``pitch_limit_deg``. The setpoints drive
:class:`flightsim.control.AttitudeSpeedHold` in flightsim and map directly onto MAVLink
SET_ATTITUDE_TARGET (:meth:`AttitudeSetpoints.quaternion_wxyz`, :meth:`AttitudeSetpoints.body_rates_rad_s`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightsim.constants import G_M_S2
from flightsim.geometry import rotations_ned_from_body

FloatArray = NDArray[np.float64]
ObsFrame = Literal["heading", "body"]

"""Standard gravity, m/s^2."""
N_RAYS_PAPER = 15
"""The paper's ray count (3 planes x 5 rays)."""
OBS_DIM_PAPER = 54
"""The paper's observation size: 3 + 3 + 3 + 15 x 3."""
ACTION_NAMES = ("yaw_cmd", "pitch_cmd")
"""Names of the two action components, in order."""


# --- observation -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObservationConfig:
    """Frame and normalisation of the observation (see the module docstring for the layout)."""

    frame: ObsFrame = "heading"
    """'heading': NED turned by the yaw (x nose-forward horizontal, y right, z down); 'body': body axes."""
    velocity_scale_m_s: float = 30.0
    """Velocity divisor, m/s: about the airframe's top speed, so cruise (23 m/s) reads ~0.77."""
    rel_pos_scale_m: float = 500.0
    """Checkpoint-offset divisor, m: a typical leg length (course3d legs are 200-600 m)."""
    ray_range_m: float = 250.0
    """Ray-vector divisor, m: the rays' maximum range (the paper's 250), so every ray vector has norm <= 1."""
    clip: float = 4.0
    """Every scaled component is clipped to [-clip, clip] (bounds of the observation space)."""
    traffic_slots: int = 0
    """K: observe the K nearest other aircraft within traffic_range_m, 7 values each (see the module
    docstring); 0: the paper's observation."""
    traffic_range_m: float = 150.0
    """Range of the traffic slots, m, and their position divisor: 6 s of closing at the Aerosonde's
    cruise speed, head on."""

    def __post_init__(self) -> None:
        if self.frame not in ("heading", "body"):
            raise ValueError(f"frame must be 'heading' or 'body', got {self.frame!r}")
        for name in ("velocity_scale_m_s", "rel_pos_scale_m", "ray_range_m", "clip", "traffic_range_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if isinstance(self.traffic_slots, bool) or not isinstance(self.traffic_slots, int) or self.traffic_slots < 0:
            raise ValueError(f"traffic_slots must be an integer >= 0, got {self.traffic_slots!r}")


TRAFFIC_WIDTH = 7
"""Values per traffic slot: relative position (3), relative velocity (3), seen (1)."""


def obs_dim(n_rays: int = N_RAYS_PAPER, traffic_slots: int = 0) -> int:
    """Length of one UAV's observation for ``n_rays`` rays and K traffic slots (54 for 15 and none)."""
    return 9 + 3 * n_rays + TRAFFIC_WIDTH * traffic_slots


def observation_names(n_rays: int = N_RAYS_PAPER, traffic_slots: int = 0) -> tuple[str, ...]:
    """Names of the ``obs_dim(n_rays, traffic_slots)`` components in order (axes x, y, z of the observation frame)."""
    names = [f"{group}_{axis}" for group in ("vel", "cp_rel", "cp_dir") for axis in "xyz"]
    names += [f"ray{k:02d}_{axis}" for k in range(n_rays) for axis in "xyz"]
    names += [f"nbr{i}_{c}" for i in range(traffic_slots) for c in ("x", "y", "z", "vx", "vy", "vz", "seen")]
    return tuple(names)


def traffic_slots_of(obs_names: Sequence[str]) -> int:
    """K of observation names (a policy's spec): how many ``nbr{i}_seen`` they hold."""
    return sum(1 for x in obs_names if x.startswith("nbr") and x.endswith("_seen"))


def traffic_observation(
    pos_ned_m: ArrayLike,
    vel_ned_m_s: ArrayLike,
    euler_rad: ArrayLike,
    traffic_pos_ned_m: ArrayLike,
    traffic_vel_ned_m_s: ArrayLike,
    config: ObservationConfig,
) -> FloatArray:
    """(M, 7 K) the traffic slots of M UAVs (K = config.traffic_slots), nearest first.

    pos_ned_m, vel_ned_m_s, euler_rad: (M, 3) the UAVs' positions (NED m), ground velocities (NED
    m/s) and roll, pitch, yaw (rad). traffic_pos_ned_m, traffic_vel_ned_m_s: (M, J, 3) the J aircraft
    each UAV knows of, NED m and m/s; NaN rows (and aircraft beyond traffic_range_m) are empty. A slot:
    the aircraft's position minus the UAV's over traffic_range_m, its velocity minus the UAV's over
    twice velocity_scale_m_s, both in the observation frame, then 1; empty slots are all 0. Equal
    distances keep the aircraft's order.
    """
    cfg = config
    k = cfg.traffic_slots
    pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
    m = len(pos)
    out = np.zeros((m, k, TRAFFIC_WIDTH))
    tp = np.asarray(traffic_pos_ned_m, dtype=float).reshape(m, -1, 3)
    if k == 0 or tp.shape[1] == 0:
        return out.reshape(m, k * TRAFFIC_WIDTH)
    tv = np.asarray(traffic_vel_ned_m_s, dtype=float).reshape(m, -1, 3)
    rel = tp - pos[:, None, :]
    with np.errstate(invalid="ignore"):
        d = np.sqrt(np.einsum("mjc,mjc->mj", rel, rel))
        seen = np.isfinite(d) & (d <= cfg.traffic_range_m) & np.isfinite(tv).all(axis=-1)
    order = np.argsort(np.where(seen, d, np.inf), axis=1, kind="stable")[:, :k]  # (M, min(J, K))
    j = order.shape[1]
    rows = np.arange(m)[:, None]
    sel = seen[rows, order]
    r_no = rotation_ned_from_obs(np.asarray(euler_rad, dtype=float).reshape(m, 3), cfg.frame)
    rel_o = np.einsum("mji,mkj->mki", r_no, np.where(sel[..., None], rel[rows, order], 0.0))
    dv = tv[rows, order] - np.asarray(vel_ned_m_s, dtype=float).reshape(m, 1, 3)
    vel_o = np.einsum("mji,mkj->mki", r_no, np.where(sel[..., None], dv, 0.0))
    out[:, :j, 0:3] = rel_o / cfg.traffic_range_m
    out[:, :j, 3:6] = vel_o / (2.0 * cfg.velocity_scale_m_s)
    out[:, :j, 6] = sel
    np.clip(out, -cfg.clip, cfg.clip, out=out)
    return out.reshape(m, k * TRAFFIC_WIDTH)


def rotation_ned_from_obs(euler_rad: ArrayLike, frame: ObsFrame = "heading") -> FloatArray:
    """(..., 3, 3) rotations taking observation-frame vectors to NED, from Euler angles (..., 3) roll, pitch, yaw."""
    e = np.asarray(euler_rad, dtype=float)
    if frame == "body":
        return rotations_ned_from_body(e)
    yaw = e[..., 2]
    zero = np.zeros_like(yaw)
    return rotations_ned_from_body(np.stack([zero, zero, yaw], axis=-1))


def traffic_in_heading_frame(
    pos_ned_m: ArrayLike, euler_rad: ArrayLike, traffic_pos_ned_m: ArrayLike, traffic_vel_ned_m_s: ArrayLike
) -> FloatArray:
    """Other aircraft (traffic, as ADS-B In reports it) relative to each UAV, in its heading frame.

    pos_ned_m: (M, 3) the UAVs' positions, NED m; euler_rad: (M, 3) their roll, pitch, yaw, rad.
    traffic_pos_ned_m, traffic_vel_ned_m_s: (M, K, 3) the K aircraft each UAV knows of, NED m and
    m/s (NaN rows: no aircraft). Returns (M, K, 6): position relative to the UAV, then the
    aircraft's own ground velocity, both in the UAV's heading frame (x the nose's horizontal
    direction, y right, z down; the observation's ``heading`` frame), m and m/s; NaN rows stay NaN.
    """
    r_no = rotation_ned_from_obs(euler_rad, "heading")  # (M, 3, 3); its transpose takes NED to the frame
    rel = np.asarray(traffic_pos_ned_m, dtype=float) - np.asarray(pos_ned_m, dtype=float)[:, None, :]
    vel = np.asarray(traffic_vel_ned_m_s, dtype=float)
    return np.concatenate(
        [np.einsum("mji,mkj->mki", r_no, rel), np.einsum("mji,mkj->mki", r_no, vel)], axis=-1
    )


def rotation_obs_from_body(euler_rad: ArrayLike, frame: ObsFrame = "heading") -> FloatArray:
    """(..., 3, 3) rotations taking body-frame vectors to the observation frame (identity for 'body')."""
    e = np.asarray(euler_rad, dtype=float)
    if frame == "body":
        return np.broadcast_to(np.eye(3), (*e.shape[:-1], 3, 3)).copy()
    roll_pitch = e.copy()
    roll_pitch[..., 2] = 0.0
    return rotations_ned_from_body(roll_pitch)


def ray_directions_body(
    planes_deg: ArrayLike = (0.0, 30.0, -30.0), per_plane: int = 5, half_angle_deg: float = 70.0
) -> FloatArray:
    """(R, 3) unit ray directions in the body frame, plane by plane, each plane left to right.

    The same layout as :meth:`flightsim.rays.RayLayout.make` (defaults: the paper's 15 rays), without
    its collision library, for the policy autopilot to place DISTANCE_SENSOR readings. Elevation is
    positive up, azimuth positive to the right of the nose.
    """
    planes = np.atleast_1d(np.asarray(planes_deg, dtype=float))
    az_one = np.linspace(-half_angle_deg, half_angle_deg, per_plane) if per_plane > 1 else np.zeros(1)
    el = np.radians(np.repeat(planes, per_plane))
    az = np.radians(np.tile(az_one, planes.size))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], axis=-1)
    return np.asarray(dirs / np.linalg.norm(dirs, axis=-1, keepdims=True))


def ray_hits_body_m(distance_m: ArrayLike, dirs_body: ArrayLike) -> FloatArray:
    """Hit vectors (..., R, 3), body frame, metres, from ray distances (..., R) and unit directions (R, 3).

    The form both paths share: flightsim's ``RayHits.distance_m`` with ``RayLayout.dirs_body``, or
    DISTANCE_SENSOR distances with the directions of the sensors' orientations.
    """
    d = np.asarray(distance_m, dtype=float)
    return np.asarray(d[..., None] * np.asarray(dirs_body, dtype=float))


def build_observations(
    vel_ned_m_s: ArrayLike,
    pos_ned_m: ArrayLike,
    euler_rad: ArrayLike,
    checkpoint_ned_m: ArrayLike,
    ray_hit_body_m: ArrayLike,
    config: ObservationConfig | None = None,
    dtype: type[np.floating] = np.float32,
    traffic_pos_ned_m: ArrayLike | None = None,
    traffic_vel_ned_m_s: ArrayLike | None = None,
) -> NDArray[np.floating]:
    """Observations (..., 9 + 3 R + 7 K) for UAVs (...,) from plain inputs.

    vel_ned_m_s: (..., 3) ground velocity, NED m/s. pos_ned_m: (..., 3) position, NED m.
    euler_rad: (..., 3) roll, pitch, yaw, rad (Z-Y-X). checkpoint_ned_m: (..., 3) the next
    checkpoint's centre, NED m. ray_hit_body_m: (..., R, 3) ray hit vectors in the body frame, m
    (see :func:`ray_hits_body_m`). traffic_pos_ned_m, traffic_vel_ned_m_s: (..., J, 3) the aircraft
    each UAV knows of (NaN rows: none), needed when config.traffic_slots = K > 0
    (:func:`traffic_observation`). Returns values scaled and clipped as :class:`ObservationConfig` says.
    """
    cfg = config if config is not None else ObservationConfig()
    if cfg.traffic_slots and (traffic_pos_ned_m is None or traffic_vel_ned_m_s is None):
        raise ValueError(f"{cfg.traffic_slots} traffic slots need the traffic (positions and velocities)")
    vel = np.asarray(vel_ned_m_s, dtype=float)
    rel_ned = np.asarray(checkpoint_ned_m, dtype=float) - np.asarray(pos_ned_m, dtype=float)
    rays = np.asarray(ray_hit_body_m, dtype=float)
    e = np.asarray(euler_rad, dtype=float)
    lead = vel.shape[:-1]
    r_no = rotation_ned_from_obs(e, cfg.frame)  # (..., 3, 3) obs -> NED; its transpose NED -> obs
    vel_o = np.einsum("...ji,...j->...i", r_no, vel)
    rel_o = np.einsum("...ji,...j->...i", r_no, rel_ned)
    dist = np.linalg.norm(rel_o, axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        dir_o = np.where(dist > 1e-9, rel_o / dist, 0.0)
    if cfg.frame == "body":
        rays_o = rays
    else:
        rays_o = np.einsum("...ij,...rj->...ri", rotation_obs_from_body(e, cfg.frame), rays)
    out = np.concatenate(
        [
            vel_o / cfg.velocity_scale_m_s,
            rel_o / cfg.rel_pos_scale_m,
            dir_o,
            rays_o.reshape(*lead, -1) / cfg.ray_range_m,
        ],
        axis=-1,
    )
    np.clip(out, -cfg.clip, cfg.clip, out=out)
    if cfg.traffic_slots:
        m = int(np.prod(lead, dtype=np.int64))
        tp = np.asarray(traffic_pos_ned_m, dtype=float).reshape(m, -1, 3)
        tv = np.asarray(traffic_vel_ned_m_s, dtype=float).reshape(m, -1, 3)
        tr = traffic_observation(np.asarray(pos_ned_m, dtype=float).reshape(m, 3), vel.reshape(m, 3), e.reshape(m, 3),
                                 tp, tv, cfg)  # fmt: skip
        out = np.concatenate([out, tr.reshape(*lead, -1)], axis=-1)
    return out.astype(dtype, copy=False)


# --- actions -> attitude setpoints -------------------------------------------------------------


@dataclass(frozen=True)
class CommandConfig:
    """How (yaw_cmd, pitch_cmd) in [-1, 1] become attitude setpoints (defaults: Aerosonde at 23 m/s)."""

    max_rate_deg_s: float = 100.0
    """Cap on the commanded yaw and pitch rates, deg/s (the paper's angular-velocity limit)."""
    bank_limit_deg: float = 45.0
    """Largest bank angle, deg; a full yaw command banks this much (coordinated turn)."""
    pitch_rate_deg_s: float = 30.0
    """Rate at which a full pitch command moves the pitch target, deg/s (<= max_rate_deg_s)."""
    pitch_limit_deg: float = 45.0
    """The pitch target stays within +-this, deg (the paper's +-45)."""
    pitch_trim_deg: float = 4.4
    """Pitch target after reset, deg: the level-cruise pitch (angle of attack) of the airframe at the
    commanded airspeed, so a zero command flies level (4.4 for the Aerosonde at 23 m/s)."""
    airspeed_cmd_m_s: float = 23.0
    """Commanded true airspeed, m/s (the paper's constant forward thrust becomes a constant speed)."""
    min_airspeed_m_s: float = 10.0
    """Floor on the airspeed used in the coordinated-turn relation, m/s (keeps rates finite when slow)."""
    yaw_lead_limit_deg: float = 30.0
    """How far the integrated yaw target may lead the measured yaw, deg (when the yaw is given)."""
    g_m_s2: float = G_M_S2
    """Gravity, m/s^2."""

    def __post_init__(self) -> None:
        if not 0.0 < self.bank_limit_deg < 90.0:
            raise ValueError(f"bank_limit_deg must be in (0, 90), got {self.bank_limit_deg!r}")
        if not 0.0 < self.pitch_limit_deg < 90.0:
            raise ValueError(f"pitch_limit_deg must be in (0, 90), got {self.pitch_limit_deg!r}")
        if abs(self.pitch_trim_deg) > self.pitch_limit_deg:
            raise ValueError(f"pitch_trim_deg must be within +-pitch_limit_deg, got {self.pitch_trim_deg!r}")
        for name in ("max_rate_deg_s", "pitch_rate_deg_s", "airspeed_cmd_m_s", "min_airspeed_m_s", "g_m_s2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.yaw_lead_limit_deg < 0.0:
            raise ValueError(f"yaw_lead_limit_deg must be >= 0, got {self.yaw_lead_limit_deg!r}")


def discrete_to_command(index: ArrayLike) -> FloatArray:
    """Discrete action indices {0, 1, 2} (any shape) to commands {-1, 0, +1}."""
    i = np.asarray(index)
    if i.size and (i.min() < 0 or i.max() > 2):
        raise ValueError(f"discrete actions must be 0, 1 or 2, got {i!r}")
    return np.asarray(i, dtype=float) - 1.0


def max_yaw_rate_rad_s(airspeed_m_s: ArrayLike, config: CommandConfig) -> FloatArray:
    """Yaw rate of a full yaw command, rad/s: g tan(bank_limit) / V, capped at max_rate_deg_s."""
    v = np.maximum(np.asarray(airspeed_m_s, dtype=float), config.min_airspeed_m_s)
    rate = config.g_m_s2 * math.tan(math.radians(config.bank_limit_deg)) / v
    return np.asarray(np.minimum(rate, math.radians(config.max_rate_deg_s)))


def coordinated_bank_rad(airspeed_m_s: ArrayLike, yaw_rate_rad_s: ArrayLike, g_m_s2: float = G_M_S2) -> FloatArray:
    """Bank angle of a level coordinated turn, rad: atan(V * yaw_rate / g) (positive = right turn)."""
    return np.asarray(
        np.arctan(np.asarray(airspeed_m_s, dtype=float) * np.asarray(yaw_rate_rad_s, dtype=float) / g_m_s2)
    )


def _wrap_pi(a: FloatArray) -> FloatArray:
    return np.asarray((a + math.pi) % (2.0 * math.pi) - math.pi)


@dataclass(frozen=True)
class AttitudeSetpoints:
    """Attitude setpoints for N UAVs (N = 1 for one autopilot), each field (N,)."""

    roll_rad: FloatArray
    """Bank setpoint, rad (the coordinated-turn bank of the yaw-rate command)."""
    pitch_rad: FloatArray
    """Pitch-attitude setpoint, rad (the integrated pitch target)."""
    yaw_rad: FloatArray
    """Integrated yaw (heading) target, rad in [-pi, pi): for a quaternion setpoint."""
    yaw_rate_rad_s: FloatArray
    """Commanded yaw (heading) rate, rad/s, positive turning right."""
    pitch_rate_rad_s: FloatArray
    """Rate at which the pitch target moved in this update, rad/s."""
    airspeed_cmd_m_s: FloatArray
    """Commanded true airspeed, m/s (for the speed loop that makes the thrust)."""
    thrust: FloatArray | None = None
    """Normalised thrust [0, 1] where a caller sets it directly; None: the speed loop makes it."""

    def quaternion_wxyz(self) -> FloatArray:
        """(N, 4) unit quaternions (w, x, y, z), w >= 0, rotating body to NED: SET_ATTITUDE_TARGET's q."""
        hr, hp, hy = 0.5 * self.roll_rad, 0.5 * self.pitch_rad, 0.5 * self.yaw_rad
        cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
        q = np.stack(
            [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ],
            axis=-1,
        )
        return np.asarray(np.where(q[..., :1] < 0.0, -q, q))

    def body_rates_rad_s(self) -> FloatArray:
        """(N, 3) body rates p, q, r, rad/s, of the commanded Euler rates at the setpoint attitude.

        For SET_ATTITUDE_TARGET's body_roll/pitch/yaw_rate (roll rate taken as zero: a steady turn).
        """
        sr, cr = np.sin(self.roll_rad), np.cos(self.roll_rad)
        sp, cp = np.sin(self.pitch_rad), np.cos(self.pitch_rad)
        dpsi, dtheta = self.yaw_rate_rad_s, self.pitch_rate_rad_s
        return np.stack([-dpsi * sp, dtheta * cr + dpsi * sr * cp, -dtheta * sr + dpsi * cr * cp], axis=-1)


class AttitudeCommander:
    """(yaw_cmd, pitch_cmd) per UAV -> :class:`AttitudeSetpoints`; holds the integrated pitch and yaw targets.

    Call :meth:`reset` at the start of an episode and :meth:`update` once per decision step.
    """

    def __init__(self, config: CommandConfig | None = None, count: int = 1) -> None:
        self.config = config if config is not None else CommandConfig()
        self.count = int(count)
        self.reset()

    def reset(self, yaw_rad: ArrayLike | None = None, pitch_rad: ArrayLike | None = None) -> None:
        """Targets back to (N,) yaw_rad (default 0) and pitch_rad (default the trim pitch)."""
        n = self.count
        trim = math.radians(self.config.pitch_trim_deg)
        self.pitch_target_rad = (
            np.full(n, trim) if pitch_rad is None else np.broadcast_to(pitch_rad, (n,)).astype(float)
        )
        self.yaw_target_rad = np.zeros(n) if yaw_rad is None else _wrap_pi(np.broadcast_to(yaw_rad, (n,)).astype(float))

    def update(
        self,
        yaw_cmd: ArrayLike,
        pitch_cmd: ArrayLike,
        dt_s: float,
        airspeed_m_s: ArrayLike | None = None,
        yaw_rad: ArrayLike | None = None,
    ) -> AttitudeSetpoints:
        """Advance the targets by one decision period.

        yaw_cmd, pitch_cmd: (N,) in [-1, 1] (clipped); +yaw turns right, +pitch noses up.
        dt_s: the decision period, s. airspeed_m_s: (N,) measured true airspeed (default: the
        commanded one), for the coordinated-turn relation. yaw_rad: (N,) measured yaw; when given,
        the yaw target is kept within yaw_lead_limit_deg of it (no wind-up in a slow turn).
        """
        cfg = self.config
        n = self.count
        yc = np.clip(np.broadcast_to(np.asarray(yaw_cmd, dtype=float), (n,)), -1.0, 1.0)
        pc = np.clip(np.broadcast_to(np.asarray(pitch_cmd, dtype=float), (n,)), -1.0, 1.0)
        v = np.full(n, cfg.airspeed_cmd_m_s) if airspeed_m_s is None else np.broadcast_to(airspeed_m_s, (n,))
        v = np.maximum(np.asarray(v, dtype=float), cfg.min_airspeed_m_s)
        yaw_rate = yc * max_yaw_rate_rad_s(v, cfg)
        bank_lim = math.radians(cfg.bank_limit_deg)
        roll = np.clip(coordinated_bank_rad(v, yaw_rate, cfg.g_m_s2), -bank_lim, bank_lim)
        pitch_rate_cmd = pc * math.radians(min(cfg.pitch_rate_deg_s, cfg.max_rate_deg_s))
        lim = math.radians(cfg.pitch_limit_deg)
        before = self.pitch_target_rad
        self.pitch_target_rad = np.clip(before + pitch_rate_cmd * dt_s, -lim, lim)
        pitch_rate = (self.pitch_target_rad - before) / dt_s if dt_s > 0.0 else np.zeros(n)
        yaw_t = self.yaw_target_rad + yaw_rate * dt_s
        if yaw_rad is not None:
            meas = np.broadcast_to(np.asarray(yaw_rad, dtype=float), (n,))
            lead = math.radians(cfg.yaw_lead_limit_deg)
            yaw_t = meas + np.clip(_wrap_pi(yaw_t - meas), -lead, lead)
        self.yaw_target_rad = _wrap_pi(yaw_t)
        return AttitudeSetpoints(
            roll_rad=roll,
            pitch_rad=self.pitch_target_rad.copy(),
            yaw_rad=self.yaw_target_rad.copy(),
            yaw_rate_rad_s=yaw_rate,
            pitch_rate_rad_s=np.asarray(pitch_rate),
            airspeed_cmd_m_s=np.full(n, cfg.airspeed_cmd_m_s),
        )


__all__ = [
    "ACTION_NAMES",
    "G_M_S2",
    "N_RAYS_PAPER",
    "OBS_DIM_PAPER",
    "TRAFFIC_WIDTH",
    "AttitudeCommander",
    "AttitudeSetpoints",
    "CommandConfig",
    "ObservationConfig",
    "build_observations",
    "traffic_in_heading_frame",
    "traffic_observation",
    "traffic_slots_of",
    "coordinated_bank_rad",
    "discrete_to_command",
    "max_yaw_rate_rad_s",
    "obs_dim",
    "observation_names",
    "ray_directions_body",
    "ray_hits_body_m",
    "rotation_ned_from_obs",
    "rotation_obs_from_body",
]
