"""Geofence and rally points: the FENCE and RALLY plans of the mission microservice, as PX4 v1.15.

The transfers are the mission protocol's (autopilot.mission, mission_type FENCE = 1, RALLY = 2);
this module says which items those plans accept and what they mean:

* FENCE: NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION (param1 = the polygon's vertex count,
  the same on each of its consecutive vertices, at least 3), NAV_FENCE_CIRCLE_INCLUSION /
  _EXCLUSION (param1 = radius, m), NAV_FENCE_RETURN_POINT (stored, not used: PX4 v1.15 does not
  fly to it either). Global frames; the fence is horizontal (altitudes ignored).
* RALLY: NAV_RALLY_POINT in a global frame (altitude AMSL or above home by the frame).

:class:`Geofence` is the compiled fence in NE metres about the scenario origin. As PX4's
Geofence::isInsidePolygonOrCircle: a position is allowed when it is inside at least one inclusion
area (when there is any) and inside no exclusion area; GF_MAX_HOR_DIST / GF_MAX_VER_DIST (from
home, 0 = off) add a cylinder about home.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import MissionItem, check_global_position

M = mavlink
FloatArray = NDArray[np.float64]

POLYGON_COMMANDS = {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION}
CIRCLE_COMMANDS = {M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION}
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS | {M.MAV_CMD_NAV_FENCE_RETURN_POINT}
INCLUSION_COMMANDS = {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION}



def validate_fence_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT error for one fence item."""
    if item.command not in FENCE_COMMANDS:
        return int(M.MAV_MISSION_UNSUPPORTED)
    result = check_global_position(item)
    if result != M.MAV_MISSION_ACCEPTED:
        return result
    if item.command in POLYGON_COMMANDS and not (math.isfinite(item.param1) and item.param1 >= 3):
        return int(M.MAV_MISSION_INVALID_PARAM1)
    if item.command in CIRCLE_COMMANDS and not (math.isfinite(item.param1) and item.param1 > 0):
        return int(M.MAV_MISSION_INVALID_PARAM1)
    return int(M.MAV_MISSION_ACCEPTED)


def check_fence_plan(items: list[MissionItem]) -> tuple[int, str]:
    """(MAV_MISSION_ACCEPTED, "") or (error, why) for a whole fence: each polygon's vertices are
    consecutive items of one command that all carry the polygon's vertex count."""
    k = 0
    while k < len(items):
        item = items[k]
        if item.command in POLYGON_COMMANDS:
            n = int(item.param1)
            group = items[k : k + n]
            if len(group) < n or any(g.command != item.command or int(g.param1) != n for g in group):
                return int(M.MAV_MISSION_INVALID_PARAM1), f"polygon at item {k} needs {n} vertices"
            k += n
        else:
            k += 1
    return int(M.MAV_MISSION_ACCEPTED), ""


def validate_rally_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT error for one rally point."""
    if item.command != M.MAV_CMD_NAV_RALLY_POINT:
        return int(M.MAV_MISSION_UNSUPPORTED)
    result = check_global_position(item)
    if result == M.MAV_MISSION_ACCEPTED and not (math.isfinite(item.z) and -1000.0 <= item.z <= 10000.0):
        return int(M.MAV_MISSION_INVALID_PARAM7)
    return result


def _inside_polygon(px: float, py: float, poly: FloatArray) -> bool:
    """Even-odd ray casting: is (px, py) inside the polygon (n, 2) NE m?"""
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > py) != (y2 > py):
            x_cross = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
            if px < x_cross:
                inside = not inside
    return inside


@dataclass
class Geofence:
    """The uploaded fence, NE metres about the scenario origin (empty: no areas)."""

    inclusion_polygons: list[FloatArray] = field(default_factory=list)
    exclusion_polygons: list[FloatArray] = field(default_factory=list)
    inclusion_circles: list[tuple[FloatArray, float]] = field(default_factory=list)
    """(centre (2,) NE m, radius m)."""
    exclusion_circles: list[tuple[FloatArray, float]] = field(default_factory=list)

    @classmethod
    def from_items(cls, items: list[MissionItem], to_ned: Callable[[float, float, float], FloatArray]) -> Geofence:
        """Compile fence items; to_ned(lat_deg, lon_deg, alt_amsl_m) -> (3,) NED m."""
        fence = cls()
        k = 0
        while k < len(items):
            item = items[k]
            if item.command in POLYGON_COMMANDS:
                n = int(item.param1)
                pts = np.array([to_ned(g.lat_deg, g.lon_deg, 0.0)[:2] for g in items[k : k + n]])
                inc = item.command == M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                (fence.inclusion_polygons if inc else fence.exclusion_polygons).append(pts)
                k += n
                continue
            if item.command in CIRCLE_COMMANDS:
                centre = to_ned(item.lat_deg, item.lon_deg, 0.0)[:2]
                inc = item.command == M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                (fence.inclusion_circles if inc else fence.exclusion_circles).append((centre, float(item.param1)))
            k += 1
        return fence

    @property
    def empty(self) -> bool:
        return not (self.inclusion_polygons or self.exclusion_polygons or self.inclusion_circles
                    or self.exclusion_circles)  # fmt: skip

    def violation(self, pos_ne_m: FloatArray) -> str | None:
        """Why the NE position (2,) m breaks the fence (a short text), or None when it is allowed."""
        px, py = float(pos_ne_m[0]), float(pos_ne_m[1])
        for poly in self.exclusion_polygons:
            if _inside_polygon(px, py, poly):
                return "inside an exclusion polygon"
        for centre, r in self.exclusion_circles:
            if math.hypot(px - centre[0], py - centre[1]) < r:
                return "inside an exclusion circle"
        if self.inclusion_polygons or self.inclusion_circles:
            inside = any(_inside_polygon(px, py, p) for p in self.inclusion_polygons) or any(
                math.hypot(px - c[0], py - c[1]) <= r for c, r in self.inclusion_circles
            )
            if not inside:
                return "outside the inclusion areas"
        return None
