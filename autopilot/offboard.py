"""OFFBOARD position and velocity setpoints: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT -> PositionTarget.

As PX4 v1.15's mavlink receiver reads them for a fixed-wing: the type mask's ignore bits decide
which fields count (a position needs x and y; z ignored holds the height; velocity is used when
no position is given; accelerations, force, yaw and yaw rate are not flown by a fixed-wing), and
its setpoint-type bits 12-14 (a PX4 extension) give idle (0x4000: throttle off, wings level) and
loiter (0x3000: circle the position, which a fixed-wing position setpoint does anyway). Frames:
LOCAL_NED (about the origin LOCAL_POSITION_NED reports), LOCAL_OFFSET_NED (about the vehicle),
BODY_NED / BODY_OFFSET_NED (about the vehicle, x/y and velocities rotated by its heading);
GLOBAL_INT (AMSL), GLOBAL_RELATIVE_ALT_INT (above home), GLOBAL_TERRAIN_ALT_INT (above the ground).
Anything else is dropped with a log line (no setpoint: the setpoint-loss failsafe counts on).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.vehicle import OFFBOARD_IDLE_MASK, PositionTarget, Vehicle

log = logging.getLogger(__name__)
M = mavlink

POS_IGNORE = (M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
              M.POSITION_TARGET_TYPEMASK_Z_IGNORE)  # fmt: skip
VEL_IGNORE = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
              M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)  # fmt: skip
SETPOINT_TYPE_MASK = 0x7000
LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED}
GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                 M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT}  # fmt: skip


def _vector(mask: int, bits: tuple[int, int, int], values: tuple[float, float, float]) -> np.ndarray | None:
    """(3,) of the fields not ignored (an ignored or non-finite one NaN); None when x or y is missing."""
    out = np.array([v if not mask & b and math.isfinite(v) else math.nan for v, b in zip(values, bits, strict=True)])
    return None if not (math.isfinite(out[0]) and math.isfinite(out[1])) else out


def _rotate_yaw(v: np.ndarray, yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _finish(v: Vehicle, mask: int, pos: np.ndarray | None, vel: np.ndarray | None, what: str) -> bool:
    idle = (mask & SETPOINT_TYPE_MASK) == OFFBOARD_IDLE_MASK
    if vel is not None:
        vel = np.where(np.isfinite(vel), vel, 0.0)
    if pos is None and vel is None and not idle:
        log.info("vehicle %d: %s with neither a position nor a velocity (type_mask %#x) dropped", v.sysid, what, mask)
        return False
    v.set_position_target(PositionTarget(v.time_s, pos, None if pos is not None else vel, idle))
    return True


def local_ned_target(v: Vehicle, msg: Any) -> bool:
    """SET_POSITION_TARGET_LOCAL_NED -> the vehicle's position target; False when dropped."""
    mask, frame = int(msg.type_mask), int(msg.coordinate_frame)
    if frame not in LOCAL_FRAMES:
        log.info("vehicle %d: SET_POSITION_TARGET_LOCAL_NED in frame %d dropped", v.sysid, frame)
        return False
    pos = _vector(mask, POS_IGNORE, (msg.x, msg.y, msg.z))
    vel = _vector(mask, VEL_IGNORE, (msg.vx, msg.vy, msg.vz))
    here = v.estimate.pos_ned_m
    if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
        yaw = v.estimate.euler_rad[2]
        pos = None if pos is None else here + _rotate_yaw(pos, yaw)
        vel = None if vel is None else _rotate_yaw(vel, yaw)
    elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED and pos is not None:
        pos = here + pos
    return _finish(v, mask, pos, vel, "SET_POSITION_TARGET_LOCAL_NED")


def global_int_target(v: Vehicle, msg: Any) -> bool:
    """SET_POSITION_TARGET_GLOBAL_INT -> the vehicle's position target; False when dropped."""
    mask, frame = int(msg.type_mask), int(msg.coordinate_frame)
    if frame not in GLOBAL_FRAMES:
        log.info("vehicle %d: SET_POSITION_TARGET_GLOBAL_INT in frame %d dropped", v.sysid, frame)
        return False
    pos = _vector(mask, POS_IGNORE, (msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt)))
    if pos is not None:
        lat, lon, alt = float(pos[0]), float(pos[1]), float(pos[2])
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            log.info("vehicle %d: SET_POSITION_TARGET_GLOBAL_INT at %.7f, %.7f dropped", v.sysid, lat, lon)
            return False
        if math.isfinite(alt):
            if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                alt += v.origin.alt_m + v.home_alt_m
            elif frame in (M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT):
                alt += v.origin.alt_m + v.ground_alt_m
        ned = v.lla_to_ned(lat, lon, alt if math.isfinite(alt) else v.origin.alt_m)
        pos = np.array([ned[0], ned[1], ned[2] if math.isfinite(alt) else math.nan])
    vel = _vector(mask, VEL_IGNORE, (msg.vx, msg.vy, msg.vz))
    return _finish(v, mask, pos, vel, "SET_POSITION_TARGET_GLOBAL_INT")
