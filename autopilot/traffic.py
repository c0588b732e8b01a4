"""Traffic: ADSB_VEHICLE reports of the other aircraft, as a PX4 vehicle forwards its ADS-B In receiver's.

The vehicle side: the SITL gives every :class:`~autopilot.vehicle.Vehicle` the other aircraft of the
swarm its receiver hears (:class:`TrafficReport`, true states: a transponder reports its own GNSS
position and velocity) and :func:`autopilot.telemetry.adsb_vehicles` streams one ADSB_VEHICLE per
aircraft with the :data:`FLAGS` and :data:`ICAO_BASE` addresses here (PX4's
``ADSB_VEHICLE`` stream: ICAO address, position in 1e-7 deg, geometric altitude AMSL in mm, track
over ground in cdeg, horizontal speed in cm/s, vertical speed in cm/s positive up, callsign,
emitter type UAV, flags of the valid fields and SIMULATED).

The client side: :class:`TrafficTable` folds ADSB_VEHICLE messages in (one entry per ICAO address,
stamped with the simulated time it arrived) and gives the aircraft as NED positions and velocities,
extrapolated to a time along their velocity, for
:func:`flightsim.policy_io.traffic_in_heading_frame` (what the scripted avoidance pilot flies
around: :mod:`flightsim.avoidance`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as M

FloatArray = NDArray[np.float64]

ICAO_BASE = 0xF10000
"""A swarm UAV's ICAO address is this plus its MAVLink system id (a block outside any country's allocation)."""

FLAGS = (
    M.ADSB_FLAGS_VALID_COORDS
    | M.ADSB_FLAGS_VALID_ALTITUDE
    | M.ADSB_FLAGS_VALID_HEADING
    | M.ADSB_FLAGS_VALID_VELOCITY
    | M.ADSB_FLAGS_VALID_CALLSIGN
    | M.ADSB_FLAGS_SIMULATED
    | M.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
)
"""What a report says is valid (no squawk: a UAV's ADS-B Out has none to set)."""

STALE_S = 2.0
"""A client drops an aircraft not heard of for this long, simulated seconds."""


@dataclass(frozen=True)
class TrafficReport:
    """One aircraft as a receiver hears it."""

    sysid: int
    """Its MAVLink system id (the ICAO address and callsign follow from it)."""
    pos_ned_m: FloatArray
    """(3,) position, NED m about the scenario origin (the receiving vehicle's too)."""
    vel_ned_m_s: FloatArray
    """(3,) ground velocity, NED m/s."""


class TrafficTable:
    """The aircraft a client has heard of (ADSB_VEHICLE), by ICAO address."""

    def __init__(self, own_icao: int | None = None) -> None:
        """own_icao: the receiving vehicle's own address (its reports, if any, are not traffic)."""
        self.own_icao = own_icao
        self._entries: dict[int, tuple[float, float, float, float, float, float, float]] = {}

    def update(self, msg: Any, time_s: float) -> None:
        """Fold in one ADSB_VEHICLE heard at simulated time time_s (others are ignored)."""
        if msg.get_type() != "ADSB_VEHICLE" or int(msg.ICAO_address) == self.own_icao:
            return
        need = M.ADSB_FLAGS_VALID_COORDS | M.ADSB_FLAGS_VALID_ALTITUDE
        if int(msg.flags) & need != need:
            return
        f = int(msg.flags)
        track = math.radians(msg.heading / 100.0) if f & M.ADSB_FLAGS_VALID_HEADING else 0.0
        speed = msg.hor_velocity / 100.0 if f & M.ADSB_FLAGS_VALID_VELOCITY else 0.0
        climb = msg.ver_velocity / 100.0 if f & M.ADSB_FLAGS_VERTICAL_VELOCITY_VALID else 0.0
        self._entries[int(msg.ICAO_address)] = (
            time_s, msg.lat * 1e-7, msg.lon * 1e-7, msg.altitude / 1000.0, track, speed, climb
        )

    def __len__(self) -> int:
        return len(self._entries)

    def states_ned(
        self, time_s: float, lla_to_ned: Callable[[float, float, float], FloatArray]
    ) -> tuple[FloatArray, FloatArray]:
        """(K, 2 x 3): positions (NED m, moved along their velocity from when heard to time_s) and
        velocities (NED m/s) of the aircraft heard within STALE_S of time_s; lla_to_ned takes
        (lat deg, lon deg, altitude AMSL m) to the client's NED frame."""
        pos, vel = [], []
        for t, lat, lon, alt, track, speed, climb in self._entries.values():
            age = time_s - t
            if not -STALE_S <= age <= STALE_S:
                continue
            v = np.array([speed * math.cos(track), speed * math.sin(track), -climb])
            pos.append(np.asarray(lla_to_ned(lat, lon, alt), dtype=float) + v * max(age, 0.0))
            vel.append(v)
        if not pos:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return np.array(pos), np.array(vel)


__all__ = ["FLAGS", "ICAO_BASE", "STALE_S", "TrafficReport", "TrafficTable"]
