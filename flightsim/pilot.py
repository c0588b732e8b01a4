"""A scripted checkpoint pilot: the non-learned baseline that flies a swarm through its course.

Per UAV, an outer loop at the control rate turns the current target into a roll command (ground
course towards the target), a pitch command (altitude of the target) and an airspeed; the inner
:class:`AttitudeSpeedHold` runs at the physics rate. It knows nothing of obstacles: it is the
reference that learned policies are compared with, and the demo's pilot until one is trained.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightsim.control import AltitudeHold, AttitudeSpeedHold, HeadingGains, HeadingHold
from flightsim.swarm import Controls, Swarm


@dataclass(frozen=True)
class PilotConfig:
    """Settings of :class:`CheckpointPilot`."""

    airspeed_m_s: float = 23.0
    """Commanded true airspeed, m/s."""
    bank_limit_deg: float = 35.0
    """Largest commanded bank angle, degrees."""
    heading_kp: float = 1.2
    """Roll command per rad of course error, rad/rad."""


class CheckpointPilot:
    """Flies each UAV of a :class:`Swarm` towards ``targets_ned_m`` (set it every control step)."""

    def __init__(self, swarm: Swarm, config: PilotConfig | None = None) -> None:
        self.config = config if config is not None else PilotConfig()
        n = swarm.count
        self.dt_s = 1.0 / swarm.physics_hz
        self.inner = [AttitudeSpeedHold() for _ in range(n)]
        self.altitude = [AltitudeHold() for _ in range(n)]
        gains = HeadingGains(kp=self.config.heading_kp, roll_limit_rad=math.radians(self.config.bank_limit_deg))
        self.heading = [HeadingHold(gains) for _ in range(n)]
        self.targets_ned_m = swarm.pos_ned_m.copy()
        self._roll_cmd = np.zeros(n)
        self._pitch_cmd = np.zeros(n)
        self._outer_due = 0

    def set_targets(self, targets_ned_m: np.ndarray) -> None:
        """(N, 3) where each UAV should fly now, NED metres."""
        self.targets_ned_m = np.asarray(targets_ned_m, dtype=float).copy()

    def __call__(self, swarm: Swarm) -> Controls:
        """The swarm's :data:`Controller`: (N, 4) controls for the next physics step."""
        states = swarm.states()
        if self._outer_due == 0:
            for i, st in enumerate(states):
                d = self.targets_ned_m[i] - st.pos_ned_m
                course = math.atan2(float(d[1]), float(d[0]))
                self._roll_cmd[i] = self.heading[i].update(st, course, use_course=True)
                self._pitch_cmd[i] = self.altitude[i].update(
                    st, float(-self.targets_ned_m[i, 2]), 1.0 / swarm.control_hz
                )
        self._outer_due = (self._outer_due + 1) % swarm.substeps
        out = np.zeros((swarm.count, 4))
        for i, st in enumerate(states):
            out[i] = self.inner[i].update(
                st, self._roll_cmd[i], self._pitch_cmd[i], self.config.airspeed_m_s, self.dt_s
            )
        return out
