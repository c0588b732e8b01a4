"""N :class:`~flightsim.control.AttitudeSpeedHold` loops with their states in arrays, updated in one compiled call.

An RL environment runs one attitude hold per UAV before every physics step (Course3D: 12 physics
steps per decision, 6 UAVs). :meth:`AttitudeSpeedHold.update_values` in Python costs ~5 us per call;
:class:`AttitudeSpeedHolds` updates the whole fleet with one numba call of the same operations in the
same order, so each UAV's commands and PID states are bit for bit those of its own
``AttitudeSpeedHold`` (the tests compare them on random inputs, saturation and wind-up included):
IEEE arithmetic without fused or reordered operations, ``math.cos`` / ``sin`` / ``tan`` from the same
C library as CPython's, and Python's ``min`` / ``max`` argument order (which decides what a NaN gives).

It is a :class:`flightsim.swarm.InnerLoop`: :attr:`properties` names what it reads of each aircraft
(JSBSim units), which the swarm reads with the poses right after each aircraft's physics step, and
:meth:`commands` turns those values into the (N, 4) normalised commands of the next physics step.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightsim import properties as P
from flightsim.constants import M_PER_FT
from flightsim.control import AttitudeSpeedGains, AttitudeSpeedHold

FloatArray = NDArray[np.float64]

HOLD_PROPERTIES = (
    P.ATT_PHI_RAD,
    P.ATT_THETA_RAD,
    P.VEL_P_RAD_S,
    P.VEL_Q_RAD_S,
    P.VEL_R_RAD_S,
    P.AERO_BETA_RAD,
    P.VEL_VT_FPS,
)
"""What the hold reads of each aircraft: roll, pitch, p, q, r, beta (rad, rad/s) and true airspeed (ft/s)."""

# the four PIDs (rows) of a hold, in AttitudeSpeedHold's order, and their parameters (columns)
ROLL, PITCH, BETA, SPEED = range(4)
KP, KI, KD, OUT_MIN, OUT_MAX, I_MIN, I_MAX = range(7)


@numba.njit(cache=True, nogil=True)
def _py_max(a: float, b: float) -> float:
    """Python's max(a, b): a unless b > a (so max(a, nan) is a, max(nan, b) is nan)."""
    return b if b > a else a


@numba.njit(cache=True, nogil=True)
def _py_min(a: float, b: float) -> float:
    """Python's min(a, b): a unless b < a."""
    return b if b < a else a


@numba.njit(cache=True, nogil=True)
def _pid_output(prm: FloatArray, state: FloatArray, k: int, error: float, d: float, dt_s: float,
                positive_dt: bool) -> float:  # fmt: skip
    """The PID's shared part: proportional + integral (anti-wind-up, clamped) + the derivative term d."""
    pe = prm[k, KP] * error
    integral = state[k, 0]
    u = pe + integral + d
    if not ((u >= prm[k, OUT_MAX] and error > 0.0) or (u <= prm[k, OUT_MIN] and error < 0.0)) and positive_dt:
        integral = _py_min(prm[k, I_MAX], _py_max(prm[k, I_MIN], integral + prm[k, KI] * error * dt_s))
        state[k, 0] = integral
    return _py_min(prm[k, OUT_MAX], _py_max(prm[k, OUT_MIN], pe + integral + d))


@numba.njit(cache=True, nogil=True)
def _rate_pid(prm: FloatArray, state: FloatArray, k: int, error: float, rate: float, dt_s: float,
              positive_dt: bool) -> float:  # fmt: skip
    """AttitudeSpeedHold.update_values' inlined PID.update with a measured rate (roll, pitch)."""
    out = _pid_output(prm, state, k, error, -prm[k, KD] * rate, dt_s, positive_dt)
    state[k, 1] = error
    state[k, 2] = 1.0
    return out


@numba.njit(cache=True, nogil=True)
def _error_pid(prm: FloatArray, state: FloatArray, k: int, error: float, dt_s: float, positive_dt: bool) -> float:
    """control._pid_error_update (the derivative of the error; sideslip, airspeed)."""
    d = prm[k, KD] * (error - state[k, 1]) / dt_s if state[k, 2] != 0.0 and positive_dt else 0.0
    state[k, 1] = error
    state[k, 2] = 1.0
    return _pid_output(prm, state, k, error, d, dt_s, positive_dt)


