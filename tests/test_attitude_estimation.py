"""The vehicle's attitude estimate in accelerating flight, and what it does to the SITL's pitch tracking.

Known answers: a straight dive at constant pitch that gains speed has the specific force
f = R^T (a - g) with a along the path; the filter must hold the true pitch when told the speed's
rate (and drifts nose-up by about atan(dV/dt / g) when it is not). Then the whole vehicle (EKF, the
attitude filter, PX4-style loops) against the in-process Course3D hold on the same setpoints.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.ekf import AttitudeFilter, quat_from_euler, quat_to_euler

ROOT = Path(__file__).resolve().parents[1]
G = 9.80665


def _dive_pitch_estimate_deg(pitch_deg: float, speed_rate_m_s2: float, told: bool, seconds: float = 30.0) -> float:
    """Estimated pitch after a straight, wings-level dive at pitch_deg (path along body x) gaining speed."""
    th = math.radians(pitch_deg)
    f = AttitudeFilter(yaw_rad=0.0)
    f.q = quat_from_euler(0.0, th, 0.0)
    dt = 0.025
    v = 23.0
    # body axes: a = (dV/dt, 0, 0); gravity in body axes = g (-sin th, 0, cos th); f = a - g_body
    accel = np.array([speed_rate_m_s2 + G * math.sin(th), 0.0, -G * math.cos(th)])
    for _ in range(int(seconds / dt)):
        f.update(np.zeros(3), accel, v, dt, None, speed_rate_m_s2 if told else 0.0)
        v += speed_rate_m_s2 * dt
    return math.degrees(quat_to_euler(f.q)[1])


@pytest.mark.parametrize("pitch_deg,rate", [(-15.0, 2.0), (-25.0, 3.5), (10.0, -1.5)])
def test_speed_rate_compensation_holds_the_true_pitch(pitch_deg: float, rate: float) -> None:
    assert _dive_pitch_estimate_deg(pitch_deg, rate, told=True) == pytest.approx(pitch_deg, abs=0.05)
    # untold, the estimate settles where the measured 'down' -f / |f| points: the pitch whose gravity
    # direction (-sin, 0, cos) matches (-(dV/dt + g sin th), 0, g cos th)
    th = math.radians(pitch_deg)
    settled = math.degrees(math.atan2(rate + G * math.sin(th), G * math.cos(th)))
    untold = _dive_pitch_estimate_deg(pitch_deg, rate, told=False)
    assert untold == pytest.approx(settled, abs=0.3)
    assert abs(untold - pitch_deg) > 5.0  # what the compensation is for


def _track(setpoint_seq: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """(T, 2) true (altitude m, pitch deg) per decision step in-process and on the SITL vehicle."""
    from autopilot.modes import FlightMode
    from autopilot.sitl import Sitl, SitlConfig
    from flightsim.envs.course3d import Course3DCore, load_preset
    from flightsim.policy_io import AttitudeCommander
    from flightsim.scenario import Wind, load_scenario

    scn = load_scenario(ROOT / "scenarios" / "course3d.toml").model_copy(update={"wind": Wind()})
    core = Course3DCore(scn, count=1, seed=7)
    inproc = []
    for a in setpoint_seq:
        core.step(np.array([a]))
        tr = core.last_step.truth
        inproc.append((-tr.pos_ned_m[0, 2], math.degrees(tr.euler_rad[0, 1])))
    sitl = Sitl(scn, SitlConfig(count=1, air_start=True, port_offset=41, seed=7))
    try:
        v = sitl.vehicles[0]
        cmd = AttitudeCommander(load_preset().command, 1)
        cmd.reset(yaw_rad=sitl.last.truth.euler_rad[:, 2])
        v.set_attitude_target(cmd.update([0.0], [0.0], 0.0).quaternion_wxyz()[0], None, None, v.time_s)
        assert v.set_mode(FlightMode.OFFBOARD) == 0
        per = int(round(sitl.config.control_hz / 10.0))
        out = []
        for a in setpoint_seq:
            e = v.estimate
            sp = cmd.update([a[0]], [a[1]], 0.1, airspeed_m_s=[e.airspeed_m_s], yaw_rad=[e.euler_rad[2]])
            v.set_attitude_target(sp.quaternion_wxyz()[0], None, None, v.time_s)
            for _ in range(per):
                sitl.step()
            tr = sitl.last.truth
            out.append((-tr.pos_ned_m[0, 2], math.degrees(tr.euler_rad[0, 1])))
    finally:
        sitl.close()
    return np.array(inproc), np.array(out)


def test_sitl_vehicle_flies_a_descending_turn_like_the_in_process_hold() -> None:
    # 3 s level, 2 s of full right yaw and -0.3 pitch (the pitch target falls to ~-14 deg), then held
    # 7 s: a dive that gains ~7 m/s. Before the speed-rate compensation the SITL's estimate read ~8 deg
    # nose-up of the truth there, its true pitch fell past -30 deg and it hit the ground at 12 s.
    seq = [(0.0, 0.0)] * 30 + [(1.0, -0.3)] * 20 + [(0.0, 0.0)] * 70
    inproc, sitl = _track(seq)
    # true pitch, deg, from 1 s after the manoeuvre (the SITL's rate loops are slower to get there)
    assert np.abs(sitl[60:, 1] - inproc[60:, 1]).max() < 3.0
    lost_in, lost_sitl = inproc[0, 0] - inproc[-1, 0], sitl[0, 0] - sitl[-1, 0]
    assert lost_in > 40.0 and abs(lost_sitl - lost_in) < 0.25 * lost_in
