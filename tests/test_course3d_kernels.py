"""Course3D's compiled observation and command mapping against the numpy definitions in flightsim.policy_io."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightsim.envs.course3d import Course3DCore
from flightsim.envs.course3d_kernels import observe_kernel, traffic_kernel
from flightsim.policy_io import (
    AttitudeCommander,
    ObservationConfig,
    build_observations,
    ray_directions_body,
    ray_hits_body_m,
    traffic_observation,
)


@pytest.mark.parametrize("frame", ["heading", "body"])
def test_observe_kernel_is_build_observations(frame: str) -> None:
    rng = np.random.default_rng(3)
    cfg = ObservationConfig(frame=frame)  # type: ignore[arg-type]
    dirs = ray_directions_body()
    n, worst, exact = 6, 0.0, 0
    for k in range(400):
        vel = rng.normal(0.0, 20.0, (n, 3))
        pos = rng.normal(0.0, 800.0, (n, 3))
        euler = rng.uniform(-math.pi, math.pi, (n, 3))
        target = pos + rng.normal(0.0, 1500.0 if k % 2 else 100.0, (n, 3))  # some beyond the clip
        target[0] = pos[0]  # on top of its checkpoint: zero direction
        dist = rng.uniform(0.0, cfg.ray_range_m, (n, len(dirs)))
        dist[:, ::4] = cfg.ray_range_m
        want = build_observations(vel, pos, euler, target, ray_hits_body_m(dist, dirs), cfg, np.float32)
        got = np.empty_like(want)
        observe_kernel(vel, pos, euler, target, dist, dirs, frame == "body", cfg.velocity_scale_m_s,
                       cfg.rel_pos_scale_m, cfg.ray_range_m, cfg.clip, got)  # fmt: skip
        worst = max(worst, float(np.abs(got.astype(float) - want.astype(float)).max()))
        exact += int(np.array_equal(got, want))
    # the same arithmetic: equal, up to a float32 rounding flip where another numpy sums in another order
    assert worst <= 1e-6
    assert exact >= 390


def test_commander_kernels_are_attitude_commander_update() -> None:
    """Course3DCore._set_setpoints (two kernels around np.arctan) gives AttitudeCommander.update's roll
    and pitch setpoints and targets, bit for bit."""
    core = Course3DCore(count=6, seed=1)
    rng = np.random.default_rng(4)
    cfg = core.preset.command
    ref = AttitudeCommander(cfg, core.n)
    yaw0 = rng.uniform(-math.pi, math.pi, core.n)
    ref.reset(yaw_rad=yaw0)
    core.commander.reset(yaw_rad=yaw0)
    for k in range(500):
        yc = rng.uniform(-1.5, 1.5, core.n)
        pc = rng.uniform(-1.5, 1.5, core.n)
        airspeed = rng.uniform(5.0, 35.0, core.n)
        yaw = rng.uniform(-4.0, 4.0, core.n)
        if k % 50 == 0:
            yc[0], airspeed[1] = math.nan, math.nan
        sp = ref.update(yc, pc, core.control_dt_s, airspeed_m_s=airspeed, yaw_rad=yaw)
        core._set_setpoints(yc, pc, airspeed, yaw)
        hs = core.holds.setpoints
        assert hs[:, 0].tobytes() == sp.roll_rad.tobytes(), k
        assert hs[:, 1].tobytes() == sp.pitch_rad.tobytes(), k
        assert (hs[:, 2] == cfg.airspeed_cmd_m_s).all()
        assert core.commander.yaw_target_rad.tobytes() == ref.yaw_target_rad.tobytes(), k
        assert core.commander.pitch_target_rad.tobytes() == ref.pitch_target_rad.tobytes(), k


@pytest.mark.parametrize("frame", ["heading", "body"])
def test_traffic_kernel_is_traffic_observation_of_the_other_flying_uavs(frame: str) -> None:
    rng = np.random.default_rng(5)
    cfg = ObservationConfig(frame=frame, traffic_slots=3)  # type: ignore[arg-type]
    n, worst, seen = 6, 0.0, 0
    for _ in range(300):
        pos = rng.normal(0.0, 60.0, (n, 3))  # some beyond the 150 m range, most within
        vel = rng.normal(0.0, 20.0, (n, 3))
        euler = rng.uniform(-math.pi, math.pi, (n, 3))
        alive = rng.random(n) > 0.25
        known = alive[None, :] & ~np.eye(n, dtype=bool)
        tp = np.where(known[..., None], pos[None], np.nan)
        tv = np.where(known[..., None], vel[None] + 1.0, np.nan)  # the traffic's own (true) velocity
        own_vel = vel.copy()
        want = traffic_observation(pos, own_vel, euler, tp, tv, cfg).astype(np.float32)
        got = np.full((n, 4 + 21), 7.0, dtype=np.float32)  # columns before 4 are not the kernel's
        traffic_kernel(pos, own_vel, euler, pos, vel + 1.0, alive, frame == "body", 3, cfg.traffic_range_m,
                       cfg.velocity_scale_m_s, cfg.clip, 4, got)  # fmt: skip
        assert (got[:, :4] == 7.0).all()
        np.testing.assert_array_equal(got[:, 4 + 6 :: 7], want[:, 6::7])  # the same slots filled
        worst = max(worst, float(np.abs(got[:, 4:].astype(float) - want.astype(float)).max()))
        seen += int(want[:, 6::7].sum())
    assert worst < 1e-6  # float32 of values that differ by float64 rounding only
    assert 0.2 * 300 * n * 3 < seen < 0.8 * 300 * n * 3  # both empty and filled slots were compared
