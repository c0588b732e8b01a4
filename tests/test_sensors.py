"""Sensor models: noise statistics, constant biases, rates, latency and seeded reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from flightsim.scenario import Gps, Sensors
from flightsim.sensors import SwarmSensors

HZ = 120.0


def _run(sensors: SwarmSensors, seconds: float, n: int) -> list:
    out = []
    for k in range(int(seconds * HZ)):
        t = k / HZ
        pos = np.tile([10.0 * t, 0.0, -100.0], (n, 1))  # flying north at 10 m/s, 100 m up
        vel = np.tile([10.0, 0.0, 0.0], (n, 1))
        out.append(sensors.sample(t, pos, vel, np.zeros((n, 3)), np.tile([0.0, 0.0, -9.81], (n, 1)), np.full(n, 20.0)))
    return out


def test_imu_noise_and_bias_statistics() -> None:
    cfg = Sensors()
    s = SwarmSensors(cfg, count=4, seed=3)
    r = _run(s, 20.0, 4)
    gyro = np.stack([x.gyro_rad_s for x in r])  # (T, N, 3)
    accel = np.stack([x.accel_m_s2 for x in r])
    # the mean error is the constant bias; the spread is the white noise
    np.testing.assert_allclose(
        gyro.mean(axis=0), s.gyro_bias_rad_s, atol=4 * cfg.imu.gyro_noise_rad_s / np.sqrt(len(r))
    )
    assert gyro.std(axis=0) == pytest.approx(np.full((4, 3), cfg.imu.gyro_noise_rad_s), rel=0.05)
    np.testing.assert_allclose(accel.mean(axis=0) - [0, 0, -9.81], s.accel_bias_m_s2, atol=0.01)
    assert accel.std(axis=0) == pytest.approx(np.full((4, 3), cfg.imu.accel_noise_m_s2), rel=0.05)
    # biases differ between UAVs and are of the configured size
    assert np.unique(s.gyro_bias_rad_s.round(9)).size == 12


def test_gps_rate_and_latency() -> None:
    cfg = Sensors(gps=Gps(rate_hz=5.0, latency_s=0.25, pos_noise_h_m=0.0, pos_noise_v_m=0.0, vel_noise_m_s=0.0))
    s = SwarmSensors(cfg, count=1, seed=0)
    r = _run(s, 3.0, 1)
    new = [x for x in r if x.gps_new]
    # fixes measured at 0, 0.2, ... and delivered 0.25 s later, within 3 s: measured 0 .. 2.6
    assert [round(x.gps.time_s, 6) for x in new] == pytest.approx([0.2 * k for k in range(14)])
    for x in new:
        assert x.time_s - x.gps.time_s == pytest.approx(0.25, abs=1 / HZ)
        # noise-free: the position is the truth at the time of measurement, not delivery
        assert x.gps.pos_ned_m[0, 0] == pytest.approx(10.0 * x.gps.time_s)
    assert r[0].gps is None


def test_gps_noise_size() -> None:
    cfg = Sensors()
    s = SwarmSensors(cfg, count=50, seed=1)
    r = _run(s, 10.0, 50)
    fixes = [x.gps for x in r if x.gps_new]
    err = np.stack([f.pos_ned_m - np.array([10.0 * f.time_s, 0.0, -100.0]) for f in fixes])
    sd = err.reshape(-1, 3).std(axis=0)
    assert sd == pytest.approx([cfg.gps.pos_noise_h_m, cfg.gps.pos_noise_h_m, cfg.gps.pos_noise_v_m], rel=0.06)


def test_baro_and_airspeed_hold_between_samples() -> None:
    cfg = Sensors()
    s = SwarmSensors(cfg, count=2, seed=5)
    r = _run(s, 1.0, 2)
    baro = np.stack([x.baro_alt_m for x in r])[:, 0]
    changes = int(np.count_nonzero(np.diff(baro))) + 1
    assert changes == int(cfg.baro.rate_hz)
    assert np.mean(baro) == pytest.approx(100.0 + s.baro_bias_m[0], abs=4 * cfg.baro.noise_m / np.sqrt(changes))


def test_seeded_and_independent_of_fleet_size() -> None:
    a = _run(SwarmSensors(Sensors(), count=3, seed=11), 1.0, 3)
    b = _run(SwarmSensors(Sensors(), count=3, seed=11), 1.0, 3)
    c = _run(SwarmSensors(Sensors(), count=1, seed=11), 1.0, 1)
    d = _run(SwarmSensors(Sensors(), count=3, seed=12), 1.0, 3)
    for x, y, z, w in zip(a, b, c, d, strict=True):
        assert np.array_equal(x.gyro_rad_s, y.gyro_rad_s)
        assert np.array_equal(x.gyro_rad_s[:1], z.gyro_rad_s)
        assert not np.array_equal(x.gyro_rad_s, w.gyro_rad_s)


def test_block_draws_are_the_draws_of_every_sample() -> None:
    """The sensors draw their noise in blocks per UAV: bit for bit the readings of drawing each
    sample's noise on its own (GPS, baro and airspeed at their own rates, across block ends)."""

    class PerSample(SwarmSensors):
        def _take(self, k: int) -> np.ndarray:
            return self._draw((k,))

    cfg = Sensors(gps=Gps(rate_hz=7.0, latency_s=0.05))
    a = _run(SwarmSensors(cfg, count=3, seed=21), 30.0, 3)
    b = _run(PerSample(cfg, count=3, seed=21), 30.0, 3)
    assert len(a) == len(b) > 3000  # well past the end of the first block of draws
    for x, y in zip(a, b, strict=True):
        for name in ("gyro_rad_s", "accel_m_s2", "baro_alt_m", "airspeed_m_s"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
        assert x.gps_new == y.gps_new
        if x.gps is not None:
            np.testing.assert_array_equal(x.gps.pos_ned_m, y.gps.pos_ned_m)
            np.testing.assert_array_equal(x.gps.vel_ned_m_s, y.gps.vel_ned_m_s)
