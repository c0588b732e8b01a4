"""Course3D's per-decision array work as compiled loops (numba): the observation and the command mapping.

:func:`observe_kernel` is :func:`flightsim.policy_io.build_observations` fed with
:func:`~flightsim.policy_io.ray_hits_body_m` for N UAVs in one call, :func:`traffic_kernel` its
traffic slots (:func:`~flightsim.policy_io.traffic_observation`) with the swarm's other UAVs as the
traffic, and :func:`commander_pre` /
:func:`commander_post` are :meth:`flightsim.policy_io.AttitudeCommander.update` around numpy's
``arctan`` (called between them, since numpy's arctan is not the C library's bit for bit). The
numpy versions cost ~40 array calls per decision on (N,)- and (N, 3)-sized arrays, which at N = 6 is
mostly call overhead; these are one call each.

The arithmetic is the numpy versions', operation for operation (``cos`` / ``sin`` are the C
library's in both), including the summation order numpy's ``einsum`` uses for the 3-term sums of
the ray rotation ((x0 + x2) + x1 on this numpy; the velocity and checkpoint rotations sum in order):
on this machine the observations are bit for bit those of build_observations. Another numpy build
may order its sums differently, a difference of at most a few float64 ulps before the float32
cast; tests/test_course3d_kernels.py compares both to 1e-12.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@numba.njit(cache=True, nogil=True)
def _rotation(roll: float, pitch: float, yaw: float, out: FloatArray) -> None:
    """geometry.rotations_ned_from_body of one Euler triple into out (3, 3)."""
    cr, cp, cy = math.cos(roll), math.cos(pitch), math.cos(yaw)
    sr, sp, sy = math.sin(roll), math.sin(pitch), math.sin(yaw)
    out[0, 0] = cy * cp
    out[0, 1] = cy * sp * sr - sy * cr
    out[0, 2] = cy * sp * cr + sy * sr
    out[1, 0] = sy * cp
    out[1, 1] = sy * sp * sr + cy * cr
    out[1, 2] = sy * sp * cr - cy * sr
    out[2, 0] = -sp
    out[2, 1] = cp * sr
    out[2, 2] = cp * cr


@numba.njit(cache=True, nogil=True)
def _clip(x: float, lim: float) -> float:
    """np.clip(x, -lim, lim) (NaN stays NaN)."""
    if x < -lim:
        return -lim
    if x > lim:
        return lim
    return x


@numba.njit(cache=True, nogil=True)
def observe_kernel(vel: FloatArray, pos: FloatArray, euler: FloatArray, target: FloatArray, dist: FloatArray,
                   dirs_body: FloatArray, body_frame: bool, velocity_scale: float, rel_pos_scale: float,
                   ray_range: float, clip: float, out: NDArray[np.float32]) -> None:  # fmt: skip
    """build_observations(vel, pos, euler, target, ray_hits_body_m(dist, dirs_body), config) into out
    (N, 9 + 3 R) float32: vel, pos, euler, target (N, 3), dist (N, R), dirs_body (R, 3); body_frame:
    config.frame == 'body' (else 'heading'), then the config's scales and clip."""
    r_no = np.empty((3, 3))
    r_ob = np.empty((3, 3))
    n_rays = dirs_body.shape[0]
    for n in range(vel.shape[0]):
        roll, pitch, yaw = euler[n, 0], euler[n, 1], euler[n, 2]
        if body_frame:
            _rotation(roll, pitch, yaw, r_no)
        else:
            _rotation(0.0, 0.0, yaw, r_no)
            _rotation(roll, pitch, 0.0, r_ob)
        v0, v1, v2 = vel[n, 0], vel[n, 1], vel[n, 2]
        p0, p1, p2 = target[n, 0] - pos[n, 0], target[n, 1] - pos[n, 1], target[n, 2] - pos[n, 2]
        # einsum("...ji,...j->...i", r_no, v): R^T v, summed in order
        o0 = (r_no[0, 0] * p0 + r_no[1, 0] * p1) + r_no[2, 0] * p2
        o1 = (r_no[0, 1] * p0 + r_no[1, 1] * p1) + r_no[2, 1] * p2
        o2 = (r_no[0, 2] * p0 + r_no[1, 2] * p1) + r_no[2, 2] * p2
        for i in range(3):
            vo = (r_no[0, i] * v0 + r_no[1, i] * v1) + r_no[2, i] * v2
            out[n, i] = _clip(vo / velocity_scale, clip)
        d = math.sqrt((o0 * o0 + o1 * o1) + o2 * o2)
        out[n, 3] = _clip(o0 / rel_pos_scale, clip)
        out[n, 4] = _clip(o1 / rel_pos_scale, clip)
        out[n, 5] = _clip(o2 / rel_pos_scale, clip)
        if d > 1e-9:
            out[n, 6] = _clip(o0 / d, clip)
            out[n, 7] = _clip(o1 / d, clip)
            out[n, 8] = _clip(o2 / d, clip)
        else:
            out[n, 6] = 0.0
            out[n, 7] = 0.0
            out[n, 8] = 0.0
        for r in range(n_rays):
            t = dist[n, r]
            h0, h1, h2 = t * dirs_body[r, 0], t * dirs_body[r, 1], t * dirs_body[r, 2]
            k = 9 + 3 * r
            if body_frame:
                out[n, k] = _clip(h0 / ray_range, clip)
                out[n, k + 1] = _clip(h1 / ray_range, clip)
                out[n, k + 2] = _clip(h2 / ray_range, clip)
            else:
                # einsum("...ij,...rj->...ri", r_ob, hits): numpy sums these as (x0 + x2) + x1
                for i in range(3):
                    ro = (r_ob[i, 0] * h0 + r_ob[i, 2] * h2) + r_ob[i, 1] * h1
                    out[n, k + i] = _clip(ro / ray_range, clip)


