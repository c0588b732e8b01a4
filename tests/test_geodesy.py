"""Geodesy and rotations against reference implementations."""

from __future__ import annotations

import numpy as np
import pymap3d

from flightsim.geodesy import GeodeticOrigin
from flightsim.geometry import rotation_ned_from_body, rotations_ned_from_body


def test_fast_geodetic_to_ned_matches_pymap3d() -> None:
    o = GeodeticOrigin(47.397742, 8.545594, 488.0)
    rng = np.random.default_rng(0)
    lat = o.lat_deg + rng.uniform(-0.05, 0.05, 2000)
    lon = o.lon_deg + rng.uniform(-0.05, 0.05, 2000)
    h = o.alt_m + rng.uniform(-100.0, 1000.0, 2000)
    ours = o.geodetic_to_ned(lat, lon, h)
    ref = np.stack(pymap3d.geodetic2ned(lat, lon, h, o.lat_deg, o.lon_deg, o.alt_m), axis=-1)
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    # round trip through the inverse
    back = np.stack(o.ned_to_geodetic(ours), axis=-1)
    np.testing.assert_allclose(back[:, 2], h, atol=1e-6)
    np.testing.assert_allclose(o.geodetic_to_ned(o.lat_deg, o.lon_deg, o.alt_m + 100.0), [0, 0, -100.0], atol=1e-6)


def test_vectorised_rotations_match_the_scalar_form_and_are_orthonormal() -> None:
    e = np.random.default_rng(1).uniform(-3.0, 3.0, (200, 3))
    r = rotations_ned_from_body(e)
    for k in range(len(e)):
        np.testing.assert_allclose(r[k], rotation_ned_from_body(*e[k]), atol=1e-15)
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    # yaw 90°: body x (nose) points east
    np.testing.assert_allclose(
        rotation_ned_from_body(0.0, 0.0, np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15
    )
