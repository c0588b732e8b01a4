"""Analytic geometry of the scenario's obstacle shapes, in the local NED frame.

Used for validation (is a start or checkpoint inside an obstacle?), coverage estimates and as
the reference that the FCL-based world and ray sensor are tested against. Pure numpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# numpy reduces a short last axis (length 3 here) one element group at a time, ~10x slower than
# three elementwise calls on (P, R, 3) batches; these helpers give the same bits (max and min are
# exact; numpy sums three elements as (x0 + x1) + x2, which the tests pin).


def _max3(x: FloatArray) -> FloatArray:
    """np.max(x, axis=-1) for a last axis of length 3."""
    return np.maximum(np.maximum(x[..., 0], x[..., 1]), x[..., 2])


def _min3(x: FloatArray) -> FloatArray:
    """np.min(x, axis=-1) for a last axis of length 3."""
    return np.minimum(np.minimum(x[..., 0], x[..., 1]), x[..., 2])


def _dot3(x: FloatArray, y: FloatArray) -> FloatArray:
    """np.sum(x * y, axis=-1) for a last axis of length 3 (same summation order)."""
    p = x * y
    return np.asarray((p[..., 0] + p[..., 1]) + p[..., 2])


def rotation_ned_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Rotation matrix (3, 3) taking body-frame vectors to NED: R = Rz(yaw) Ry(pitch) Rx(roll).

    The aerospace Z-Y-X (yaw, pitch, roll) convention, the same as JSBSim's Euler angles.
    """
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _to_local(points_ned_m: ArrayLike, center_ned_m: ArrayLike, rot_ned_body: FloatArray) -> FloatArray:
    """Points (..., 3) in NED to the shape's own frame (R^T (p - c))."""
    p = np.asarray(points_ned_m, dtype=float) - np.asarray(center_ned_m, dtype=float)
    return np.asarray(p @ rot_ned_body)


def inside_box(
    points_ned_m: ArrayLike, center_ned_m: ArrayLike, size_m: ArrayLike, rot_ned_body: FloatArray
) -> NDArray[np.bool_]:
    """True where points (..., 3) lie inside (or on) an oriented box of full edge lengths size_m (3,)."""
    local = _to_local(points_ned_m, center_ned_m, rot_ned_body)
    half = 0.5 * np.asarray(size_m, dtype=float)
    return np.asarray(np.all(np.abs(local) <= half, axis=-1))


def inside_cylinder(
    points_ned_m: ArrayLike, center_ned_m: ArrayLike, radius_m: float, height_m: float, rot_ned_body: FloatArray
) -> NDArray[np.bool_]:
    """True where points (..., 3) lie inside a cylinder whose axis is its local z (NED down, unrotated)."""
    local = _to_local(points_ned_m, center_ned_m, rot_ned_body)
    radial = np.hypot(local[..., 0], local[..., 1])
    return np.asarray((radial <= radius_m) & (np.abs(local[..., 2]) <= 0.5 * height_m))


def inside_sphere(points_ned_m: ArrayLike, center_ned_m: ArrayLike, radius_m: float) -> NDArray[np.bool_]:
    """True where points (..., 3) lie inside a sphere."""
    d = np.asarray(points_ned_m, dtype=float) - np.asarray(center_ned_m, dtype=float)
    return np.asarray(np.linalg.norm(d, axis=-1) <= radius_m)


def distance_box(
    points_ned_m: ArrayLike, center_ned_m: ArrayLike, size_m: ArrayLike, rot_ned_body: FloatArray
) -> FloatArray:
    """(...,) distance, metres, from points (..., 3) to an oriented box's surface (0 inside)."""
    local = _to_local(points_ned_m, center_ned_m, rot_ned_body)
    excess = np.maximum(np.abs(local) - 0.5 * np.asarray(size_m, dtype=float), 0.0)
    return np.asarray(np.linalg.norm(excess, axis=-1))


