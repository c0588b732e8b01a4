"""Fast local geodetic conversions for telemetry and commands (about the scenario origin).

pymap3d's exact ECEF round trip costs ~0.3 ms per point, too slow for 10 Hz streams of many
vehicles. Over a scenario's few kilometres a tangent-plane conversion with the WGS-84 radii of
curvature at the origin, plus the Earth-curvature drop of the height, agrees with pymap3d to
well under a metre (0.3 m at 2 km); the two directions here are exact inverses of each other, so a position sent in a
mission item and read back in telemetry match.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from flightsim.constants import WGS84_A_M, WGS84_E2
from flightsim.geodesy import GeodeticOrigin

_A = WGS84_A_M
_E2 = WGS84_E2


class LocalGeodetic:
    """lat/lon/height <-> NED about a :class:`GeodeticOrigin` (heights in m above the ellipsoid)."""

    def __init__(self, origin: GeodeticOrigin) -> None:
        self.origin = origin
        lat0 = math.radians(origin.lat_deg)
        s = math.sin(lat0)
        w = math.sqrt(1.0 - _E2 * s * s)
        self._m = _A * (1.0 - _E2) / w**3 + origin.alt_m  # meridional radius, m
        self._n = _A / w + origin.alt_m  # prime-vertical radius, m
        self._cos0 = math.cos(lat0)
        self._r = math.sqrt(self._m * self._n)

    def ned_to_lla(self, pos_ned_m: NDArray[np.float64]) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a (3,) NED position, m."""
        n, e, d = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        o = self.origin
        lat = o.lat_deg + math.degrees(n / self._m)
        lon = o.lon_deg + math.degrees(e / (self._n * self._cos0))
        alt = o.alt_m - d + (n * n + e * e) / (2.0 * self._r)
        return lat, lon, alt

    def lla_to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> NDArray[np.float64]:
        """(3,) NED position, m, of a geodetic point."""
        o = self.origin
        n = math.radians(lat_deg - o.lat_deg) * self._m
        e = math.radians(lon_deg - o.lon_deg) * self._n * self._cos0
        d = o.alt_m - alt_m + (n * n + e * e) / (2.0 * self._r)
        return np.array([n, e, d])
