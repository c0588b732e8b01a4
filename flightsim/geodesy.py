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

    def geodetic_to_ned(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> FloatArray:
        """Geodetic points (lat, lon in degrees, ellipsoidal height in m; matching shapes (...))
        to local NED positions (..., 3) in metres."""
        n, e, d = pymap3d.geodetic2ned(
            np.asarray(lat_deg, dtype=float),
            np.asarray(lon_deg, dtype=float),
            np.asarray(alt_m, dtype=float),
            self.lat_deg,
            self.lon_deg,
            self.alt_m,
        )
        return np.stack(np.broadcast_arrays(n, e, d), axis=-1).astype(np.float64)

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