def distance_cylinder(
    points_ned_m: ArrayLike, center_ned_m: ArrayLike, radius_m: float, height_m: float, rot_ned_body: FloatArray
) -> FloatArray:
    """(...,) distance, metres, from points (..., 3) to a capped cylinder (axis its local z; 0 inside)."""
    local = _to_local(points_ned_m, center_ned_m, rot_ned_body)
    radial = np.maximum(np.hypot(local[..., 0], local[..., 1]) - radius_m, 0.0)
    axial = np.maximum(np.abs(local[..., 2]) - 0.5 * height_m, 0.0)
    return np.asarray(np.hypot(radial, axial))


def distance_sphere(points_ned_m: ArrayLike, center_ned_m: ArrayLike, radius_m: float) -> FloatArray:
    """(...,) distance, metres, from points (..., 3) to a sphere's surface (0 inside)."""
    d = np.asarray(points_ned_m, dtype=float) - np.asarray(center_ned_m, dtype=float)
    return np.asarray(np.maximum(np.linalg.norm(d, axis=-1) - radius_m, 0.0))


def ray_box(
    origin_m: ArrayLike, dir_unit: ArrayLike, center_ned_m: ArrayLike, size_m: ArrayLike, rot_ned_body: FloatArray
) -> FloatArray:
    """Distance along rays to an oriented box (slab method); inf where missed, 0 where the origin is inside.

    origin_m, dir_unit: (..., 3) in NED; dir_unit must be unit length. Returns (...,).
    A batch of P boxes, R rays each: origin_m, dir_unit (P, R, 3), center_ned_m and size_m
    (P, 1, 3), rot_ned_body (P, 3, 3); returns (P, R).
    """
    o = _to_local(origin_m, center_ned_m, rot_ned_body)
    d = np.asarray(np.asarray(dir_unit, dtype=float) @ rot_ned_body)
    return ray_box_local(o, d, 0.5 * np.asarray(size_m, dtype=float))


