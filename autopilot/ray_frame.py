"""A vehicle's ray sensor frame: the latest distances and each ray's orientation (for DISTANCE_SENSOR).

Its own module so that :mod:`autopilot.vehicle` (which holds a RayFrame) and
:mod:`autopilot.telemetry` (which reads vehicles) do not import each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass
class RayFrame:
    """The latest ray distances of one vehicle."""

    distance_m: FloatArray
    """(R,) distances, m (range_m where nothing is hit)."""
    quats: FloatArray
    """(R, 4) per-ray orientation quaternions (w, x, y, z) in the body frame."""
    range_m: float


def ray_quaternions(dirs_body: FloatArray) -> FloatArray:
    """(R, 4) quaternions rotating body x onto each (R, 3) unit ray direction (yaw then pitch)."""
    out = np.zeros((len(dirs_body), 4))
    for k, d in enumerate(dirs_body):
        yaw = math.atan2(d[1], d[0])
        pitch = math.atan2(-d[2], math.hypot(d[0], d[1]))  # positive = up
        # body x -> direction: yaw about z, then pitch about the new y (in z-down axes a positive
        # rotation about y lifts the nose: R_y(pitch) x = (cos, 0, -sin))
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        out[k] = (cy * cp, -sy * sp, cy * sp, sy * cp)
    return out


__all__ = ["RayFrame", "ray_quaternions"]
