"""Geodetic (WGS-84) <-> local NED conversions about a fixed origin, built on pymap3d.

The local frame is North-East-Down (NED) tangent to the WGS-84 ellipsoid at the origin; heights
are ellipsoidal (JSBSim's geodetic altitude). All helpers are vectorised: pass arrays of any
leading shape and a whole swarm converts in one pymap3d call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of the local NED frame.

    lat_deg: geodetic latitude, degrees, in [-90, 90].
    lon_deg: longitude, degrees.
    alt_m: ellipsoidal height of the origin, metres; the ground (terrain) is flat at this height.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"GeodeticOrigin.{name} must be finite, got {getattr(self, name)!r}")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"GeodeticOrigin.lat_deg must be in [-90, 90], got {self.lat_deg!r}")
        self.__post_init_fast__()

    def __post_init_fast__(self) -> None:
        """Constants of the fast forward conversion: the origin in ECEF and the ECEF->NED rotation."""
        ell = pymap3d.Ellipsoid.from_name("wgs84")
        x0, y0, z0 = pymap3d.geodetic2ecef(self.lat_deg, self.lon_deg, self.alt_m, ell)
        lat0, lon0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
        rot = np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])
        object.__setattr__(self, "_ecef0", np.array([x0, y0, z0]))
        object.__setattr__(self, "_ned_from_ecef", rot)
        object.__setattr__(self, "_a2", ell.semimajor_axis**2)
        object.__setattr__(self, "_ab", (ell.semimajor_axis, ell.semiminor_axis))
        object.__setattr__(self, "_b2_a2", (ell.semiminor_axis / ell.semimajor_axis) ** 2)

    def geodetic_to_ned(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> FloatArray:
        """Geodetic points (lat, lon in degrees, ellipsoidal height in m; matching shapes (...))
        to local NED positions (..., 3) in metres.

        The same WGS-84 geodetic -> ECEF -> NED chain as pymap3d.geodetic2ned (which the tests
        compare against), with the origin's constants computed once: it runs every physics step.
        """
        lat = np.radians(np.asarray(lat_deg, dtype=float))
        lon = np.radians(np.asarray(lon_deg, dtype=float))
        h = np.asarray(alt_m, dtype=float)
        a, b = self._ab  # type: ignore[attr-defined]
        cl, sl = np.cos(lat), np.sin(lat)
        n_prime = self._a2 / np.hypot(a * cl, b * sl)  # type: ignore[attr-defined]
        ecef = np.stack(
            np.broadcast_arrays(
                (n_prime + h) * cl * np.cos(lon), (n_prime + h) * cl * np.sin(lon), (n_prime * (b / a) ** 2 + h) * sl
            ),
            axis=-1,
        )
        return np.asarray((ecef - self._ecef0) @ self._ned_from_ecef.T)  # type: ignore[attr-defined]

    def rows_to_ned(self, lla: FloatArray) -> FloatArray:
        """Rows (N, K >= 3) of (lat_deg, lon_deg, alt_m, ...) to local NED positions (N, 3), metres.

        The same arithmetic as :meth:`geodetic_to_ned`, bitwise, with fewer numpy calls on tiny
        arrays (lat and lon share one cos and one sin call, the ECEF columns are written in place):
        a swarm converts its whole fleet with it every physics step.
        """
        a, b = self._ab  # type: ignore[attr-defined]
        ang = np.radians(lla[:, :2])  # (N, 2) lat, lon, rad; contiguous, so the trig takes numpy's fast path
        c, s = np.cos(ang), np.sin(ang)
        cl, sl = c[:, 0], s[:, 0]
        h = lla[:, 2]
        n_prime = self._a2 / np.hypot(a * cl, b * sl)  # type: ignore[attr-defined]
        t = (n_prime + h) * cl
        ecef = np.empty((len(lla), 3))
        np.multiply(t, c[:, 1], out=ecef[:, 0])
        np.multiply(t, s[:, 1], out=ecef[:, 1])
        np.multiply(n_prime * self._b2_a2 + h, sl, out=ecef[:, 2])  # type: ignore[attr-defined]
        return np.asarray((ecef - self._ecef0) @ self._ned_from_ecef.T)  # type: ignore[attr-defined]

    def ned_to_geodetic(self, pos_ned_m: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Local NED positions (..., 3) in metres to (lat_deg, lon_deg, alt_m), each of shape (...)."""
        p = np.asarray(pos_ned_m, dtype=float)
        if p.shape[-1:] != (3,):
            raise ValueError(f"pos_ned_m must have shape (..., 3), got {p.shape}")
        lat, lon, alt = pymap3d.ned2geodetic(p[..., 0], p[..., 1], p[..., 2], self.lat_deg, self.lon_deg, self.alt_m)
        return (
            np.asarray(lat, dtype=np.float64),
            np.asarray(lon, dtype=np.float64),
            np.asarray(alt, dtype=np.float64),
        )