@numba.njit(cache=True, nogil=True)
def holds_kernel(values: FloatArray, flying: NDArray[np.bool_], setpoints: FloatArray, dt_s: float,
                 prm: FloatArray, limits: FloatArray, state: FloatArray, out: FloatArray) -> None:  # fmt: skip
    """AttitudeSpeedHold.update_values for every flying UAV i: values (N, 7) as :data:`HOLD_PROPERTIES`
    (airspeed in ft/s), setpoints (N, 3) roll, pitch (rad) and airspeed (m/s) commands; prm (4, 7) PID
    parameters, limits (3,) roll limit, pitch limit (rad) and the yaw damper gain; state (N, 4, 3) per
    PID its integral, previous error and whether there is one (1.0) or not (0.0). Writes out[i] (4,):
    aileron, elevator, rudder, throttle. Rows of UAVs that are not flying are left as they are."""
    positive_dt = dt_s > 0.0
    roll_lim, pitch_lim, yaw_kd = limits[0], limits[1], limits[2]
    for i in range(values.shape[0]):
        if not flying[i]:
            continue
        roll, pitch, p, q, r = values[i, 0], values[i, 1], values[i, 2], values[i, 3], values[i, 4]
        beta, airspeed = values[i, 5], values[i, 6] * M_PER_FT
        st = state[i]
        cr, sr = math.cos(roll), math.sin(roll)
        roll_rate = p + (q * sr + r * cr) * math.tan(pitch)
        pitch_rate = q * cr - r * sr
        roll_cmd = _py_min(roll_lim, _py_max(-roll_lim, setpoints[i, 0]))
        pitch_cmd = _py_min(pitch_lim, _py_max(-pitch_lim, setpoints[i, 1]))
        out[i, 0] = _rate_pid(prm, st, ROLL, roll_cmd - roll, roll_rate, dt_s, positive_dt)
        out[i, 1] = -_rate_pid(prm, st, PITCH, pitch_cmd - pitch, pitch_rate, dt_s, positive_dt)
        rudder = _error_pid(prm, st, BETA, -beta, dt_s, positive_dt)
        out[i, 2] = _py_min(1.0, _py_max(-1.0, rudder + yaw_kd * r))
        out[i, 3] = _error_pid(prm, st, SPEED, setpoints[i, 2] - airspeed, dt_s, positive_dt)


class AttitudeSpeedHolds:
    """N attitude/speed holds of the same gains, as N :class:`AttitudeSpeedHold` would fly them.

    Set the setpoints once per decision (:meth:`set_setpoints`); the swarm then calls
    :meth:`commands` before every physics step (see :class:`flightsim.swarm.InnerLoop`).
    """

    properties: tuple[str, ...] = HOLD_PROPERTIES

    def __init__(self, count: int, gains: AttitudeSpeedGains | None = None, dt_s: float = 1.0 / 120.0) -> None:
        self.count = int(count)
        self.dt_s = float(dt_s)
        hold = AttitudeSpeedHold(gains)  # the PIDs as AttitudeSpeedHold builds them
        self.gains = hold.gains
        pids = (hold.roll_pid, hold.pitch_pid, hold.beta_pid, hold.speed_pid)
        self._prm = np.array([[p.kp, p.ki, p.kd, p.out_min, p.out_max, p.i_min, p.i_max] for p in pids])
        g = self.gains
        self._limits = np.array([g.roll_limit_rad, g.pitch_limit_rad, g.yaw_damper_kd])
        self._trims = np.array([0.0, -g.elevator_trim, 0.0, g.throttle_trim])  # AttitudeSpeedHold.reset's
        self.setpoints = np.zeros((self.count, 3))
        """(N, 3) roll (rad), pitch (rad) and true airspeed (m/s) commands."""
        self.out = np.zeros((self.count, 4))
        """(N, 4) the latest commands: aileron, elevator, rudder, throttle (rows of UAVs not flying keep theirs)."""
        self.reset()

    def reset(self) -> None:
        """Every hold's integrators back to the trims (AttitudeSpeedHold.reset), no previous errors."""
        self.state = np.zeros((self.count, 4, 3))
        """(N, 4, 3): per UAV and PID (roll, pitch, beta, speed) the integral, the previous error and
        whether there is one (1.0: yes)."""
        self.state[:, :, 0] = self._trims

    def set_setpoints(self, roll_rad: ArrayLike, pitch_rad: ArrayLike, airspeed_m_s: ArrayLike) -> None:
        """(N,) setpoints held until changed."""
        sp = self.setpoints
        sp[:, 0] = roll_rad
        sp[:, 1] = pitch_rad
        sp[:, 2] = airspeed_m_s

    def commands(self, values: FloatArray, flying: NDArray[np.bool_]) -> FloatArray:
        """Update the holds of the flying UAVs from values (N, 7) of :attr:`properties`; returns (N, 4)
        commands (the same array every call: rows of UAVs not flying are left as they were)."""
        holds_kernel(values, flying, self.setpoints, self.dt_s, self._prm, self._limits, self.state, self.out)
        return self.out

    def hold_state(self, i: int) -> list[tuple[float, float | None]]:
        """UAV i's PID states as AttitudeSpeedHold has them: (integral, previous error or None) per PID."""
        return [(float(s[0]), float(s[1]) if s[2] != 0.0 else None) for s in self.state[i]]


__all__ = ["HOLD_PROPERTIES", "AttitudeSpeedHolds", "holds_kernel"]
