"""Small reusable hold loops for the fixed-wing models (tests, baselines, the RL environment).

* :class:`PID`: a limited PID with conditional-integration anti-windup.
* :class:`AttitudeSpeedHold`: (roll_cmd_rad, pitch_cmd_rad, airspeed_cmd_m_s) -> normalised
  (aileron, elevator, rudder, throttle), with a sideslip-to-rudder loop for coordination.
* :class:`AltitudeHold`: altitude (and climb rate) -> pitch command.
* :class:`HeadingHold`: course or heading -> roll command.

Loops take an :class:`~flightsim.aircraft.AircraftState` and the time since their last update.
Control signs follow :meth:`flightsim.aircraft.Aircraft.set_controls`: aileron > 0 rolls right,
elevator > 0 pitches nose down, rudder > 0 yaws nose left. The default gains were tuned on the
shipped ``aerosonde_uav`` model (11 kg, 14-30 m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flightsim.aircraft import AircraftState


@dataclass
class PID:
    """u = kp e + ki integral(e) + kd de/dt, clipped to [out_min, out_max].

    Anti-windup by conditional integration: the integrator stops while the output is saturated and
    the error would drive it further into saturation; it is also clipped to [i_min, i_max] (the
    integral term's own contribution to u). Pass ``rate`` to use a measured derivative of the
    *measurement* (then the derivative term is -kd * rate, with no kick on setpoint changes).
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    out_min: float = -math.inf
    out_max: float = math.inf
    i_min: float = -math.inf
    i_max: float = math.inf
    integral: float = 0.0
    """Current integral-term contribution to the output (ki * integral of the error)."""
    _prev_error: float | None = field(default=None, repr=False)

    def reset(self, integral: float = 0.0) -> None:
        """Clear the derivative history and set the integral term (e.g. to a trim value)."""
        self.integral = integral
        self._prev_error = None

    def update(self, error: float, dt_s: float, rate: float | None = None) -> float:
        """One update with setpoint-minus-measurement ``error`` after ``dt_s`` seconds; returns u."""
        if rate is not None:
            d = -self.kd * rate
        elif self._prev_error is not None and dt_s > 0.0:
            d = self.kd * (error - self._prev_error) / dt_s
        else:
            d = 0.0
        self._prev_error = error
        p = self.kp * error
        u_unsat = p + self.integral + d
        saturated_high = u_unsat >= self.out_max and error > 0.0
        saturated_low = u_unsat <= self.out_min and error < 0.0
        if not (saturated_high or saturated_low) and dt_s > 0.0:
            self.integral = min(self.i_max, max(self.i_min, self.integral + self.ki * error * dt_s))
        return min(self.out_max, max(self.out_min, p + self.integral + d))


@dataclass
class AttitudeSpeedGains:
    """Gains of :class:`AttitudeSpeedHold` (outputs are normalised surface/throttle commands)."""

    roll_kp: float = 1.2
    """Aileron per rad of roll error."""
    roll_ki: float = 0.2
    """Aileron per rad*s of integrated roll error (trims the propeller torque)."""
    roll_kd: float = 0.08
    """Aileron per rad/s of roll (Euler) rate, as damping."""
    pitch_kp: float = 2.0
    """Elevator per rad of pitch error (applied with a minus sign: up elevator is negative)."""
    pitch_ki: float = 2.0
    """Elevator per rad*s of integrated pitch error; holds the trim elevator."""
    pitch_kd: float = 0.25
    """Elevator per rad/s of pitch (Euler) rate, as damping."""
    beta_kp: float = 1.5
    """Rudder per rad of sideslip (beta > 0 needs nose-right, i.e. negative, rudder)."""
    beta_ki: float = 1.0
    """Rudder per rad*s of integrated sideslip."""
    yaw_damper_kd: float = 0.0
    """Rudder per rad/s of body yaw rate, added as a (turn-opposing) yaw damper; 0 = off."""
    speed_kp: float = 0.12
    """Throttle per m/s of airspeed error."""
    speed_ki: float = 0.04
    """Throttle per m of integrated airspeed error."""
    throttle_trim: float = 0.65
    """Initial integral term of the throttle loop: the throttle expected for cruise."""
    elevator_trim: float = -0.2
    """Initial integral term of the elevator loop: the elevator expected for cruise."""
    roll_limit_rad: float = math.radians(45.0)
    """Roll commands are clipped to +-this, rad."""
    pitch_limit_rad: float = math.radians(30.0)
    """Pitch commands are clipped to +-this, rad."""


def airspeed_pid(gains: AttitudeSpeedGains) -> PID:
    """The throttle loop of :class:`AttitudeSpeedHold`: a PI on the airspeed error (m/s) -> throttle [0, 1].

    Its integral starts at ``gains.throttle_trim`` (call ``reset(gains.throttle_trim)`` to restart it). The
    policy autopilot flies the same loop over MAVLink, so a policy's speed behaves alike in both paths.
    """
    pid = PID(gains.speed_kp, gains.speed_ki, 0.0, 0.0, 1.0, 0.0, 1.0)
    pid.reset(gains.throttle_trim)
    return pid


class AttitudeSpeedHold:
    """Maps (roll_cmd_rad, pitch_cmd_rad, airspeed_cmd_m_s) to (aileron, elevator, rudder, throttle).

    Roll and pitch are PID loops on the Euler angles with Euler-rate damping (so a steady turn,
    whose body pitch rate is not zero, needs no correction); rudder drives sideslip to zero;
    throttle is a PI loop on true airspeed.
    """

    def __init__(self, gains: AttitudeSpeedGains | None = None) -> None:
        self.gains = gains if gains is not None else AttitudeSpeedGains()
        g = self.gains
        self.roll_pid = PID(g.roll_kp, g.roll_ki, g.roll_kd, -1.0, 1.0, -0.3, 0.3)
        self.pitch_pid = PID(g.pitch_kp, g.pitch_ki, g.pitch_kd, -1.0, 1.0, -1.0, 1.0)
        self.beta_pid = PID(g.beta_kp, g.beta_ki, 0.0, -1.0, 1.0, -0.5, 0.5)
        self.speed_pid = airspeed_pid(g)
        self.reset()

    def reset(self) -> None:
        """Clear the integrators back to the trim values in the gains."""
        self.roll_pid.reset()
        self.pitch_pid.reset(-self.gains.elevator_trim)
        self.beta_pid.reset()
        self.speed_pid.reset(self.gains.throttle_trim)

    def update(
        self, state: AircraftState, roll_cmd_rad: float, pitch_cmd_rad: float, airspeed_cmd_m_s: float, dt_s: float
    ) -> tuple[float, float, float, float]:
        """One update; returns (aileron, elevator, rudder, throttle) for Aircraft.set_controls."""
        roll, pitch, _ = (float(x) for x in state.euler_rad)
        p, q, r = (float(x) for x in state.body_rates_rad_s)
        return self.update_values(
            roll,
            pitch,
            p,
            q,
            r,
            state.beta_rad,
            state.airspeed_m_s,
            roll_cmd_rad,
            pitch_cmd_rad,
            airspeed_cmd_m_s,
            dt_s,
        )

    def update_values(
        self,
        roll_rad: float,
        pitch_rad: float,
        p_rad_s: float,
        q_rad_s: float,
        r_rad_s: float,
        beta_rad: float,
        airspeed_m_s: float,
        roll_cmd_rad: float,
        pitch_cmd_rad: float,
        airspeed_cmd_m_s: float,
        dt_s: float,
    ) -> tuple[float, float, float, float]:
        """:meth:`update` from plain floats (Euler angles, body rates, sideslip, true airspeed; SI units).

        For inner loops that read only these few values each physics step (see
        :class:`flightsim.hold_bank.AttitudeSpeedHolds`, which runs N of them in one compiled call) instead of
        a full :class:`AircraftState`.
        """
        g = self.gains
        roll, pitch, p, q, r = roll_rad, pitch_rad, p_rad_s, q_rad_s, r_rad_s
        # Euler-angle rates from body rates (Z-Y-X); cos(pitch) is far from 0 in normal flight.
        cr, sr = math.cos(roll), math.sin(roll)
        roll_rate = p + (q * sr + r * cr) * math.tan(pitch)
        pitch_rate = q * cr - r * sr
        roll_cmd = min(g.roll_limit_rad, max(-g.roll_limit_rad, roll_cmd_rad))
        pitch_cmd = min(g.pitch_limit_rad, max(-g.pitch_limit_rad, pitch_cmd_rad))
        # The four PID.update calls, inlined (an environment runs this for every UAV every physics
        # step): the same operations in the same order, so the results are bitwise those of PID.update.
        positive_dt = dt_s > 0.0
        # roll and pitch: measured-rate derivative
        pid = self.roll_pid
        error = roll_cmd - roll
        d = -pid.kd * roll_rate
        pid._prev_error = error
        pe = pid.kp * error
        u = pe + pid.integral + d
        if not ((u >= pid.out_max and error > 0.0) or (u <= pid.out_min and error < 0.0)) and positive_dt:
            pid.integral = min(pid.i_max, max(pid.i_min, pid.integral + pid.ki * error * dt_s))
        aileron = min(pid.out_max, max(pid.out_min, pe + pid.integral + d))
        pid = self.pitch_pid
        error = pitch_cmd - pitch
        d = -pid.kd * pitch_rate
        pid._prev_error = error
        pe = pid.kp * error
        u = pe + pid.integral + d
        if not ((u >= pid.out_max and error > 0.0) or (u <= pid.out_min and error < 0.0)) and positive_dt:
            pid.integral = min(pid.i_max, max(pid.i_min, pid.integral + pid.ki * error * dt_s))
        elevator = -min(pid.out_max, max(pid.out_min, pe + pid.integral + d))
        # sideslip and airspeed: derivative of the error
        rudder = _pid_error_update(self.beta_pid, -beta_rad, dt_s, positive_dt)
        rudder = min(1.0, max(-1.0, rudder + g.yaw_damper_kd * r))
        throttle = _pid_error_update(self.speed_pid, airspeed_cmd_m_s - airspeed_m_s, dt_s, positive_dt)
        return aileron, elevator, rudder, throttle


def _pid_error_update(pid: PID, error: float, dt_s: float, positive_dt: bool) -> float:
    """``pid.update(error, dt_s)`` (no measured rate), inlined: bitwise the same result and state."""
    prev = pid._prev_error
    d = pid.kd * (error - prev) / dt_s if prev is not None and positive_dt else 0.0
    pid._prev_error = error
    pe = pid.kp * error
    u = pe + pid.integral + d
    if not ((u >= pid.out_max and error > 0.0) or (u <= pid.out_min and error < 0.0)) and positive_dt:
        pid.integral = min(pid.i_max, max(pid.i_min, pid.integral + pid.ki * error * dt_s))
    return min(pid.out_max, max(pid.out_min, pe + pid.integral + d))


@dataclass
class AltitudeGains:
    """Gains of :class:`AltitudeHold`."""

    kp: float = 0.04
    """Pitch command per m of altitude error, rad/m."""
    ki: float = 0.004
    """Pitch command per m*s of integrated altitude error, rad/(m s)."""
    kd: float = 0.06
    """Pitch command per m/s of climb rate, as damping, rad/(m/s)."""
    integral_limit_rad: float = math.radians(15.0)
    """Clip of the integral term's contribution, rad."""
    pitch_limit_rad: float = math.radians(25.0)
    """Pitch commands are clipped to +-this, rad."""


class AltitudeHold:
    """Altitude -> pitch command: a PID on altitude above the origin with climb-rate damping."""

    def __init__(self, gains: AltitudeGains | None = None) -> None:
        self.gains = gains if gains is not None else AltitudeGains()
        g = self.gains
        lim, ilim = g.pitch_limit_rad, g.integral_limit_rad
        self.pid = PID(g.kp, g.ki, g.kd, -lim, lim, -ilim, ilim)

    def reset(self, pitch_trim_rad: float = 0.0) -> None:
        """Clear the integrator (optionally to a known level-flight pitch)."""
        self.pid.reset(pitch_trim_rad)

    def update(self, state: AircraftState, alt_cmd_m: float, dt_s: float) -> float:
        """Pitch command, rad, to reach/hold ``alt_cmd_m`` (height above the origin, m)."""
        climb_rate_m_s = -float(state.vel_ned_m_s[2])
        return self.pid.update(alt_cmd_m - state.alt_m, dt_s, rate=climb_rate_m_s)


@dataclass
class HeadingGains:
    """Gains of :class:`HeadingHold`."""

    kp: float = 1.0
    """Roll command per rad of heading error, rad/rad."""
    roll_limit_rad: float = math.radians(30.0)
    """Roll commands are clipped to +-this, rad."""


class HeadingHold:
    """Heading (or ground course) -> roll command: proportional on the wrapped heading error."""

    def __init__(self, gains: HeadingGains | None = None) -> None:
        self.gains = gains if gains is not None else HeadingGains()

    def update(self, state: AircraftState, heading_cmd_rad: float, use_course: bool = False) -> float:
        """Roll command, rad. use_course: steer the ground track (from vel_ned_m_s) instead of the yaw."""
        vel = state.vel_ned_m_s
        current = math.atan2(float(vel[1]), float(vel[0])) if use_course else state.yaw_rad
        error = (heading_cmd_rad - current + math.pi) % (2.0 * math.pi) - math.pi
        lim = self.gains.roll_limit_rad
        return min(lim, max(-lim, self.gains.kp * error))
