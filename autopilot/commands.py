"""The command microservice: COMMAND_LONG and COMMAND_INT -> vehicle actions -> COMMAND_ACK.

Every command gets exactly one COMMAND_ACK: ACCEPTED, DENIED (supported, but not now or with
these parameters), TEMPORARILY_REJECTED, or UNSUPPORTED (never silence). COMMAND_INT carries
positions as degE7 in x, y and the altitude in z with its frame; COMMAND_LONG in param5..7.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.modes import FlightMode, mode_from_custom
from autopilot.telemetry import BUILDERS, ON_REQUEST, PROTOCOL_VERSION_ID, Streams
from autopilot.vehicle import ARM_FORCE_MAGIC, Vehicle

log = logging.getLogger(__name__)
M = mavlink


@dataclass
class Command:
    """A decoded COMMAND_LONG / COMMAND_INT."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    """param1..param7; for COMMAND_INT, param5/6 are lat/lon in degrees and param7 is z."""
    frame: int
    """MAV_FRAME of the position (COMMAND_LONG: MAV_FRAME_GLOBAL, AMSL)."""
    source: tuple[int, int]
    """(sysid, compid) of the sender."""

    @classmethod
    def from_msg(cls, msg: Any) -> Command:
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
            frame = int(msg.frame)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            frame = int(M.MAV_FRAME_GLOBAL)
        return cls(int(msg.command), tuple(float(x) for x in p), frame, (msg.get_srcSystem(), msg.get_srcComponent()))  # type: ignore[arg-type]


class CommandHandler:
    """Executes commands on a vehicle. ``streams`` is the schedule of the link the command came on
    (SET_MESSAGE_INTERVAL changes that link only); ``send`` answers on that link."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle

    def handle(self, cmd: Command, streams: Streams, send: Callable[[Any], None]) -> int:
        """Run a command; returns the MAV_RESULT (the caller sends the ACK)."""
        try:
            return self._dispatch(cmd, streams, send)
        except (ValueError, OverflowError) as exc:  # NaN/inf where a number was needed
            log.warning("command %d rejected: %s", cmd.command, exc)
            return int(M.MAV_RESULT_DENIED)

    def _alt_amsl(self, cmd: Command, z: float) -> float:
        """An altitude parameter as AMSL metres, by frame (relative frames are above home)."""
        if cmd.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return z + self.v.origin.alt_m + self.v.home_alt_m
        return z

    def _dispatch(self, cmd: Command, streams: Streams, send: Callable[[Any], None]) -> int:
        v = self.v
        p = cmd.params
        c = cmd.command
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == ARM_FORCE_MAGIC
            if p[0] == 1.0:
                return v.arm(force)
            if p[0] == 0.0:
                return v.disarm(force)
            return int(M.MAV_RESULT_DENIED)
        if c == M.MAV_CMD_NAV_TAKEOFF:
            alt = None
            if math.isfinite(p[6]):
                alt = self._alt_amsl(cmd, p[6]) - v.origin.alt_m - v.home_alt_m
            return v.takeoff(alt)
        if c == M.MAV_CMD_NAV_LAND:
            return v.land()
        if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v.rtl()
        if c == M.MAV_CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return int(M.MAV_RESULT_DENIED)
            if not (math.isfinite(p[1]) and math.isfinite(p[2])):
                return int(M.MAV_RESULT_DENIED)
            mode = mode_from_custom(int(p[1]), int(p[2]))
            if mode is None:
                v.say(f"Mode {int(p[1])}/{int(p[2])} not supported", M.MAV_SEVERITY_WARNING)
                return int(M.MAV_RESULT_DENIED)
            return v.set_mode(mode)
        if c == M.MAV_CMD_DO_REPOSITION:
            # PX4 v1.15's Commander: only with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE and no other flag
            flags = int(p[1]) if math.isfinite(p[1]) else 0
            if not flags & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or flags & ~M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return int(M.MAV_RESULT_UNSUPPORTED)
            lat, lon, z = p[4], p[5], p[6]
            if math.isfinite(lat) and not (-90 <= lat <= 90 and -180 <= p[5] <= 180):
                return int(M.MAV_RESULT_DENIED)
            alt = self._alt_amsl(cmd, z) if math.isfinite(z) else math.nan
            return v.reposition(lat, lon, alt, p[2], p[0])
        if c == M.MAV_CMD_DO_ORBIT:
            lat, lon, z = p[4], p[5], p[6]
            if math.isfinite(lat) and not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return int(M.MAV_RESULT_DENIED)
            return v.orbit(p[0], lat, lon, self._alt_amsl(cmd, z) if math.isfinite(z) else math.nan)
        if c == M.MAV_CMD_DO_SET_HOME:
            z = p[6]
            return v.set_home(p[0] > 0.5, p[4], p[5], self._alt_amsl(cmd, z) if math.isfinite(z) else math.nan)
        if c == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return v.reboot(int(p[0]) if math.isfinite(p[0]) else -1)
        if c == M.MAV_CMD_DO_LAND_START:
            return v.land_start()
        if c == M.MAV_CMD_DO_PAUSE_CONTINUE:
            # PX4 v1.15 has no handler for it (Commander answers UNSUPPORTED): a mission is paused with
            # DO_REPOSITION (CHANGE_MODE flag, NaN position: hold here) or DO_SET_MODE AUTO.LOITER, and
            # continued with DO_SET_MODE AUTO.MISSION (from the current item)
            return int(M.MAV_RESULT_UNSUPPORTED)
        if c == M.MAV_CMD_DO_CHANGE_SPEED:
            if not math.isfinite(p[1]):
                return int(M.MAV_RESULT_DENIED)
            if int(p[0]) not in (0, 1):  # airspeed (ground speed is flown as airspeed)
                return int(M.MAV_RESULT_DENIED)
            return v.change_speed(p[1])
        if c == M.MAV_CMD_MISSION_START:
            if not v.mission:
                return int(M.MAV_RESULT_DENIED)
            if math.isfinite(p[0]) and p[0] > 0 and not v.set_mission_current(int(p[0])):
                return int(M.MAV_RESULT_DENIED)
            return v.set_mode(FlightMode.MISSION)
        if c == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p[0]):
                return int(M.MAV_RESULT_DENIED)
            return int(M.MAV_RESULT_ACCEPTED if v.set_mission_current(int(p[0])) else M.MAV_RESULT_DENIED)
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return int(M.MAV_RESULT_DENIED)
            ok = streams.set_interval_us(int(p[0]), p[1])
            return int(M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED)
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]):
                return int(M.MAV_RESULT_DENIED)
            return self._request_message(int(p[0]), send)
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, send)
        if c == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:  # deprecated for REQUEST_MESSAGE 300; PX4 still answers it
            return self._request_message(PROTOCOL_VERSION_ID, send)
        log.info("vehicle %d: unsupported command %d", v.sysid, c)
        return int(M.MAV_RESULT_UNSUPPORTED)

    def _request_message(self, msg_id: int, send: Callable[[Any], None]) -> int:
        builder = BUILDERS.get(msg_id) or ON_REQUEST.get(msg_id)
        if builder is None:
            return int(M.MAV_RESULT_DENIED)
        out = builder(self.v)
        if out is None:
            return int(M.MAV_RESULT_DENIED)
        # the ACK goes first on the wire only in spirit: PX4 also sends the message right away
        for m in out if isinstance(out, list) else [out]:
            send(m)
        return int(M.MAV_RESULT_ACCEPTED)
