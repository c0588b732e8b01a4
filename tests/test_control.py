"""The hold loops: AttitudeSpeedHold's inlined PID updates against PID.update itself."""

from __future__ import annotations

import math

import numpy as np

from flightsim.control import PID, AttitudeSpeedGains, AttitudeSpeedHold


def _reference(
    hold: AttitudeSpeedHold, x: list[float], roll_cmd: float, pitch_cmd: float, speed_cmd: float, dt_s: float
) -> tuple[float, float, float, float]:
    """AttitudeSpeedHold.update_values as written with PID.update (before the PIDs were inlined)."""
    roll, pitch, p, q, r, beta, vt = x
    g = hold.gains
    cr, sr = math.cos(roll), math.sin(roll)
    roll_rate = p + (q * sr + r * cr) * math.tan(pitch)
    pitch_rate = q * cr - r * sr
    roll_c = min(g.roll_limit_rad, max(-g.roll_limit_rad, roll_cmd))
    pitch_c = min(g.pitch_limit_rad, max(-g.pitch_limit_rad, pitch_cmd))
    aileron = hold.roll_pid.update(roll_c - roll, dt_s, rate=roll_rate)
    elevator = -hold.pitch_pid.update(pitch_c - pitch, dt_s, rate=pitch_rate)
    rudder = hold.beta_pid.update(-beta, dt_s)
    rudder = min(1.0, max(-1.0, rudder + g.yaw_damper_kd * r))
    throttle = hold.speed_pid.update(speed_cmd - vt, dt_s)
    return aileron, elevator, rudder, throttle


def _pid_state(hold: AttitudeSpeedHold) -> list[tuple[float, float | None]]:
    return [(pid.integral, pid._prev_error) for pid in (hold.roll_pid, hold.pitch_pid, hold.beta_pid, hold.speed_pid)]


def test_inlined_attitude_speed_hold_is_bitwise_the_pid_updates() -> None:
    rng = np.random.default_rng(0)
    for gains in (AttitudeSpeedGains(), AttitudeSpeedGains(yaw_damper_kd=0.3, roll_kp=4.0, speed_kp=2.0)):
        fast, ref = AttitudeSpeedHold(gains), AttitudeSpeedHold(gains)
        for k in range(3000):
            # wide ranges so that every loop saturates and winds up in both directions
            x = [float(v) for v in rng.normal(0.0, [0.6, 0.3, 1.0, 1.0, 1.0, 0.2, 8.0]) + [0, 0, 0, 0, 0, 0, 23.0]]
            cmds = [float(v) for v in rng.normal(0.0, [0.8, 0.5, 6.0]) + [0.0, 0.0, 23.0]]
            dt = (1.0 / 120.0, 0.0, 0.05)[k % 3] if k % 17 == 0 else 1.0 / 120.0
            if k % 500 == 0:
                fast.reset()
                ref.reset()
            got = fast.update_values(*x, *cmds, dt)
            want = _reference(ref, x, *cmds, dt)
            assert got == want, k
            assert _pid_state(fast) == _pid_state(ref), k


def test_pid_update_unchanged() -> None:
    pid = PID(kp=2.0, ki=1.0, kd=0.5, out_min=-1.0, out_max=1.0)
    assert pid.update(0.25, 0.1) == 0.5 + 0.025
    assert pid.update(2.0, 0.1) == 1.0  # saturated: no further integration
    assert pid.integral == 0.025
