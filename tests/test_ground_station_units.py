"""Ground station and policy autopilot pieces without a SITL: tlog, live view, the MAVLink observation,
mission geodesy, and `swarm fly`'s one-line refusals of bad input."""

from __future__ import annotations

import hashlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.policy_pilot import (  # noqa: E402
    GuidancePolicy,
    Telemetry,
    course3d_spec,
    guidance_weights,
    observation_from_telemetry,
)
from ground_station.live import LiveView, render_table  # noqa: E402
from ground_station.tlog import TlogWriter  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def write_tiny_policy(
    path: Path, obs_dim: int = 54, spec: dict | None = None, weights: tuple[np.ndarray, np.ndarray] | None = None
) -> Path:
    """A Course3D actor as ONNX: tanh(obs @ W + b), the linear guidance weights or ``weights``, plus its sidecar."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    if weights is not None:
        w, b = weights
    else:
        w, b = guidance_weights() if obs_dim == 54 else (np.zeros((obs_dim, 2)), np.zeros(2))
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "W"], ["xw"]), helper.make_node("Add", ["xw", "b"], ["z"]),
         helper.make_node("Tanh", ["z"], ["action"])],
        "actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])],
        [numpy_helper.from_array(w.astype(np.float32), "W"), numpy_helper.from_array(b.astype(np.float32), "b")],
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    blob = model.SerializeToString()
    onnx.checker.check_model(model)
    path.write_bytes(blob)
    meta = {
        "format": "swarm-policy/1", "env": "course3d", "algo": "guidance", "spec": spec or course3d_spec(),
        "onnx_sha256": hashlib.sha256(blob).hexdigest(),
    }  # fmt: skip
    path.with_name(path.name + ".json").write_text(json.dumps(meta))
    return path


def test_tlog_is_read_by_pymavlink(tmp_path: Path) -> None:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(tmp_path / "f.tlog") as t:
        t.write(M.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3).pack(mav), 1_700_000_000_000_000)
        t.write(M.MAVLink_local_position_ned_message(100, 1.0, 2.0, -3.0, 0, 0, 0).pack(mav), 1_700_000_000_100_000)
    conn = mavutil.mavlink_connection(str(tmp_path / "f.tlog"))
    a, b = conn.recv_match(), conn.recv_match()
    assert a.get_type() == "HEARTBEAT" and b.get_type() == "LOCAL_POSITION_NED" and b.z == -3.0
    assert abs(b._timestamp - 1_700_000_000.1) < 1e-3  # the 8-byte big-endian microsecond stamp


def test_live_view_renders_in_place_and_as_lines() -> None:
    rows = [{"uav": 1, "progress": "3/15", "mode": "OFFBOARD", "alt_m": 120.0, "speed_m_s": 23.1, "t_s": 40.0,
             "state": "flying"}]  # fmt: skip
    assert "3/15" in render_table(rows, 12.0) and "OFFBOARD" in render_table(rows, 12.0)
    tty = io.StringIO()
    v = LiveView(tty, tty=True)
    v.update(rows, 1.0, force=True)
    v.update(rows, 2.0, force=True)
    assert "\x1b[3F\x1b[J" in tty.getvalue()  # redraws over the previous 3 lines
    plain = io.StringIO()
    LiveView(plain, tty=False).update(rows, 1.0, force=True)
    assert "\x1b" not in plain.getvalue() and plain.getvalue().count("\n") == 1


def test_observation_from_mavlink_equals_the_training_builder() -> None:
    """Truth state of a Course3D core -> the SITL's telemetry encodings -> pilot telemetry -> observation."""
    from autopilot.geo import LocalGeodetic
    from autopilot.ray_frame import ray_quaternions
    from flightsim.envs.course3d import Course3DCore
    from ground_station.sequencer import lla_of_ned

    core = Course3DCore(count=2, seed=3)
    for _ in range(15):  # fly a little: a bank and a climb rate, rays off the nose
        core.step(np.array([[0.6, 0.3], [-0.4, -0.2]]))
    st = core.last_step
    quats = ray_quaternions(core.dirs_body)
    enc, dec = M.MAVLink(None, 1, 1), M.MAVLink(None, 255, 190)
    target, _ = core.course.target()
    for i in range(2):
        t = st.truth
        msgs = [
            M.MAVLink_local_position_ned_message(1000, *t.pos_ned_m[i], *t.vel_ned_m_s[i]),
            M.MAVLink_attitude_message(1000, *t.euler_rad[i], 0.0, 0.0, 0.0),
        ]
        for k, d in enumerate(st.rays.distance_m[i]):
            msgs.append(M.MAVLink_distance_sensor_message(
                1000, 1, 25000, int(d * 100), M.MAV_DISTANCE_SENSOR_LASER, k, M.MAV_SENSOR_ROTATION_CUSTOM, 255,
                0.0, 0.0, [float(x) for x in quats[k]], 100))  # fmt: skip
        tel = Telemetry(15)
        for m in msgs:
            tel.update(dec.parse_buffer(m.pack(enc))[0], 0.0)  # through the wire: float32 and cm
        # the checkpoint as the ground station uploads it and the pilot reads it back
        lat, lon, alt = lla_of_ned(core.scenario.origin, target[i])
        cp = LocalGeodetic(core.scenario.origin).lla_to_ned(round(lat * 1e7) * 1e-7, round(lon * 1e7) * 1e-7, alt)
        assert np.allclose(cp, target[i], atol=0.02)
        obs = observation_from_telemetry(tel, cp, core.preset.observation)
        # tolerance: 1 cm ray quantisation / 250 m, float32 positions and angles, 2 cm mission lat/lon
        np.testing.assert_allclose(obs, core.obs[i], atol=2e-4)


