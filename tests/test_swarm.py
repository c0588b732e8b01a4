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


# --- skipping the checks where nothing can happen ----------------------------------------------


def _dense_scenario() -> Scenario:
    """Twelve UAVs a few metres apart among thin towers, spheres and boxes, near the ground, the
    ceiling and the world's bounds: random controls make them hit all of it."""
    rng = np.random.default_rng(11)
    obs: list[dict[str, Any]] = []
    for k in range(45):
        c = [float(rng.uniform(-50, 300)), float(rng.uniform(-120, 120))]
        if k % 3 == 0:
            obs.append({"shape": "box", "center_ned_m": [*c, -60.0], "size_m": [6.0, 6.0, 120.0],
                        "rotation_deg": float(rng.uniform(0, 90))})  # fmt: skip
        elif k % 3 == 1:
            obs.append({"shape": "cylinder", "center_ned_m": [*c, -50.0], "radius_m": 3.0, "height_m": 100.0})
        else:
            obs.append({"shape": "sphere", "center_ned_m": [*c, -float(rng.uniform(40, 90))], "radius_m": 5.0})
    starts = [
        {"pos_ned_m": [-100.0 + 6.0 * (i // 4), -12.0 + 7.0 * (i % 4), -60.0 - 3.0 * (i % 3)],
         "heading_deg": float(rng.uniform(-30, 30))}
        for i in range(12)
    ]  # fmt: skip
    return parse_scenario({
        "name": "dense", "seed": 5, "origin": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 400.0},
        "world": {"north_m": [-300.0, -70.0], "east_m": [-150.0, 150.0], "ceiling_m": 110.0},
        "obstacles": obs, "fleet": {"count": 12, "min_separation_m": 3.0, "starts": starts},
        "wind": {"mean_ned_m_s": [1.0, 2.0, 0.0], "turbulence_severity": 3, "turbulence_wind_20ft_m_s": 6.0},
        "course": {"goal": {"pos_ned_m": [-200.0, 0.0, -60.0], "radius_m": 30.0}},
    })  # fmt: skip


def _record(st: Any) -> list[Any]:
    t = st.truth
    arrays = (t.pos_ned_m, t.vel_ned_m_s, t.euler_rad, t.rot_ned_body, t.alive, st.readings.gyro_rad_s,
              st.rays.distance_m, st.rays.hit_kind, st.rays.hit_index)  # fmt: skip
    contacts = [(c.kind, c.uav, c.other, c.point_ned_m.tobytes(), c.depth_m, c.swept, c.time_frac) for c in st.contacts]
    events = [(e.time_s, e.uav, e.kind, e.detail) for e in st.events]
    return [t.time_s, *(a.tobytes() for a in arrays), contacts, events]


def test_skipped_checks_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """The steps whose check the free margin skips hide no contact and no boundary event: bit for bit
    the steps of a swarm that checks every physics step (held controls and a Controller alike)."""

    def run() -> tuple[list[list[Any]], int]:
        sw = Swarm(_dense_scenario())
        rng = np.random.default_rng(1)
        out, skipped = [], 0
        within = sw._within_free_margin

        def counting(raw: np.ndarray) -> bool:
            nonlocal skipped
            ok = within(raw)
            skipped += ok
            return ok

        sw._within_free_margin = counting  # type: ignore[method-assign]
        for k in range(120):
            c = np.column_stack([rng.uniform(-0.6, 0.6, (12, 3)), rng.uniform(0.4, 1.0, 12)])
            st = sw.step(c) if k % 2 else sw.step(lambda s, c=c: c + 0.01 * np.sin(s.pos_ned_m[:, :1]))
            out.append(_record(st))
        return out, skipped

    fast, skipped = run()
    monkeypatch.setattr(Swarm, "_within_free_margin", lambda self, raw: False)  # check every physics step
    every, not_skipped = run()
    assert not_skipped == 0 and skipped > 300  # the margins really skipped checks
    assert fast == every
    kinds = {c[0] for step in every for c in step[-2]} | {e[2] for step in every for e in step[-1]}
    assert {"obstacle", "uav", "ground", "collision", "out_of_bounds"} <= kinds


def _raw_ft(origin: Any, ned: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Raw poses (N, 6) as Swarm reads them (lat, lon deg, alt ft, Euler rad) at NED positions (N, 3)."""
    lat, lon, h = origin.ned_to_geodetic(ned)
    return np.column_stack([lat, lon, h / 0.3048, rng.uniform(-3.0, 3.0, (len(ned), 3))])


def _set_reference(sw: Swarm, raw_ft: np.ndarray, margin_m: float) -> None:
    sw._free_ref = raw_ft
    sw._free_h_max_m = float(raw_ft[:, 2].max()) * 0.3048
    sw._free_m = margin_m


def test_the_geodetic_motion_bound_covers_the_ned_motion() -> None:
    """Wherever _within_free_margin says yes, every UAV is closer to its reference pose than the
    margin in NED metres (random moves in every direction, near the equator and far north)."""
    rng = np.random.default_rng(9)
    yes = 0
    for lat in (0.5, 47.4, 78.0):
        sw = Swarm(_scenario(origin={"lat_deg": lat, "lon_deg": 8.0, "alt_m": 400.0}))
        o = sw.origin
        for _ in range(300):
            ref_ned = rng.uniform([-3000.0, -3000.0, -600.0], [3000.0, 3000.0, -20.0], (2, 3))
            moved = ref_ned + rng.normal(size=(2, 3)) * rng.uniform(0.0, 30.0, (2, 1))
            _set_reference(sw, _raw_ft(o, ref_ned, rng), float(rng.uniform(1.0, 80.0)))
            raw = _raw_ft(o, moved, rng)
            if sw._within_free_margin(raw):
                yes += 1
                dist = np.linalg.norm(o.rows_to_ned(raw[:, :3] * [1.0, 1.0, 0.3048]) - ref_ned, axis=1)
                assert dist.max() < sw._free_m
        # and the bound is not loose: a 10 m move north fits a 10.2 m margin (a 1 % wider bound at the equator)
        _set_reference(sw, _raw_ft(o, np.array([[0.0, 0.0, -100.0], [0.0, 50.0, -100.0]]), rng), 10.2)
        ahead = _raw_ft(o, np.array([[10.0, 0.0, -100.0], [10.0, 50.0, -100.0]]), rng)
        assert sw._within_free_margin(ahead)
        ahead[1, 4] = np.nan  # a non-finite attitude is never skipped: the check then raises
        assert not sw._within_free_margin(ahead)
    assert yes > 150


class _FailingFdm:
    """An FGFDMExec stand-in whose run() fails; everything else is the real one's."""

    def __init__(self, fdm: Any, fail: Any) -> None:
        self._fdm, self._fail = fdm, fail

    def run(self) -> bool:
        return bool(self._fail())

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fdm, name)

    def __getitem__(self, key: str) -> Any:
        return self._fdm[key]


def test_a_failing_jsbsim_step_raises_naming_the_uav() -> None:
    import jsbsim

    sw = Swarm(_scenario())
    ac = sw.aircraft[1]
    ac._fdm = _FailingFdm(ac.fdm, lambda: False)
    with pytest.raises(AircraftError, match=r"uav1.*run\(\) returned false"):
        sw.step()
    with pytest.raises(AircraftError, match="uav1.*already failed"):
        sw.step()

    def boom() -> bool:
        raise jsbsim.BaseError("boom")

    sw = Swarm(_scenario())
    ac = sw.aircraft[0]
    ac._fdm = _FailingFdm(ac.fdm, boom)
    with pytest.raises(AircraftError, match="uav0.*JSBSim raised during a step: boom"):
        sw.step()
    assert ac.failure is not None and "boom" in ac.failure


def test_within_margin_kernel_is_the_numpy_test() -> None:
    """swarm._within_margin (compiled) decides as the numpy version of Swarm._within_free_margin did."""
    import math

    from flightsim.swarm import _HUGE, _N_MAX_M, _RAD_PER_DEG, M_PER_FT, _within_margin

    def numpy_test(raw: np.ndarray, ref: np.ndarray, h_max_m: float, free_m: float) -> bool:
        d = np.abs(raw - ref).max(axis=0).tolist()
        dh_m = d[2] * M_PER_FT
        reach = dh_m + (_N_MAX_M + max(0.0, h_max_m + dh_m)) * _RAD_PER_DEG * (d[0] + d[1])
        return bool(reach < free_m and -_HUGE < d[3] + d[4] + d[5] < _HUGE)

    rng = np.random.default_rng(5)
    seen = set()
    for k in range(5000):
        n = 1 + k % 7
        ref = np.column_stack([47.0 + rng.normal(0, 1e-3, n), 8.0 + rng.normal(0, 1e-3, n),
                               rng.uniform(-50.0, 2000.0, n), rng.uniform(-3, 3, (n, 3))])  # fmt: skip
        raw = ref + rng.normal(0.0, [1e-6, 1e-6, 1.0, 0.1, 0.1, 0.1], (n, 6)) * rng.choice([0.1, 1.0, 10.0])
        if k % 13 == 0:
            raw[rng.integers(n), rng.integers(6)] = (math.nan, math.inf, -math.inf)[k % 3]
        h_max, free_m = float(ref[:, 2].max()) * M_PER_FT, float(rng.uniform(0.0, 3.0))
        want = numpy_test(raw, ref, h_max, free_m)
        assert _within_margin(raw, ref, h_max, free_m) == want, k
        seen.add(want)
    assert seen == {True, False}
