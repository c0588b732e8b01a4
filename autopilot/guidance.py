"""L1 lateral guidance (Park, Deyst & How 2004, as PX4's ECL L1 controller) for lines and loiter circles.

Both paths work the same way: find the L1 point, the point on the path at distance L1 from the
aircraft ahead along the path (or the closest path point when the aircraft is farther than L1
from it), take eta, the angle between the ground velocity and the line of sight to it, and
command the lateral acceleration a = K V^2 / L1 sin(eta), K = 4 damping^2,
L1 = damping * period * V / pi. The roll setpoint is atan(a / g). Horizontal NE positions in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightsim.constants import G_M_S2

FloatArray = NDArray[np.float64]


@dataclass
class L1Gains:
    """Settings of :class:`L1Guidance`."""

    period_s: float = 15.0
    """L1 period (FW_L1_PERIOD), s."""
    damping: float = 0.75
    """L1 damping ratio (FW_L1_DAMPING)."""


class L1Guidance:
    """Lateral acceleration / roll setpoints to follow a line segment or a loiter circle."""

    def __init__(self, gains: L1Gains | None = None) -> None:
        self.gains = gains if gains is not None else L1Gains()
        self.crosstrack_m = 0.0
        """Signed distance from the path last computed (right of the path positive), m."""

    def l1_distance_m(self, ground_speed_m_s: float) -> float:
        g = self.gains
        return max(g.damping * g.period_s * max(ground_speed_m_s, 5.0) / math.pi, 20.0)

    def _accel(self, px: float, py: float, vx: float, vy: float, tx: float, ty: float, l1_m: float) -> float:
        """K V^2 / L1 sin(eta) for the aircraft at (px, py) m moving at (vx, vy) m/s, L1 point (tx, ty)."""
        v = math.hypot(vx, vy)
        if v < 1.0:
            return 0.0
        lx, ly = tx - px, ty - py
        eta = math.atan2(vx * ly - vy * lx, vx * lx + vy * ly)
        eta = max(-math.pi / 2, min(math.pi / 2, eta))
        k = 4.0 * self.gains.damping**2
        return k * v * v / l1_m * math.sin(eta)

    # plain float arithmetic below (2-vectors as numpy arrays cost more in call overhead than in
    # arithmetic; this runs for every vehicle at the control rate)

    def line(self, pos_ne_m: FloatArray, vel_ne_m_s: FloatArray, a_ne_m: FloatArray, b_ne_m: FloatArray) -> float:
        """Lateral acceleration (m/s^2, right positive) to fly the line from a to b towards b."""
        px, py = float(pos_ne_m[0]), float(pos_ne_m[1])
        vx, vy = float(vel_ne_m_s[0]), float(vel_ne_m_s[1])
        ax, ay = float(a_ne_m[0]), float(a_ne_m[1])
        bx, by = float(b_ne_m[0]), float(b_ne_m[1])
        abx, aby = bx - ax, by - ay
        n = math.hypot(abx, aby)
        l1 = self.l1_distance_m(math.hypot(vx, vy))
        if n < 1e-3:
            return self._accel(px, py, vx, vy, bx, by, l1)
        ux, uy = abx / n, aby / n
        rx, ry = px - ax, py - ay
        along = rx * ux + ry * uy
        cross = ux * ry - uy * rx
        self.crosstrack_m = cross
        # beyond L1 from the line: aim at its closest point; else at the line point L1 away, ahead
        ahead = 0.0 if abs(cross) >= l1 else math.sqrt(l1 * l1 - cross * cross)
        return self._accel(px, py, vx, vy, ax + ux * (along + ahead), ay + uy * (along + ahead), l1)

    def loiter(
        self, pos_ne_m: FloatArray, vel_ne_m_s: FloatArray, center_ne_m: FloatArray, radius_m: float, clockwise: bool
    ) -> float:
        """Lateral acceleration (m/s^2) to fly a circle of ``radius_m`` about ``center_ne_m``."""
        px, py = float(pos_ne_m[0]), float(pos_ne_m[1])
        vx, vy = float(vel_ne_m_s[0]), float(vel_ne_m_s[1])
        cx, cy = float(center_ne_m[0]), float(center_ne_m[1])
        rx, ry = px - cx, py - cy
        d = math.hypot(rx, ry)
        l1 = self.l1_distance_m(math.hypot(vx, vy))
        sgn = 1.0 if clockwise else -1.0
        self.crosstrack_m = d - radius_m
        bearing = math.atan2(ry, rx)
        if abs(d - radius_m) >= l1 or d < 1e-3:
            # far from the circle: head for the tangent-ish point: closest circle point, advanced
            ang = bearing + sgn * 0.5 * min(1.0, l1 / max(radius_m, 1.0))
        else:
            # the L1 point: on the circle at distance l1 from the aircraft, ahead in the loiter direction
            cos_a = (d * d + radius_m * radius_m - l1 * l1) / (2 * d * radius_m)
            if cos_a < -1.0:
                cos_a = -1.0
            ang = bearing + sgn * math.acos(min(1.0, cos_a))
        # on the circle the L1 chord alone gives a = 2 damping^2 V^2 / R, about the circle's V^2 / R
        return self._accel(px, py, vx, vy, cx + radius_m * math.cos(ang), cy + radius_m * math.sin(ang), l1)

    @staticmethod
    def roll_for_accel(accel_m_s2: float, roll_limit_rad: float) -> float:
        """Coordinated-turn roll setpoint, rad, for a lateral acceleration (right positive)."""
        r = math.atan(accel_m_s2 / G_M_S2)
        return max(-roll_limit_rad, min(roll_limit_rad, r))
