"""PX4 flight modes: the custom_mode encoding of HEARTBEAT and DO_SET_MODE, and their names.

PX4 packs a main mode into bits 16-23 of custom_mode and an AUTO sub-mode into bits 24-31
(px4_custom_mode.h); MAVSDK, QGroundControl, MAVProxy and pymavlink decode it from there.
"""

from __future__ import annotations

import enum

from pymavlink.dialects.v20 import common as mavlink

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6


class FlightMode(enum.Enum):
    """The modes this flight controller flies; value = (main mode, sub mode)."""

    MANUAL = (MAIN_MANUAL, 0)
    STABILIZED = (MAIN_STABILIZED, 0)
    POSCTL = (MAIN_POSCTL, 0)
    """Fixed-wing Position mode: centred sticks fly straight and level on the course (the air start's hold)."""
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    MISSION = (MAIN_AUTO, SUB_AUTO_MISSION)
    LOITER = (MAIN_AUTO, SUB_AUTO_LOITER)
    RTL = (MAIN_AUTO, SUB_AUTO_RTL)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of this mode."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def px4_name(self) -> str:
        """PX4's name, e.g. 'AUTO.MISSION'."""
        return _NAMES[self]

    @property
    def base_mode_flags(self) -> int:
        """HEARTBEAT.base_mode flags besides SAFETY_ARMED (as PX4 sets them for the mode)."""
        f = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self in (FlightMode.MANUAL, FlightMode.STABILIZED):
            f |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif self == FlightMode.POSCTL:
            f |= (
                mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            )
        elif self == FlightMode.OFFBOARD:
            f |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            f |= (
                mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        return f


_NAMES = {
    FlightMode.MANUAL: "MANUAL",
    FlightMode.STABILIZED: "STABILIZED",
    FlightMode.POSCTL: "POSCTL",
    FlightMode.TAKEOFF: "AUTO.TAKEOFF",
    FlightMode.MISSION: "AUTO.MISSION",
    FlightMode.LOITER: "AUTO.LOITER",
    FlightMode.RTL: "AUTO.RTL",
    FlightMode.LAND: "AUTO.LAND",
    FlightMode.OFFBOARD: "OFFBOARD",
}
_BY_VALUE = {m.value: m for m in FlightMode}


def mode_from_custom(main_mode: int, sub_mode: int) -> FlightMode | None:
    """The mode for DO_SET_MODE's (param2, param3) / SET_MODE's custom_mode parts; None if not flown here."""
    if main_mode == MAIN_AUTO and sub_mode == SUB_AUTO_READY:
        return FlightMode.LOITER  # AUTO.READY is not flown: hold
    if main_mode != MAIN_AUTO:
        sub_mode = 0
    return _BY_VALUE.get((main_mode, sub_mode))


def mode_from_custom_mode(custom_mode: int) -> FlightMode | None:
    """The mode encoded in a 32-bit custom_mode (SET_MODE, HEARTBEAT)."""
    return mode_from_custom((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