@numba.njit(cache=True, nogil=True)
def commander_pre(yaw_cmd: FloatArray, airspeed: FloatArray, min_airspeed: float, g: float, tan_bank: float,
                  max_rate: float, v_out: FloatArray, yaw_rate_out: FloatArray, x_out: FloatArray) -> None:  # fmt: skip
    """AttitudeCommander.update up to the arctan: v = max(airspeed, min), yaw_rate = clip(yaw_cmd) *
    min(g tan(bank) / v, max_rate), and x = v * yaw_rate / g, whose arctan is the bank."""
    for i in range(yaw_cmd.shape[0]):
        yc = _clip(yaw_cmd[i], 1.0)
        a = airspeed[i]
        # np.maximum twice (update's, then max_yaw_rate_rad_s's): NaN propagates
        v = a if (a >= min_airspeed or a != a) else min_airspeed
        rate = g * tan_bank / v
        rate = rate if (rate <= max_rate or rate != rate) else max_rate  # np.minimum
        yr = yc * rate
        v_out[i] = v
        yaw_rate_out[i] = yr
        x_out[i] = v * yr / g


@numba.njit(cache=True, nogil=True)
def _wrap_pi(a: float) -> float:
    """policy_io._wrap_pi: (a + pi) % (2 pi) - pi, with numpy's (Python's) float modulo."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True, nogil=True)
def commander_post(bank: FloatArray, pitch_cmd: FloatArray, yaw_rate: FloatArray, yaw: FloatArray,
                   dt_s: float, bank_lim: float, pitch_rate: float, pitch_lim: float, lead: float,
                   pitch_target: FloatArray, yaw_target: FloatArray, roll_out: FloatArray) -> None:  # fmt: skip
    """AttitudeCommander.update after the arctan (with the measured yaw given): roll_out = the clipped
    bank; pitch_target and yaw_target (N,) advanced in place."""
    for i in range(bank.shape[0]):
        roll_out[i] = _clip(bank[i], bank_lim)
        pc = _clip(pitch_cmd[i], 1.0)
        pitch_target[i] = _clip(pitch_target[i] + pc * pitch_rate * dt_s, pitch_lim)
        yaw_t = yaw_target[i] + yaw_rate[i] * dt_s
        meas = yaw[i]
        yaw_t = meas + _clip(_wrap_pi(yaw_t - meas), lead)
        yaw_target[i] = _wrap_pi(yaw_t)


@numba.njit(cache=True, nogil=True)
def traffic_kernel(pos: FloatArray, vel: FloatArray, euler: FloatArray, traffic_pos: FloatArray,
                   traffic_vel: FloatArray, known: NDArray[np.bool_], body_frame: bool, slots: int,
                   range_m: float, velocity_scale: float, clip: float, col: int,
                   out: NDArray[np.float32]) -> None:  # fmt: skip
    """traffic_observation of N UAVs whose traffic is the swarm's other aircraft, into out[:, col:col + 7 slots]:
    pos, vel, euler (N, 3) the UAVs' own; traffic_pos, traffic_vel (M, 3) every aircraft's true state;
    known (M,) those that are traffic (flying); UAV n never sees aircraft n. The nearest first within
    range_m (equal distances in index order); empty slots all 0."""
    m = traffic_pos.shape[0]
    r_no = np.empty((3, 3))
    order = np.empty(m, dtype=np.int64)
    dist = np.empty(m)
    for n in range(pos.shape[0]):
        c = 0
        for j in range(m):
            if j == n or not known[j]:
                continue
            d0, d1, d2 = traffic_pos[j, 0] - pos[n, 0], traffic_pos[j, 1] - pos[n, 1], traffic_pos[j, 2] - pos[n, 2]
            d = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if not d <= range_m:  # beyond the range, or NaN
                continue
            k = c
            while k > 0 and dist[k - 1] > d:  # insertion: stable, so equal distances keep index order
                dist[k] = dist[k - 1]
                order[k] = order[k - 1]
                k -= 1
            dist[k] = d
            order[k] = j
            c += 1
        if body_frame:
            _rotation(euler[n, 0], euler[n, 1], euler[n, 2], r_no)
        else:
            _rotation(0.0, 0.0, euler[n, 2], r_no)
        for s in range(slots):
            b = col + 7 * s
            if s >= c:
                for i in range(7):
                    out[n, b + i] = 0.0
                continue
            j = order[s]
            p0, p1, p2 = traffic_pos[j, 0] - pos[n, 0], traffic_pos[j, 1] - pos[n, 1], traffic_pos[j, 2] - pos[n, 2]
            v0, v1, v2 = traffic_vel[j, 0] - vel[n, 0], traffic_vel[j, 1] - vel[n, 1], traffic_vel[j, 2] - vel[n, 2]
            for i in range(3):  # R^T x
                po = (r_no[0, i] * p0 + r_no[1, i] * p1) + r_no[2, i] * p2
                vo = (r_no[0, i] * v0 + r_no[1, i] * v1) + r_no[2, i] * v2
                out[n, b + i] = _clip(po / range_m, clip)
                out[n, b + 3 + i] = _clip(vo / (2.0 * velocity_scale), clip)
            out[n, b + 6] = 1.0


__all__ = ["commander_post", "commander_pre", "observe_kernel", "traffic_kernel"]
