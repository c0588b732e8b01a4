"""State estimation per UAV: an attitude filter and a navigation EKF (filterpy) on the noisy sensors.

* :class:`AttitudeFilter`: a quaternion complementary (Mahony) filter. It integrates the gyro and
  corrects roll/pitch from the accelerometer's gravity direction, with the centripetal term of a
  fixed-wing turn removed (omega x [V, 0, 0]) and the rate of change of speed along body x too
  (from the navigation EKF's velocity), as DCM autopilots do: without it a dive that gains speed
  reads as a nose-up tilt (~6 deg per 1 m/s^2), and the pitch loop, holding its setpoint on that
  estimate, pitches ever steeper. (The speed's rate, not the acceleration vector's body-x part: a
  low-passed vector lags the velocity's rotation in a turn, and its lagged centripetal part reads as
  several m/s^2 along the path.) A gyro-bias integrator takes out the turn-on bias.
  No magnetometer is simulated: yaw starts from the pad heading and is corrected from the
  air-relative course (GPS velocity minus the EKF's wind), which is the heading in coordinated flight.
* :class:`NavEkf`: a filterpy ``ExtendedKalmanFilter`` (state, covariance, prediction; the
  measurement update is its equations written out, see :meth:`NavEkf._update`) with 9 states: position NED (m), velocity
  NED (m/s), baro bias (m), horizontal wind NE (m/s). It predicts with the accelerometer rotated
  to NED by the attitude filter, fuses GPS position and velocity (delayed by ``EKF2_GPS_DELAY``: the
  innovation is formed against the state of that long ago and applied now), baro altitude
  (alt = -pd + bias) and airspeed (|v - wind|, the nonlinear one, which makes the wind
  observable when the aircraft turns).

Frames: NED for position/velocity/wind, body x forward, y right, z down; units SI.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

from flightsim.constants import G_M_S2

FloatArray = NDArray[np.float64]


def quat_to_rot(q: FloatArray) -> FloatArray:
    """(3, 3) body-to-NED rotation of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_to_euler(q: FloatArray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad, Z-Y-X, yaw in [0, 2 pi), of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) % (2 * math.pi)
    return roll, pitch, yaw


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Unit quaternion (w, x, y, z) of Z-Y-X Euler angles (body to NED)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class AttitudeFilter:
    """Mahony complementary filter with centripetal compensation and GPS-course yaw aiding."""

    def __init__(self, yaw_rad: float = 0.0, kp_acc: float = 0.5, ki: float = 0.02, kp_yaw: float = 0.3) -> None:
        """yaw_rad: initial heading; kp_acc: roll/pitch correction gain, 1/s; ki: gyro-bias gain,
        1/s^2; kp_yaw: heading correction gain, 1/s."""
        self.q = quat_from_euler(0.0, 0.0, yaw_rad)
        self.gyro_bias_rad_s = [0.0, 0.0, 0.0]
        """Estimated gyro bias (x, y, z), rad/s."""
        self.kp_acc = kp_acc
        self.ki = ki
        self.kp_yaw = kp_yaw
        self.rates_rad_s = np.zeros(3)
        """(3,) bias-corrected body rates, rad/s."""

    def update(
        self,
        gyro_rad_s: FloatArray,
        accel_m_s2: FloatArray,
        airspeed_m_s: float,
        dt_s: float,
        course_air_rad: float | None = None,
        speed_rate_m_s2: float = 0.0,
    ) -> None:
        """One step: gyro (3,) rad/s and specific force (3,) m/s^2 in body axes; airspeed m/s for
        the centripetal compensation; course_air_rad: the air-relative course when known (yaw aid);
        speed_rate_m_s2: the rate of change of the speed along the path, m/s^2 (taken out of the
        body-x specific force).

        Plain float arithmetic: this runs for every vehicle at the control rate.
        """
        b = self.gyro_bias_rad_s
        p, q, r = float(gyro_rad_s[0]) - b[0], float(gyro_rad_s[1]) - b[1], float(gyro_rad_s[2]) - b[2]
        self.rates_rad_s = np.array([p, q, r])
        qw, qx, qy, qz = (float(x) for x in self.q)
        # third row of R (NED down axis in body axes) and the first two entries of its first column
        d0 = 2 * (qx * qz - qw * qy)
        d1 = 2 * (qy * qz + qw * qx)
        d2 = 1 - 2 * (qx * qx + qy * qy)
        v = max(0.0, airspeed_m_s)
        # specific force minus the kinematic acceleration of flight along body x at airspeed V:
        # (dV/dt, 0, 0) + omega x (V, 0, 0) = (dV/dt, r V, -q V)
        fx = float(accel_m_s2[0]) - speed_rate_m_s2
        fy, fz = float(accel_m_s2[1]) - r * v, float(accel_m_s2[2]) + q * v
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        cx = cy = cz = 0.0
        if 0.5 * G_M_S2 < n < 1.5 * G_M_S2:
            ux, uy, uz = -fx / n, -fy / n, -fz / n  # measured "down", body axes
            ex, ey, ez = uy * d2 - uz * d1, uz * d0 - ux * d2, ux * d1 - uy * d0
            k = self.kp_acc
            cx, cy, cz = k * ex, k * ey, k * ez
            ki = self.ki * dt_s
            b[0] -= ki * ex
            b[1] -= ki * ey
            b[2] -= ki * ez
        if course_air_rad is not None:
            yaw = math.atan2(2 * (qx * qy + qw * qz), 1 - 2 * (qy * qy + qz * qz))
            k = self.kp_yaw * _wrap_pi(course_air_rad - yaw)
            cx, cy, cz = cx + k * d0, cy + k * d1, cz + k * d2
        p, q, r = p + cx, q + cy, r + cz
        h = 0.5 * dt_s
        nw = qw + h * (-qx * p - qy * q - qz * r)
        nx = qx + h * (qw * p + qy * r - qz * q)
        ny = qy + h * (qw * q - qx * r + qz * p)
        nz = qz + h * (qw * r + qx * q - qy * p)
        norm = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        if nw < 0:
            norm = -norm
        self.q = np.array([nw / norm, nx / norm, ny / norm, nz / norm])


