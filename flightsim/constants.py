"""Physical constants and unit conversions, defined once for every package.

Pure Python floats (no numpy). SI units unless a name says otherwise; JSBSim's English units
(feet, pounds-force, slugs) convert through the ``*_PER_*`` factors (multiply a JSBSim value by
``M_PER_FT`` to get metres).
"""

from __future__ import annotations

G_M_S2 = 9.80665
"""Standard gravity, m/s^2 (the value JSBSim, PX4 and ArduPilot use)."""

M_PER_FT = 0.3048
"""Metres per international foot."""

N_PER_LBF = 4.4482216152605
"""Newtons per pound-force."""

KG_PER_SLUG = 14.593902937206364
"""Kilograms per slug (lbf s^2 / ft)."""

KG_M3_PER_SLUG_FT3 = KG_PER_SLUG / M_PER_FT**3
"""kg/m^3 per slug/ft^3 (air density)."""

WGS84_A_M = 6378137.0
"""WGS-84 semi-major axis, metres."""

WGS84_E2 = 6.69437999014e-3
"""WGS-84 first eccentricity squared (dimensionless)."""

__all__ = ["G_M_S2", "KG_M3_PER_SLUG_FT3", "KG_PER_SLUG", "M_PER_FT", "N_PER_LBF", "WGS84_A_M", "WGS84_E2"]
