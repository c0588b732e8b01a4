"""Swarm: lockstep timing, determinism, collisions with crash and freeze, boundary events, rays per step."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from flightsim.aircraft import Aircraft, AircraftError
from flightsim.pilot import CheckpointPilot
from flightsim.rays import HIT_OBSTACLE
from flightsim.scenario import Scenario, parse_scenario
from flightsim.swarm import Swarm


def _scenario(**over: Any) -> Scenario:
    d: dict[str, Any] = {
        "name": "t",
        "seed": 3,
        "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0},
        "world": {"north_m": [-500.0, 2000.0], "east_m": [-500.0, 500.0], "ceiling_m": 400.0},
        "fleet": {
            "count": 2,
            "starts": [
                {"pos_ned_m": [0.0, 0.0, -100.0], "heading_deg": 0.0},
                {"pos_ned_m": [0.0, 60.0, -100.0], "heading_deg": 0.0},
            ],
        },
        "course": {"goal": {"pos_ned_m": [1500.0, 0.0, -100.0], "radius_m": 30.0}},
    }
    d.update(over)
    return parse_scenario(d)


def _level(swarm: Swarm) -> CheckpointPilot:
    pilot = CheckpointPilot(swarm)
    p = swarm.pos_ned_m.copy()
    p[:, 0] += 5000.0  # straight ahead, same altitude
    pilot.set_targets(p)
    return pilot


def test_step_is_one_control_period_of_physics_steps() -> None:
    sw = Swarm(_scenario())
    assert sw.substeps == 12
    st = sw.step()
    assert st.truth.time_s == pytest.approx(0.1)
    assert sw.steps == 12
    for _ in range(9):
        st = sw.step()
    assert st.truth.time_s == pytest.approx(1.0)
    assert all(ac.time_s == pytest.approx(1.0) for ac in sw.aircraft)


def test_deterministic_for_a_seed_bitwise() -> None:
    def run(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        scn = _scenario(
            wind={"mean_ned_m_s": [2.0, -3.0, 0.0], "turbulence_severity": 3, "turbulence_wind_20ft_m_s": 8.0}
        )
        sw = Swarm(scn, seed=seed)
        pilot = _level(sw)
        pos, gyro, rays = [], [], []
        for _ in range(30):
            st = sw.step(pilot)
            pos.append(st.truth.pos_ned_m)
            gyro.append(st.readings.gyro_rad_s)
            rays.append(st.rays.distance_m)
        return np.array(pos), np.array(gyro), np.array(rays)

    a, b, c = run(5), run(5), run(6)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)
    # another seed: other sensor noise and other gusts
    assert not np.array_equal(a[1], c[1])
    assert not np.array_equal(a[0], c[0])


def test_obstacle_collision_crashes_and_freezes() -> None:
    wall = {"shape": "box", "center_ned_m": [150.0, 0.0, -100.0], "size_m": [2.0, 40.0, 60.0]}
    sw = Swarm(_scenario(obstacles=[wall]))
    pilot = _level(sw)
    events = []
    for _ in range(100):
        st = sw.step(pilot)
        events += st.events
        if not st.truth.alive[0]:
            break
    crash = [e for e in events if e.kind == "collision"]
    assert [(e.uav, e.detail) for e in crash] == [(0, "obstacle 0 (box)")]
    # it hit the wall's near face (north = 149) with its nose: the centre is half a length short
    assert 145.0 < st.truth.pos_ned_m[0, 0] < 150.0
    frozen = st.truth.pos_ned_m[0].copy()
    st2 = sw.step(pilot)
    assert np.array_equal(st2.truth.pos_ned_m[0], frozen)
    assert np.array_equal(st2.truth.vel_ned_m_s[0], np.zeros(3))
    assert st2.truth.alive[1] and st2.truth.pos_ned_m[1, 0] > st.truth.pos_ned_m[1, 0]


def test_uav_uav_collision_crashes_both() -> None:
    starts = [
        {"pos_ned_m": [0.0, 0.0, -100.0], "heading_deg": 90.0},
        {"pos_ned_m": [0.0, 80.0, -100.0], "heading_deg": 270.0},
    ]
    scn = _scenario(fleet={"count": 2, "starts": starts})
    sw = Swarm(scn)
    pilot = CheckpointPilot(sw)
    pilot.set_targets(np.array([[0.0, 1000.0, -100.0], [0.0, -1000.0, -100.0]]))
    events = []
    for _ in range(40):
        events += sw.step(pilot).events
    kinds = sorted((e.uav, e.detail) for e in events if e.kind == "collision")
    assert kinds == [(0, "UAV 1"), (1, "UAV 0")]
    t_hit = events[0].time_s
    # closing at ~46 m/s over 80 m minus the airframe length
    assert 1.3 < t_hit < 1.9


def test_ground_collision() -> None:
    sw = Swarm(_scenario(fleet={"count": 1, "starts": [{"pos_ned_m": [0.0, 0.0, -30.0]}]}))
    pilot = CheckpointPilot(sw)
    pilot.set_targets(np.array([[3000.0, 0.0, 200.0]]))  # a target underground: it dives
    details = []
    for _ in range(200):
        details += [e.detail for e in sw.step(pilot).events if e.kind == "collision"]
        if details:
            break
    assert details == ["ground"]


def test_out_of_bounds_event_once() -> None:
    scn = _scenario(
        world={"north_m": [-500.0, 150.0], "east_m": [-500.0, 500.0], "ceiling_m": 400.0},
        course={"goal": {"pos_ned_m": [100.0, 0.0, -100.0], "radius_m": 30.0}},
    )
    sw = Swarm(scn)
    pilot = _level(sw)
    out = []
    for _ in range(100):
        out += [e for e in sw.step(pilot).events if e.kind == "out_of_bounds"]
    assert sorted(e.uav for e in out) == [0, 1]
    assert all(140.0 < float(e.detail.strip("at []").split(",")[0]) < 160.0 for e in out)


def test_rays_see_an_obstacle_ahead_at_the_analytic_distance() -> None:
    box = {"shape": "box", "center_ned_m": [200.0, 0.0, -100.0], "size_m": [20.0, 20.0, 20.0]}
    sw = Swarm(_scenario(obstacles=[box], fleet={"count": 1, "starts": [{"pos_ned_m": [0.0, 0.0, -100.0]}]}))
    st = sw.reset()
    level_centre = 2  # plane 0 (level), middle of 5 rays: straight ahead
    nose = sw.world.airframe.nose_ned_m(st.truth.pos_ned_m, st.truth.rot_ned_body)[0]
    rot = st.truth.rot_ned_body[0]
    ahead = rot @ np.array([1.0, 0.0, 0.0])
    # the analytic hit of the centre ray on the face north = 190
    t = (190.0 - nose[0]) / ahead[0]
    assert st.rays.hit_kind[0, level_centre] == HIT_OBSTACLE
    assert st.rays.distance_m[0, level_centre] == pytest.approx(t, abs=1e-6)


def test_wind_is_ground_minus_air_velocity() -> None:
    sw = Swarm(_scenario(wind={"mean_ned_m_s": [4.0, -2.0, 0.0]}))
    pilot = _level(sw)
    for _ in range(20):
        sw.step(pilot)
    for s in sw.states():
        np.testing.assert_allclose(s.vel_ned_m_s - s.vel_air_ned_m_s, [4.0, -2.0, 0.0], atol=1e-3)


def test_rejects_2d_scenarios_and_bad_count() -> None:
    planar = parse_scenario(
        {
            "name": "p",
            "origin": {"lat_deg": 0.0, "lon_deg": 0.0},
            "world": {"dimension": 2, "north_m": [0.0, 10.0], "east_m": [0.0, 10.0]},
            "fleet": {"count": 1, "starts": [{"pos_ned_m": [1.0, 1.0]}]},
            "course": {"goal": {"pos_ned_m": [9.0, 9.0], "radius_m": 1.0}},
        }
    )
    with pytest.raises(ValueError, match="2D"):
        Swarm(planar)
    with pytest.raises(ValueError, match="count must be in 1..2"):
        Swarm(_scenario(), count=3)


def test_truth_matches_the_full_aircraft_states() -> None:
    sw = Swarm(_scenario(wind={"mean_ned_m_s": [3.0, 1.0, 0.0]}))
    pilot = _level(sw)
    for _ in range(15):
        st = sw.step(pilot)
    for i, s in enumerate(sw.states()):
        np.testing.assert_allclose(st.truth.pos_ned_m[i], s.pos_ned_m, atol=0)
        np.testing.assert_allclose(st.truth.vel_ned_m_s[i], s.vel_ned_m_s, rtol=1e-12)
        np.testing.assert_allclose(st.truth.body_rates_rad_s[i], s.body_rates_rad_s, rtol=1e-12)
        np.testing.assert_allclose(st.truth.specific_force_body_m_s2[i], s.specific_force_body_m_s2, rtol=1e-12)
        assert st.truth.airspeed_m_s[i] == pytest.approx(s.airspeed_m_s, rel=1e-12)
        np.testing.assert_allclose(st.truth.euler_rad[i], s.euler_rad, atol=0)


def test_non_finite_controls_raise_naming_the_uav() -> None:
    sw = Swarm(_scenario())
    c = np.zeros((2, 4))
    c[1, 0] = np.nan
    with pytest.raises(AircraftError, match="uav1.*non-finite control"):
        sw.step(c)
    # huge but finite commands take the checked path and are clipped, as Aircraft.set_controls does
    sw = Swarm(_scenario())
    c = np.full((2, 4), 1e305)
    sw.step(c)
    assert all(np.isfinite(s.throttle) for s in sw.states())


def test_replaced_aircraft_are_picked_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """The autopilot parks and launches UAVs by replacing Swarm.aircraft[i] and setting alive."""
    sw = Swarm(_scenario())
    sw.step()
    old = sw.aircraft[1]
    sw.aircraft[1] = Aircraft(
        name="uav1", origin=sw.origin, pos_ned_m=[0.0, 200.0, -120.0], heading_rad=0.0,
        airspeed_m_s=23.0, physics_hz=sw.physics_hz,
    )  # fmt: skip
    sw._read_poses()
    np.testing.assert_allclose(sw.pos_ned_m[1], [0.0, 200.0, -120.0], atol=1e-6)
    t_old = old.time_s
    st = sw.step()
    assert old.time_s == t_old  # the replaced aircraft is no longer stepped
    assert sw.aircraft[1].time_s == pytest.approx(0.1)
    assert st.truth.pos_ned_m[1, 0] > 1.0  # the new one flies north from its start
    sw.alive[1] = False  # parked: frozen where it is, not stepped
    frozen = sw.pos_ned_m[1].copy()
    st = sw.step()
    np.testing.assert_array_equal(st.truth.pos_ned_m[1], frozen)


def test_truth_is_bitwise_kinematics_raw() -> None:
    sw = Swarm(_scenario(wind={"mean_ned_m_s": [3.0, 1.0, 0.0], "turbulence_severity": 2}))
    pilot = _level(sw)
    for _ in range(5):
        st = sw.step(pilot)
    k = np.array([ac.kinematics_raw() for ac in sw.aircraft])
    np.testing.assert_array_equal(st.truth.vel_ned_m_s, k[:, 0:3])
    np.testing.assert_array_equal(st.truth.body_rates_rad_s, k[:, 3:6])
    np.testing.assert_array_equal(st.truth.specific_force_body_m_s2, k[:, 6:9])
    np.testing.assert_array_equal(st.truth.airspeed_m_s, k[:, 9])