@dataclass
class EkfNoise:
    """Noise figures the navigation EKF assumes (EKF2_* parameters)."""

    gps_pos_m: float = 0.9
    """GPS horizontal position noise, m (vertical: twice this)."""
    gps_vel_m_s: float = 0.2
    """GPS velocity noise, m/s."""
    baro_m: float = 0.5
    """Baro altitude noise, m."""
    airspeed_m_s: float = 0.5
    """Airspeed noise, m/s."""
    accel_m_s2: float = 0.35
    """Accelerometer noise driving the velocity process noise, m/s^2."""
    gps_delay_s: float = 0.1
    """GPS measurement delay, s."""


class NavEkf:
    """Position/velocity/baro-bias/wind EKF (9 states) on filterpy; see the module docstring."""

    N_STATES = 9

    def __init__(self, pos_ned_m: FloatArray, noise: EkfNoise | None = None) -> None:
        self.noise = noise if noise is not None else EkfNoise()
        self.kf = ExtendedKalmanFilter(dim_x=self.N_STATES, dim_z=3)
        self.kf.x = np.zeros((self.N_STATES, 1))
        self.kf.x[0:3, 0] = pos_ned_m
        self.kf.P = np.diag([4.0, 4.0, 9.0, 1.0, 1.0, 1.0, 4.0, 4.0, 4.0])
        self._history: deque[tuple[float, FloatArray]] = deque(maxlen=64)
        self.time_s = 0.0
        # constant model matrices, built once (the EKF runs for every vehicle at 20 Hz): predict's
        # F, B, Q per (dt, accel noise), the linear measurement Jacobians
        self._predict_cache: dict[tuple[float, float], tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._eye = np.eye(self.N_STATES)
        self._h_gps = np.hstack([np.eye(6), np.zeros((6, self.N_STATES - 6))])
        self._h_baro = np.zeros((1, self.N_STATES))
        self._h_baro[0, 2], self._h_baro[0, 6] = -1.0, 1.0

    @property
    def pos_ned_m(self) -> FloatArray:
        """(3,) estimated position, NED m."""
        return self.kf.x[0:3, 0].copy()

    @property
    def vel_ned_m_s(self) -> FloatArray:
        """(3,) estimated ground velocity, NED m/s."""
        return self.kf.x[3:6, 0].copy()

    @property
    def wind_ned_m_s(self) -> FloatArray:
        """(3,) estimated wind (vertical assumed 0), NED m/s."""
        return np.array([self.kf.x[7, 0], self.kf.x[8, 0], 0.0])

    @property
    def baro_bias_m(self) -> float:
        return float(self.kf.x[6, 0])

    def reset_at(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray) -> None:
        """Re-seat position and velocity (after a launch: the estimate jumps with the airframe)."""
        self.kf.x[0:3, 0] = pos_ned_m
        self.kf.x[3:6, 0] = vel_ned_m_s
        self.kf.P[0:6, 0:6] = np.diag([4.0, 4.0, 9.0, 1.0, 1.0, 1.0])
        self.kf.P[0:6, 6:] = 0.0
        self.kf.P[6:, 0:6] = 0.0
        self._history.clear()

    def _model(self, dt_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(F (9, 9), B (9, 3), Q (9, 9)) of a dt_s step (cached: dt is the same every step)."""
        key = (round(dt_s, 9), self.noise.accel_m_s2)
        m = self._predict_cache.get(key)
        if m is None:
            f = np.eye(self.N_STATES)
            f[0:3, 3:6] = np.eye(3) * dt_s
            b = np.zeros((self.N_STATES, 3))
            b[0:3, :] = np.eye(3) * 0.5 * dt_s * dt_s
            b[3:6, :] = np.eye(3) * dt_s
            qa = (self.noise.accel_m_s2 * dt_s) ** 2
            q = np.diag([0.25 * qa * dt_s * dt_s] * 3 + [qa] * 3 + [1e-4 * dt_s, 0.01 * dt_s, 0.01 * dt_s])
            m = self._predict_cache[key] = (f, b, q)
            if len(self._predict_cache) > 8:  # a varying dt (tests): keep the cache small
                self._predict_cache = {key: m}
        return m

    def predict(self, accel_ned_m_s2: FloatArray, dt_s: float, time_s: float) -> None:
        """Propagate by dt_s with the NED acceleration (3,), m/s^2 (gravity included)."""
        kf = self.kf
        kf.F, kf.B, kf.Q = self._model(dt_s)
        kf.predict(u=np.asarray(accel_ned_m_s2, dtype=float).reshape(3, 1))
        self.time_s = time_s
        self._history.append((time_s, kf.x[0:6, 0].copy()))

    def _update(self, z: FloatArray, h: FloatArray, hx: FloatArray, r: FloatArray) -> None:
        """The EKF measurement update of filterpy's ``ExtendedKalmanFilter.update`` (Joseph form), on
        its x and P: z (m, 1) measurement, h (m, 9) Jacobian, hx (m, 1) predicted measurement, r (m, m).

        Written out because filterpy's version inverts S with scipy's general ``inv`` and copies its
        posterior: about 90 us a call, against about 15 us here for the 1- and 6-row updates this
        filter makes (for every vehicle, several times per EKF step).
        """
        kf = self.kf
        p = kf.P
        pht = p @ h.T
        s = h @ pht + r
        k = pht / s[0, 0] if s.shape == (1, 1) else pht @ np.linalg.inv(s)
        kf.x = kf.x + k @ (z - hx)
        ikh = self._eye - k @ h
        kf.P = ikh @ p @ ikh.T + k @ r @ k.T

    def _past(self, time_s: float) -> FloatArray:
        """State (6,) p, v at ``time_s`` from the history (nearest sample at or before)."""
        best = self.kf.x[0:6, 0]
        for t, x in reversed(self._history):
            best = x
            if t <= time_s + 1e-9:
                break
        return best

    def fuse_gps(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, measured_at_s: float) -> None:
        """Fuse a GPS fix measured at ``measured_at_s`` (delayed by up to EKF2_GPS_DELAY)."""
        n = self.noise
        # delay compensation: compare with the state at measurement time, correct the state now
        past = self._past(measured_at_s)
        now = self.kf.x[0:6, 0]
        z = np.concatenate([pos_ned_m, vel_ned_m_s]) + (now - past)
        h = self._h_gps
        r = np.diag([n.gps_pos_m**2, n.gps_pos_m**2, (2 * n.gps_pos_m) ** 2] + [n.gps_vel_m_s**2] * 3)
        self._update(z.reshape(6, 1), h, h @ self.kf.x, r)

    def fuse_baro(self, alt_m: float) -> None:
        """Fuse a baro altitude (height above the origin plus the baro bias), m."""
        h = self._h_baro
        self._update(np.array([[alt_m]]), h, h @ self.kf.x, np.array([[self.noise.baro_m**2]]))

    def fuse_airspeed(self, airspeed_m_s: float) -> None:
        """Fuse a true airspeed, m/s: h(x) = |v - wind| (the wind has no vertical part)."""

        def hx(x: FloatArray) -> FloatArray:
            return np.array([[math.sqrt((x[3, 0] - x[7, 0]) ** 2 + (x[4, 0] - x[8, 0]) ** 2 + x[5, 0] ** 2)]])

        def jac(x: FloatArray) -> FloatArray:
            dn, de, dd = x[3, 0] - x[7, 0], x[4, 0] - x[8, 0], x[5, 0]
            s = max(math.sqrt(dn * dn + de * de + dd * dd), 1e-3)
            h = np.zeros((1, self.N_STATES))
            h[0, 3], h[0, 4], h[0, 5], h[0, 7], h[0, 8] = dn / s, de / s, dd / s, -dn / s, -de / s
            return h

        pred = hx(self.kf.x)
        if abs(airspeed_m_s - float(pred[0, 0])) > 5.0:
            return  # innovation gate: a transient (launch) or a bad sample, not wind
        self._update(np.array([[airspeed_m_s]]), jac(self.kf.x), pred, np.array([[self.noise.airspeed_m_s**2]]))


@dataclass
class Estimate:
    """What the flight controller believes about its vehicle (the estimate telemetry reports)."""

    pos_ned_m: FloatArray
    """(3,) position, NED m from the scenario origin."""
    vel_ned_m_s: FloatArray
    """(3,) ground velocity, NED m/s."""
    quat: FloatArray
    """(4,) attitude quaternion (w, x, y, z), body to NED."""
    euler_rad: tuple[float, float, float]
    """(roll, pitch, yaw) rad."""
    rates_rad_s: FloatArray
    """(3,) body rates p, q, r, rad/s (bias corrected)."""
    airspeed_m_s: float
    """Airspeed, m/s (the sensor's, held between samples)."""
    wind_ned_m_s: FloatArray
    """(3,) wind, NED m/s."""
    accel_body_m_s2: FloatArray
    """(3,) specific force, body axes, m/s^2 (the accelerometer's)."""
