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


def test_rows_to_ned_is_bitwise_geodetic_to_ned() -> None:
    """Swarm's per-physics-step conversion: the same bits as the general one, for any fleet size."""
    o = GeodeticOrigin(47.4, 8.5, 400.0)
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 5, 8, 20, 33, 100):
        rows = np.column_stack(
            [
                o.lat_deg + rng.normal(0.0, 0.05, n),
                o.lon_deg + rng.normal(0.0, 0.05, n),
                o.alt_m + rng.uniform(-50.0, 900.0, n),
                rng.normal(size=(n, 3)),  # attitude columns are ignored
            ]
        )
        np.testing.assert_array_equal(o.rows_to_ned(rows), o.geodetic_to_ned(rows[:, 0], rows[:, 1], rows[:, 2]))


def test_short_axis_helpers_are_bitwise_numpy_reductions() -> None:
    from flightsim.geometry import _dot3, _max3, _min3
    from flightsim.world import _norm3

    rng = np.random.default_rng(4)
    for shape in [(3,), (1, 3), (7, 3), (40, 15, 3), (2, 200, 3)]:
        x, y = rng.normal(size=shape) * 50.0, rng.normal(size=shape)
        np.testing.assert_array_equal(_max3(x), np.max(x, axis=-1))
        np.testing.assert_array_equal(_min3(x), np.min(x, axis=-1))
        np.testing.assert_array_equal(_dot3(x, y), np.sum(x * y, axis=-1))
        np.testing.assert_array_equal(_norm3(x), np.linalg.norm(x, axis=-1))
