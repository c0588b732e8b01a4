"""flightsim.policy_io: the observation builder and the command -> attitude mapping, against hand-computed answers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightsim.policy_io import (
    OBS_DIM_PAPER,
    AttitudeCommander,
    AttitudeSetpoints,
    CommandConfig,
    ObservationConfig,
    build_observations,
    coordinated_bank_rad,
    discrete_to_command,
    max_yaw_rate_rad_s,
    obs_dim,
    observation_names,
    ray_directions_body,
    ray_hits_body_m,
    traffic_observation,
    traffic_slots_of,
)
from flightsim.rays import RayLayout

G = 9.80665
LAYOUT = RayLayout.make()  # the paper's 15 rays: planes 0, +30, -30 deg; azimuths -70, -35, 0, 35, 70
AHEAD = 2  # level plane, azimuth 0
RIGHT_35 = 3


def obs_of(
    euler_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
    vel: tuple[float, float, float] = (23.0, 0.0, 0.0),
    pos: tuple[float, float, float] = (0.0, 0.0, -100.0),
    cp: tuple[float, float, float] = (100.0, 0.0, -100.0),
    ray_distance_m: np.ndarray | None = None,
    frame: str = "heading",
) -> np.ndarray:
    d = np.full(15, 250.0) if ray_distance_m is None else ray_distance_m
    hits = ray_hits_body_m(d, LAYOUT.dirs_body)
    cfg = ObservationConfig(frame=frame)  # type: ignore[arg-type]
    return build_observations(vel, pos, np.radians(euler_deg), cp, hits, cfg, dtype=np.float64)


def part(o: np.ndarray, name: str) -> np.ndarray:
    names = observation_names()
    i = names.index(f"{name}_x")
    return o[i : i + 3]


def test_layout_and_names() -> None:
    names = observation_names()
    assert obs_dim() == OBS_DIM_PAPER == 54 == len(names) == len(set(names))
    assert names[:9] == tuple(f"{g}_{a}" for g in ("vel", "cp_rel", "cp_dir") for a in "xyz")
    assert names[9:12] == ("ray00_x", "ray00_y", "ray00_z") and names[-1] == "ray14_z"
    assert obs_dim(3) == 18 and len(observation_names(3)) == 18


def test_ray_directions_match_the_simulator_layout() -> None:
    np.testing.assert_array_equal(ray_directions_body(), LAYOUT.dirs_body)
    custom = RayLayout.make(planes_deg=(0.0, 45.0), per_plane=3, half_angle_deg=60.0)
    np.testing.assert_array_equal(ray_directions_body((0.0, 45.0), 3, 60.0), custom.dirs_body)


@pytest.mark.parametrize("frame", ["heading", "body"])
def test_checkpoint_straight_ahead_is_x_in_level_flight(frame: str) -> None:
    o = obs_of(cp=(100.0, 0.0, -100.0), frame=frame)
    np.testing.assert_allclose(part(o, "cp_dir"), [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(part(o, "cp_rel"), [100.0 / 500.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(part(o, "vel"), [23.0 / 30.0, 0.0, 0.0], atol=1e-12)


def test_heading_frame_turns_with_the_yaw() -> None:
    # flying east: a checkpoint east is ahead, one north is to the left (-y), one above is -z
    east = (0.0, 0.0, 90.0)
    np.testing.assert_allclose(part(obs_of(east, cp=(0.0, 100.0, -100.0)), "cp_dir"), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(part(obs_of(east, cp=(100.0, 0.0, -100.0)), "cp_dir"), [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(part(obs_of(east, cp=(0.0, 0.0, -130.0)), "cp_rel"), [0, 0, -30 / 500], atol=1e-12)
    # the ground velocity east, climbing 2 m/s: forward 23, climb as -z
    o = obs_of(east, vel=(0.0, 23.0, -2.0))
    np.testing.assert_allclose(part(o, "vel"), [23 / 30, 0, -2 / 30], atol=1e-12)


def test_heading_frame_ignores_roll_and_pitch_for_checkpoint_and_velocity() -> None:
    level = obs_of((0.0, 0.0, 30.0), cp=(50.0, 80.0, -120.0))
    banked = obs_of((40.0, 20.0, 30.0), cp=(50.0, 80.0, -120.0))
    np.testing.assert_allclose(level[:9], banked[:9], atol=1e-12)
    # ... but the body frame sees the checkpoint move: ahead and level shows up below in a climb
    body = obs_of((0.0, 30.0, 0.0), cp=(100.0, 0.0, -100.0), frame="body")
    np.testing.assert_allclose(
        part(body, "cp_dir"), [math.cos(math.radians(30)), 0, math.sin(math.radians(30))], atol=1e-12
    )


def test_ray_hit_50_m_ahead_is_a_fifth_of_the_range() -> None:
    d = np.full(15, 250.0)
    d[AHEAD] = 50.0
    o = obs_of(ray_distance_m=d)
    np.testing.assert_allclose(part(o, f"ray{AHEAD:02d}"), [0.2, 0.0, 0.0], atol=1e-12)
    # a ray that hits nothing is its unit direction (range / range); 35 deg right in the level plane
    c, s = math.cos(math.radians(35)), math.sin(math.radians(35))
    np.testing.assert_allclose(part(o, f"ray{RIGHT_35:02d}"), [c, s, 0.0], atol=1e-12)
    # nose 30 deg up: in the heading frame that ray points 30 deg up; in the body frame it stays on x
    up = obs_of((0.0, 30.0, 0.0), ray_distance_m=d)
    c30, s30 = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(part(up, f"ray{AHEAD:02d}"), [0.2 * c30, 0.0, -0.2 * s30], atol=1e-12)
    np.testing.assert_allclose(part(obs_of((0.0, 30.0, 0.0), ray_distance_m=d, frame="body"), "ray02"), [0.2, 0, 0])


def test_ray_along_the_right_wing_dips_in_a_right_bank() -> None:
    hits = np.zeros((15, 3))
    hits[0] = [0.0, 100.0, 0.0]  # a 100 m hit along body +y
    o = build_observations(
        [23.0, 0, 0], [0, 0, -100.0], np.radians([45.0, 0, 0]), [100.0, 0, -100.0], hits, dtype=np.float64
    )
    r = math.sqrt(0.5) * 100.0 / 250.0
    np.testing.assert_allclose(o[9:12], [0.0, r, r], atol=1e-12)  # right and down


def test_clipping_and_degenerate_checkpoint() -> None:
    far = obs_of(cp=(5000.0, 0.0, -100.0))
    assert part(far, "cp_rel")[0] == pytest.approx(4.0)  # 10 scale units, clipped
    np.testing.assert_allclose(part(far, "cp_dir"), [1.0, 0.0, 0.0])
    on_top = obs_of(cp=(0.0, 0.0, -100.0))
    np.testing.assert_array_equal(part(on_top, "cp_dir"), [0.0, 0.0, 0.0])
    assert np.all(np.abs(obs_of(vel=(500.0, 0.0, 0.0))) <= 4.0)


def test_vectorised_rows_match_single_uav_calls_and_dtype() -> None:
    rng = np.random.default_rng(0)
    n = 4
    vel, pos, cp = rng.normal(0, 20, (n, 3)), rng.normal(0, 300, (n, 3)), rng.normal(0, 300, (n, 3))
    euler = rng.uniform(-0.6, 0.6, (n, 3))
    hits = ray_hits_body_m(rng.uniform(0, 250, (n, 15)), LAYOUT.dirs_body)
    batch = build_observations(vel, pos, euler, cp, hits)
    assert batch.shape == (n, 54) and batch.dtype == np.float32
    for i in range(n):
        np.testing.assert_array_equal(batch[i], build_observations(vel[i], pos[i], euler[i], cp[i], hits[i]))


# --- commands ------------------------------------------------------------------------------------


def test_full_yaw_banks_to_the_limit_and_turns_at_g_tan_phi_over_v() -> None:
    cmd = AttitudeCommander(CommandConfig(bank_limit_deg=45.0), count=3)
    sp = cmd.update([1.0, 0.5, -1.0], [0.0, 0.0, 0.0], 0.1, airspeed_m_s=23.0)
    full = G / 23.0  # tan(45 deg) = 1
    np.testing.assert_allclose(sp.yaw_rate_rad_s, [full, 0.5 * full, -full])
    np.testing.assert_allclose(np.degrees(sp.roll_rad), [45.0, math.degrees(math.atan(0.5)), -45.0])
    assert float(coordinated_bank_rad(23.0, full)) == pytest.approx(math.radians(45.0))
    assert float(max_yaw_rate_rad_s(23.0, CommandConfig())) == pytest.approx(full)


def test_yaw_rate_is_capped_at_100_deg_s() -> None:
    cfg = CommandConfig(bank_limit_deg=80.0)  # g tan(80) / 23 = 2.42 rad/s = 139 deg/s: above the cap
    sp = AttitudeCommander(cfg).update(1.0, 0.0, 0.1, airspeed_m_s=23.0)
    cap = math.radians(100.0)
    assert float(sp.yaw_rate_rad_s[0]) == pytest.approx(cap)
    assert float(sp.roll_rad[0]) == pytest.approx(math.atan(23.0 * cap / G))  # 76.3 deg, inside 80
    # the slow-speed floor: at 3 m/s the relation uses 10 m/s
    slow = AttitudeCommander().update(1.0, 0.0, 0.1, airspeed_m_s=3.0)
    assert float(slow.yaw_rate_rad_s[0]) == pytest.approx(G / 10.0)


def test_pitch_target_integrates_clips_and_caps_its_rate() -> None:
    cmd = AttitudeCommander(CommandConfig(pitch_rate_deg_s=30.0, pitch_limit_deg=45.0, pitch_trim_deg=4.4))
    sp = cmd.update(0.0, 1.0, 0.1)
    assert math.degrees(float(sp.pitch_rad[0])) == pytest.approx(7.4)
    assert math.degrees(float(sp.pitch_rate_rad_s[0])) == pytest.approx(30.0)
    assert math.degrees(float(cmd.update(0.0, 0.0, 0.1).pitch_rad[0])) == pytest.approx(7.4)  # 0 keeps it
    for _ in range(20):
        sp = cmd.update(0.0, 5.0, 0.1)  # commands beyond 1 are clipped
    assert math.degrees(float(sp.pitch_rad[0])) == pytest.approx(45.0)
    assert float(sp.pitch_rate_rad_s[0]) == 0.0  # at the limit the target no longer moves
    fast = AttitudeCommander(CommandConfig(pitch_rate_deg_s=150.0, pitch_trim_deg=0.0))
    assert math.degrees(float(fast.update(0.0, -1.0, 0.1).pitch_rad[0])) == pytest.approx(-10.0)  # 100 deg/s cap
    cmd.reset()
    assert math.degrees(float(cmd.pitch_target_rad[0])) == pytest.approx(4.4)


def test_yaw_target_integrates_wraps_and_is_leashed_to_the_measured_yaw() -> None:
    cmd = AttitudeCommander()
    cmd.reset(yaw_rad=math.radians(179.0))
    sp = cmd.update(1.0, 0.0, 0.1, airspeed_m_s=23.0)
    expected = math.radians(179.0) + 0.1 * G / 23.0 - 2 * math.pi  # past 180 deg: wraps to -pi..pi
    assert float(sp.yaw_rad[0]) == pytest.approx(expected)
    cmd.reset(yaw_rad=0.0)
    for _ in range(100):
        sp = cmd.update(1.0, 0.0, 0.1, airspeed_m_s=23.0, yaw_rad=0.0)  # the aircraft does not turn
    assert math.degrees(float(sp.yaw_rad[0])) == pytest.approx(30.0)


def test_discrete_commands() -> None:
    np.testing.assert_array_equal(discrete_to_command([[0, 1], [2, 1]]), [[-1.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="0, 1 or 2"):
        discrete_to_command([3])


def test_setpoint_quaternion_and_body_rates() -> None:
    def one(roll: float, pitch: float, yaw: float, yaw_rate: float = 0.0, pitch_rate: float = 0.0) -> AttitudeSetpoints:
        a = np.array
        return AttitudeSetpoints(a([roll]), a([pitch]), a([yaw]), a([yaw_rate]), a([pitch_rate]), a([23.0]))

    h = math.sqrt(0.5)
    np.testing.assert_allclose(one(0, 0, math.pi / 2).quaternion_wxyz(), [[h, 0, 0, h]], atol=1e-12)
    np.testing.assert_allclose(one(math.pi / 2, 0, 0).quaternion_wxyz(), [[h, h, 0, 0]], atol=1e-12)
    # a level 45 deg right turn at w rad/s: q = w sin(45), r = w cos(45), p = 0
    w = 0.4
    np.testing.assert_allclose(one(math.pi / 4, 0, 0, yaw_rate=w).body_rates_rad_s(), [[0.0, w * h, w * h]], atol=1e-12)
    # pitching up wings level: q only
    np.testing.assert_allclose(one(0, 0.1, 0, pitch_rate=0.5).body_rates_rad_s(), [[0.0, 0.5, 0.0]], atol=1e-12)


def test_bad_configs_raise() -> None:
    with pytest.raises(ValueError, match="bank_limit_deg"):
        CommandConfig(bank_limit_deg=90.0)
    with pytest.raises(ValueError, match="pitch_trim_deg"):
        CommandConfig(pitch_limit_deg=10.0, pitch_trim_deg=20.0)
    with pytest.raises(ValueError, match="frame"):
        ObservationConfig(frame="ned")  # type: ignore[arg-type]


def test_policy_autopilot_reads_the_preset_as_training_does(tmp_path: Path) -> None:
    from autopilot.policy_pilot import load_preset_configs
    from flightsim.envs.course3d import load_preset
    from flightsim.presets import PresetError

    cmd, obs = load_preset_configs()
    trained = load_preset()
    assert cmd == trained.command and obs == trained.observation
    bad = tmp_path / "bad.toml"
    bad.write_text("[command]\nbank_limt_deg = 30.0\n")
    with pytest.raises(
        PresetError, match=r"bad.toml: command.bank_limt_deg: unknown key \(did you mean 'bank_limit_deg'"
    ):
        load_preset_configs(bad)


# --- traffic slots ----------------------------------------------------------------------------------


def test_traffic_slots_are_the_nearest_aircraft_in_range_in_the_heading_frame() -> None:
    """A UAV heading east (yaw 90 deg) at 23 m/s; aircraft 30 m east (ahead), 50 m north (left), 200 m away
    (out of range), and a NaN row: slots nearest first, empty ones zero."""
    cfg = ObservationConfig(traffic_slots=3, traffic_range_m=150.0, velocity_scale_m_s=30.0)
    pos = np.array([[100.0, 200.0, -120.0]])
    vel = np.array([[0.0, 23.0, 0.0]])
    euler = np.radians([[0.0, 0.0, 90.0]])
    tp = np.array([[[150.0, 200.0, -120.0], [100.0, 230.0, -110.0], [100.0, 400.0, -120.0], [np.nan] * 3]])
    tv = np.array([[[23.0, 0.0, 0.0], [0.0, 23.0, 0.0], [0.0, 0.0, 0.0], [np.nan] * 3]])
    got = traffic_observation(pos, vel, euler, tp, tv, cfg).reshape(3, 7)
    # slot 0: the second aircraft (the nearer), 30 m east (ahead) and 10 m below (z down: +10), at our velocity
    np.testing.assert_allclose(got[0], [30.0 / 150.0, 0.0, 10.0 / 150.0, 0.0, 0.0, 0.0, 1.0], atol=1e-12)
    # slot 1: the first, 50 m north = 50 m to the left (y = -50); flying north at 23 against our east: relative
    # velocity (23, -23) NED = (-23 forward, -23 right) in the frame
    np.testing.assert_allclose(got[1], [0.0, -50.0 / 150.0, 0.0, -23.0 / 60.0, -23.0 / 60.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_array_equal(got[2], np.zeros(7))  # 200 m away: beyond the range, and the NaN row
    assert traffic_observation(pos, vel, euler, tp[:, :0], tv[:, :0], cfg).shape == (1, 21)
    # the body frame: rolled 90 deg right, the right wing (body y) points down, so an aircraft 10 m below
    # is at body y = +10; its climb of 5 m/s (NED -5 down) is body y -5
    body = ObservationConfig(frame="body", traffic_slots=1)
    got = traffic_observation(np.zeros((1, 3)), np.zeros((1, 3)), np.radians([[90.0, 0.0, 0.0]]),
                              np.array([[[0.0, 0.0, 10.0]]]), np.array([[[0.0, 0.0, -5.0]]]), body)  # fmt: skip
    np.testing.assert_allclose(got[0], [0.0, 10.0 / 150.0, 0.0, 0.0, -5.0 / 60.0, 0.0, 1.0], atol=1e-12)


def test_traffic_slots_extend_the_observation_and_its_names() -> None:
    assert obs_dim(15, 3) == 54 + 21 and len(observation_names(15, 3)) == 75
    names = observation_names(15, 2)
    assert names[:54] == observation_names() and names[54:61] == tuple(
        f"nbr0_{c}" for c in ("x", "y", "z", "vx", "vy", "vz", "seen")
    )
    assert traffic_slots_of(names) == 2 and traffic_slots_of(observation_names()) == 0
    cfg = ObservationConfig(traffic_slots=2)
    args = (np.array([23.0, 0, 0]), np.array([0.0, 0, -100]), np.zeros(3), np.array([100.0, 0, -100]),
            np.zeros((15, 3)), cfg)  # fmt: skip
    with pytest.raises(ValueError, match="traffic"):
        build_observations(*args)
    tp, tv = np.array([[40.0, 0.0, -100.0]]), np.zeros((1, 3))
    full = build_observations(*args, traffic_pos_ned_m=tp, traffic_vel_ned_m_s=tv)
    assert full.shape == (68,) and full.dtype == np.float32
    np.testing.assert_array_equal(full[:54], build_observations(*args[:5], ObservationConfig()))
    np.testing.assert_allclose(full[54:], [40 / 150, 0, 0, -23 / 60, 0, 0, 1] + [0] * 7, atol=1e-7)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="traffic_slots"):
            ObservationConfig(traffic_slots=bad)  # type: ignore[arg-type]
