"""Noisy sensors for a whole swarm: GPS, IMU, barometer and airspeed, vectorised over UAVs.

Every reading is truth plus seeded noise (and, where the scenario says so, a constant per-run bias
and a delivery latency). Truth always stays available beside the readings: the caller keeps it.
One ``numpy.random.Generator`` per UAV, spawned from the scenario seed, so a UAV's noise does not
depend on how many others fly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightsim.scenario import Sensors

FloatArray = NDArray[np.float64]
_EPS_S = 1e-9  # float slack when comparing sample times
_BLOCK = 512  # standard normals drawn per UAV at a time (one generator call per UAV per block)


@dataclass(frozen=True)
class GpsFix:
    """GNSS fixes for the swarm, all measured at ``time_s`` (delivered ``latency_s`` later)."""

    time_s: float
    """Time the fix was measured, seconds of simulation time."""
    pos_ned_m: FloatArray
    """(N, 3) measured position, local NED metres."""
    vel_ned_m_s: FloatArray
    """(N, 3) measured ground velocity, NED m/s."""


@dataclass(frozen=True)
class SensorReadings:
    """What the swarm's sensors report at one instant."""

    time_s: float
    """Simulation time of the readings, seconds."""
    gyro_rad_s: FloatArray
    """(N, 3) body angular rate (p, q, r) with bias and noise, rad/s."""
    accel_m_s2: FloatArray
    """(N, 3) specific force in the body frame with bias and noise, m/s^2."""
    baro_alt_m: FloatArray
    """(N,) barometric altitude above the origin, metres (held between baro samples)."""
    airspeed_m_s: FloatArray
    """(N,) indicated airspeed, m/s (held between samples)."""
    gps: GpsFix | None
    """The newest GPS fix delivered by now (None before the first one arrives)."""
    gps_new: bool
    """True when ``gps`` was delivered since the previous reading."""


class _RateClock:
    """Fires at t = 0, 1/rate, 2/rate, ... (once per period, however often it is asked)."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.next_s = 0.0

    def due(self, time_s: float) -> bool:
        if time_s + _EPS_S < self.next_s:
            return False
        self.next_s = (math.floor(time_s * self.rate_hz + _EPS_S) + 1) / self.rate_hz
        return True


class SwarmSensors:
    """Sensor models for N UAVs; call :meth:`sample` with the truth at each sensor time."""

    def __init__(self, config: Sensors, count: int, seed: int) -> None:
        """config: the scenario's [sensors]; count: number of UAVs; seed: the scenario seed."""
        self.config = config
        self.count = count
        seqs = np.random.SeedSequence([seed, 0x5E5]).spawn(count)
        self._rngs = [np.random.default_rng(s) for s in seqs]
        imu, baro = config.imu, config.baro
        # turn-on biases: constant for the run, drawn once per UAV
        self.gyro_bias_rad_s = self._draw((3,)) * imu.gyro_bias_rad_s
        self.accel_bias_m_s2 = self._draw((3,)) * imu.accel_bias_m_s2
        self.baro_bias_m = self._draw(()) * baro.bias_m
        self._gps_queue: deque[GpsFix] = deque()
        self._gps_last: GpsFix | None = None
        self._gps_clock = _RateClock(config.gps.rate_hz)
        self._baro_clock = _RateClock(config.baro.rate_hz)
        self._airspeed_clock = _RateClock(config.airspeed.rate_hz)
        self._baro_alt_m = np.full(count, np.nan)
        self._airspeed_m_s = np.full(count, np.nan)
        # the samples' draws, (N, B) per UAV in stream order: a generator's normals drawn in blocks
        # are bit for bit those it draws a few at a time, so block k of a UAV is its next B draws
        self._normals = np.zeros((count, 0))
        self._next = 0

    def _take(self, k: int) -> FloatArray:
        """The next k standard normal draws of every UAV's generator, (N, k), from the block."""
        if self._next + k > self._normals.shape[1]:
            fresh = self._draw((max(_BLOCK, k),))
            self._normals = np.concatenate([self._normals[:, self._next :], fresh], axis=1)
            self._next = 0
        z = self._normals[:, self._next : self._next + k]
        self._next += k
        return z

    def _draw(self, shape: tuple[int, ...]) -> FloatArray:
        """Standard normal draws, (N, *shape), one generator per UAV."""
        return np.stack([r.standard_normal(shape) for r in self._rngs])

    def sample(
        self,
        time_s: float,
        pos_ned_m: FloatArray,
        vel_ned_m_s: FloatArray,
        body_rates_rad_s: FloatArray,
        specific_force_body_m_s2: FloatArray,
        airspeed_m_s: FloatArray,
    ) -> SensorReadings:
        """Readings at ``time_s`` from the truth arrays (N, 3) / (N,).

        GPS, baro and airspeed run at their own rates: between samples they hold the last value;
        GPS fixes are delivered ``latency_s`` after they were measured.
        """
        cfg = self.config
        baro_due = self._baro_clock.due(time_s)
        airspeed_due = self._airspeed_clock.due(time_s)
        gps_due = self._gps_clock.due(time_s)
        # every draw a sample needs, per UAV from its own stream (columns in a fixed order)
        z = self._take(6 + baro_due + airspeed_due + 6 * gps_due)
        gyro = body_rates_rad_s + self.gyro_bias_rad_s + z[:, 0:3] * cfg.imu.gyro_noise_rad_s
        accel = specific_force_body_m_s2 + self.accel_bias_m_s2 + z[:, 3:6] * cfg.imu.accel_noise_m_s2
        k = 6
        if baro_due:
            self._baro_alt_m = -pos_ned_m[:, 2] + self.baro_bias_m + z[:, k] * cfg.baro.noise_m
            k += 1
        if airspeed_due:
            self._airspeed_m_s = np.maximum(airspeed_m_s + z[:, k] * cfg.airspeed.noise_m_s, 0.0)
            k += 1
        g = cfg.gps
        if gps_due:
            sd_pos = np.array([g.pos_noise_h_m, g.pos_noise_h_m, g.pos_noise_v_m])
            fix = GpsFix(
                time_s=time_s,
                pos_ned_m=pos_ned_m + z[:, k : k + 3] * sd_pos,
                vel_ned_m_s=vel_ned_m_s + z[:, k + 3 : k + 6] * g.vel_noise_m_s,
            )
            self._gps_queue.append(fix)
        new = False
        while self._gps_queue and self._gps_queue[0].time_s + g.latency_s <= time_s + _EPS_S:
            self._gps_last = self._gps_queue.popleft()
            new = True
        return SensorReadings(
            time_s=time_s,
            gyro_rad_s=gyro,
            accel_m_s2=accel,
            baro_alt_m=self._baro_alt_m.copy(),
            airspeed_m_s=self._airspeed_m_s.copy(),
            gps=self._gps_last,
            gps_new=new,
        )