def ray_box_local(o: FloatArray, d: FloatArray, half: FloatArray) -> FloatArray:
    """:func:`ray_box` in the box's own frame: origins o and unit directions d (..., 3) already
    rotated into it (relative to the centre), half = half edge lengths (broadcast to (..., 3))."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / d
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
    # a zero direction component: the slab is either always or never crossed
    parallel = d == 0.0
    tmin_ax = np.minimum(t1, t2)
    tmax_ax = np.maximum(t1, t2)
    if parallel.any():
        inside_slab = np.abs(o) <= half
        tmin_ax = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), tmin_ax)
        tmax_ax = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), tmax_ax)
    t_near = _max3(tmin_ax)
    t_far = _min3(tmax_ax)
    hit = (t_near <= t_far) & (t_far >= 0.0)
    return np.where(hit, np.maximum(t_near, 0.0), np.inf)


def ray_sphere(
    origin_m: ArrayLike, dir_unit: ArrayLike, center_ned_m: ArrayLike, radius_m: float | ArrayLike
) -> FloatArray:
    """Distance along unit rays (..., 3) to a sphere; inf where missed, 0 where the origin is inside.

    A batch of P spheres, R rays each: origin_m, dir_unit (P, R, 3), center_ned_m (P, 1, 3),
    radius_m (P, 1); returns (P, R).
    """
    oc = np.asarray(origin_m, dtype=float) - np.asarray(center_ned_m, dtype=float)
    return ray_sphere_rel(oc, np.asarray(dir_unit, dtype=float), np.asarray(radius_m, dtype=float) ** 2)


def ray_sphere_rel(oc: FloatArray, d: FloatArray, radius_sq: FloatArray) -> FloatArray:
    """:func:`ray_sphere` from the origins relative to the centre, oc = origin - centre (..., 3),
    unit directions d (..., 3) and radius_sq = r^2 (broadcast to (...))."""
    b = _dot3(oc, d)
    c = _dot3(oc, oc) - radius_sq
    disc = b * b - c
    sq = np.sqrt(np.maximum(disc, 0.0))
    nb = -b  # negation is exact: -b - sq and -b + sq, bit for bit
    t0, t1 = nb - sq, nb + sq
    t = np.where(c <= 0.0, 0.0, np.where(t0 >= 0.0, t0, np.inf))
    return np.where((disc >= 0.0) & (t1 >= 0.0), t, np.inf)


def ray_cylinder(
    origin_m: ArrayLike,
    dir_unit: ArrayLike,
    center_ned_m: ArrayLike,
    radius_m: float | ArrayLike,
    height_m: float | ArrayLike,
    rot_ned_body: FloatArray,
) -> FloatArray:
    """Distance along unit rays (..., 3) to a capped cylinder (axis = local z); inf where missed.

    0 where the origin is inside. A batch of P cylinders, R rays each: origin_m, dir_unit
    (P, R, 3), center_ned_m (P, 1, 3), radius_m and height_m (P, 1), rot_ned_body (P, 3, 3);
    returns (P, R).
    """
    radius_m = np.asarray(radius_m, dtype=float)
    o = _to_local(origin_m, center_ned_m, rot_ned_body)
    d = np.asarray(np.asarray(dir_unit, dtype=float) @ rot_ned_body)
    return ray_cylinder_local(o, d, radius_m**2, 0.5 * np.asarray(height_m, dtype=float))


def ray_cylinder_local(o: FloatArray, d: FloatArray, radius_sq: FloatArray, half_height: FloatArray) -> FloatArray:
    """:func:`ray_cylinder` in the cylinder's own frame (axis = z): origins o and unit directions d
    (..., 3) already rotated into it (relative to the centre); radius_sq = r^2 and half_height
    broadcast to (...). Both caps are evaluated in one stacked pass (fewer numpy calls)."""
    h = np.asarray(half_height)
    o0, o1, o2 = o[..., 0], o[..., 1], o[..., 2]
    d0, d1, d2 = d[..., 0], d[..., 1], d[..., 2]
    # side surface: |(o + t d)_xy| = r
    a = d0**2 + d1**2
    b = o0 * d0 + o1 * d1
    c = o0**2 + o1**2 - radius_sq
    disc = b * b - a * c
    # a ray parallel to the axis (a = 0) or to the caps (d_z = 0) gives inf / nan here, which
    # every test below rejects (so they need no a > 0 or d_z != 0 of their own)
    zc = np.array((-h, h))  # the cap planes z = -h, +h, stacked on a new axis 0
    zc = zc.reshape((2,) + (1,) * (o2.ndim - zc.ndim + 1) + zc.shape[1:])
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        t_side = (-b - sq) / a
        z_side = o2 + t_side * d2
        t_cap = (zc - o2) / d2  # (2, ...)
        x = o0 + t_cap * d0
        y = o1 + t_cap * d1
        r2 = x * x + y * y
    abs_z = np.abs(o2)
    best = np.where((disc >= 0) & (t_side >= 0) & (np.abs(z_side) <= h) & (c > 0), t_side, np.inf)
    cap = np.where((t_cap >= 0) & (r2 <= radius_sq) & (abs_z > h), t_cap, np.inf)
    # caps: z = -h, then z = +h (a cap replaces the hit so far only if strictly nearer)
    best = np.where(cap[0] < best, cap[0], best)
    best = np.where(cap[1] < best, cap[1], best)
    inside = (c <= 0) & (abs_z <= h)
    return np.where(inside, 0.0, best)


def rotations_ned_from_body(euler_rad: ArrayLike) -> FloatArray:
    """Vectorised :func:`rotation_ned_from_body`: euler_rad (..., 3) roll, pitch, yaw -> (..., 3, 3)."""
    e = np.asarray(euler_rad, dtype=float)
    c, s = np.cos(e), np.sin(e)
    cr, cp, cy = c[..., 0], c[..., 1], c[..., 2]
    sr, sp, sy = s[..., 0], s[..., 1], s[..., 2]
    out = np.empty(e.shape[:-1] + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out