def test_guidance_policy_onnx_matches_numpy(tmp_path: Path) -> None:
    from autopilot.policy_pilot import load_onnx_policy

    pol = load_onnx_policy(write_tiny_policy(tmp_path / "p.onnx"), course3d_spec())
    x = np.random.default_rng(0).uniform(-1, 1, (5, 54)).astype(np.float32)
    np.testing.assert_allclose(pol(x), GuidancePolicy()(x), atol=1e-5)


def _fly(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "swarmcli", "fly", *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=60)  # fmt: skip


@pytest.mark.parametrize("case", ["missing", "mismatch", "count", "speedup"])
def test_fly_bad_input_is_one_line_exit_2(tmp_path: Path, case: str) -> None:
    scn = str(ROOT / "scenarios" / "course3d.toml")
    good = str(write_tiny_policy(tmp_path / "p.onnx"))
    bad = str(write_tiny_policy(tmp_path / "q.onnx", 10, {**course3d_spec(), "obs_dim": 10}))
    args = {
        "missing": [scn, "--policy", str(tmp_path / "nope.onnx")],
        "mismatch": [scn, "--policy", bad],
        "count": [scn, "--policy", good, "--count", "99"],
        "speedup": [scn, "--policy", good, "--speedup", "-1"],
    }[case]
    r = _fly(*args, "--out", str(tmp_path / "out"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("swarm: error:"), r.stderr
    assert not (tmp_path / "out").exists()


def test_the_pilots_traffic_from_adsb_equals_the_in_process_traffic() -> None:
    """Truth of a Course3D core -> the SITL's ADSB_VEHICLE encodings -> the pilot's traffic = the evaluation's."""
    from autopilot.policy_pilot import PilotConfig, PolicyPilot
    from autopilot.telemetry import adsb_vehicles
    from autopilot.traffic import TrafficReport
    from autopilot.vehicle import Vehicle
    from experiments.evaluation import _traffic
    from flightsim.avoidance import AvoidancePilot
    from flightsim.envs.course3d import Course3DCore

    core = Course3DCore(count=3, seed=3)
    for _ in range(15):
        core.step(np.array([[0.6, 0.3], [-0.4, -0.2], [0.0, 0.5]]))
    t = core.last_step.truth
    expected = _traffic(t)  # (3, 3, 6); each UAV's own row NaN
    origin = core.scenario.origin
    enc, dec = M.MAVLink(None, 1, 1), M.MAVLink(None, 255, 190)
    v = Vehicle(0, origin, np.zeros(3), 0.0, 0.0)
    v.traffic = [TrafficReport(j + 1, t.pos_ned_m[j], t.vel_ned_m_s[j]) for j in range(3) if j != 0]
    pilot = PolicyPilot(AvoidancePilot(), PilotConfig(index=0, origin=origin), connection=object())
    att = M.MAVLink_attitude_message(1500, *t.euler_rad[0], 0.0, 0.0, 0.0)
    pos = M.MAVLink_local_position_ned_message(1500, *t.pos_ned_m[0], *t.vel_ned_m_s[0])
    for m in [att, pos, *adsb_vehicles(v)]:
        pilot.tel.update(dec.parse_buffer(m.pack(enc))[0], 0.0)
    got = pilot._traffic()
    assert got.shape == (1, 2, 6)
    # through the wire: 1e-7 deg (~1 cm), mm, cm/s, a track in cdeg (speed x 1e-4 rad), float32 pose
    np.testing.assert_allclose(got[0], expected[0, 1:], atol=0.05)


def test_a_policy_with_traffic_slots_observes_adsb_as_the_env_observes_the_swarm(tmp_path: Path) -> None:
    """A policy file whose spec has 3 traffic slots: swarm fly's check takes it, make_pilots gives its
    pilots 3 slots and ADSB_VEHICLE, and a pilot's observation from the wire's traffic (its own pose
    and velocity from telemetry) is the Course3D env's within the wire's resolution."""
    from autopilot.policy_pilot import make_pilots, observation_from_telemetry
    from autopilot.telemetry import adsb_vehicles
    from autopilot.traffic import TrafficReport
    from autopilot.vehicle import Vehicle
    from deploy.onnx_policy import load_policy
    from flightsim.envs.course3d import Course3DCore
    from flightsim.scenario import load_scenario
    from swarmcli.fly_cmd import _load_policy

    core = Course3DCore(count=4, seed=5, traffic_slots=3)
    path = write_tiny_policy(tmp_path / "t.onnx", core.obs_dim, dict(core.spec.__dict__))
    policy, _, _ = _load_policy(str(path), load_scenario(ROOT / "scenarios" / "course3d.toml"))
    assert isinstance(policy, type(load_policy(path)))
    for _ in range(20):
        core.step(np.array([[0.6, 0.3], [-0.4, -0.2], [0.0, 0.5], [0.2, 0.0]]))
    t = core.last_step.truth
    pilot = make_pilots(policy, 1, origin=core.scenario.origin, ray_range_m=core.scenario.sensors.rays.range_m)[0]
    assert pilot.cfg.observation.traffic_slots == 3 and pilot._hears_traffic()
    enc, dec = M.MAVLink(None, 1, 1), M.MAVLink(None, 255, 190)
    v = Vehicle(0, core.scenario.origin, np.zeros(3), 0.0, 0.0)
    v.traffic = [TrafficReport(j + 1, t.pos_ned_m[j], t.vel_ned_m_s[j]) for j in range(1, 4)]
    att = M.MAVLink_attitude_message(2000, *t.euler_rad[0], 0.0, 0.0, 0.0)
    pos = M.MAVLink_local_position_ned_message(2000, *t.pos_ned_m[0], *t.vel_ned_m_s[0])
    for m in [att, pos, *adsb_vehicles(v)]:
        pilot.tel.update(dec.parse_buffer(m.pack(enc))[0], 0.0)
    pilot.tel.ray_dist_m[:] = core.last_step.rays.distance_m[0]
    pilot.tel.ray_dirs_body[:] = core.dirs_body
    cp, _ = core.course.target()
    obs = observation_from_telemetry(pilot.tel, cp[0], pilot.cfg.observation, pilot._traffic_ned())
    assert obs.shape == (75,)
    assert core.obs[0, 54 + 6 :: 7].tolist() == [1.0, 1.0, 1.0]  # all three in range: the comparison means something
    # 1e-7 deg (~1 cm), mm, cm/s and a cdeg track: ~0.05 m and m/s, over 150 m and 60 m/s
    np.testing.assert_allclose(obs[54:], core.obs[0, 54:], atol=2e-3)
    np.testing.assert_allclose(obs[:54], core.obs[0, :54], atol=2e-3)


def _pilot_on_udp(speed_gains: Any, port: int) -> tuple[Any, Any]:
    """A PolicyPilot (zero action) whose setpoints go out over real UDP to a pymavlink listener on port."""
    from autopilot.policy_pilot import PilotConfig, PolicyPilot
    from flightsim.geodesy import GeodeticOrigin

    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1)
    out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
    cfg = PilotConfig(index=0, origin=GeodeticOrigin(47.0, 8.0, 500.0), speed_gains=speed_gains)
    pilot = PolicyPilot(lambda obs: np.zeros((len(obs), 2)), cfg, connection=out)
    tel = pilot.tel
    tel.pos_ned_m, tel.vel_ned_m_s, tel.euler_rad = np.array([0.0, 0.0, -100.0]), np.array([23.0, 0, 0]), np.zeros(3)
    tel.ray_dist_m[:] = 100.0
    tel.t_pos_s = tel.t_att_s = 1.0
    tel.mission_seq, pilot.items_ned_m = 0, [np.array([500.0, 0.0, -100.0])]
    return pilot, listener


def _setpoint(listener: Any) -> Any:
    m = listener.recv_match(type="SET_ATTITUDE_TARGET", blocking=True, timeout=5.0)
    assert m is not None, "no SET_ATTITUDE_TARGET on the wire"
    return m


def test_the_pilots_thrust_is_course3ds_speed_loop_over_the_wire() -> None:
    """The pilot's SET_ATTITUDE_TARGET carries the thrust of Course3D's PI on airspeed (kp 0.12, ki 0.04,
    integral from the trim 0.65), by hand: airspeed 24 m/s against 23 -> 0.65 - 0.04 * 0.1 - 0.12 = 0.526;
    then 21 m/s: integral 0.646 + 0.008 = 0.654, + 0.24 = 0.894. The thrust field is used (no THROTTLE_IGNORE)."""
    from flightsim.control import AttitudeSpeedGains

    pilot, listener = _pilot_on_udp(AttitudeSpeedGains(), 45311)
    try:
        pilot.tel.airspeed_m_s = 24.0
        pilot._decide(0.0)
        m = _setpoint(listener)
        assert not m.type_mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        assert m.thrust == pytest.approx(0.526, abs=1e-6)
        pilot.tel.airspeed_m_s = 21.0
        pilot._decide(0.1)
        assert _setpoint(listener).thrust == pytest.approx(0.894, abs=1e-6)
        # saturated: far too slow -> full throttle, and the integral does not wind up meanwhile
        pilot.tel.airspeed_m_s = 10.0
        pilot._decide(0.2)
        assert _setpoint(listener).thrust == pytest.approx(1.0)
        pilot.tel.airspeed_m_s = 23.0
        pilot._decide(0.3)
        assert _setpoint(listener).thrust == pytest.approx(0.654, abs=1e-6)
    finally:
        pilot.close()
        listener.close()


def test_the_pilot_without_a_speed_loop_leaves_the_thrust_to_the_vehicle() -> None:
    pilot, listener = _pilot_on_udp(None, 45312)
    try:
        pilot.tel.airspeed_m_s = 24.0
        pilot._decide(0.0)
        m = _setpoint(listener)
        assert m.type_mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and m.thrust == 0.0
    finally:
        pilot.close()
        listener.close()
