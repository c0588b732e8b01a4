"""The ray sensor's narrowphase as one compiled loop (numba): pre-tests, exact distances and the fold.

:class:`flightsim.rays.RaySensor` finds the candidate (UAV, obstacle) pairs with FCL; this kernel
then takes every candidate pair, and every pair of distinct UAVs, through the tests of
:mod:`flightsim.rays` (the cone around the fan, then each ray against the target's padded bounding
sphere), computes the exact distance of each (UAV, ray, target) item that passes with the same
formulas as :mod:`flightsim.geometry` (slab method for boxes, quadratic for spheres, side and caps
for cylinders), adds the ground plane and keeps each ray's nearest hit. A numpy version of the same
work costs ~150 array calls per cast whatever the fleet size; this is one call (the figures in
``bench/flightsim_step.py``).

Results agree with :mod:`flightsim.geometry` to rounding (the tests compare them, item by item, to
1e-9 m): the arithmetic is the same, but numpy's small matrix products may fuse or reorder their
three-term sums.

Frames and units as :mod:`flightsim.rays`: NED metres, body-to-NED rotation matrices.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

SHAPE_BOX = 0
SHAPE_CYLINDER = 1
SHAPE_SPHERE = 2


@numba.njit(cache=True, nogil=True)
def _nmin(a: float, b: float) -> float:
    """np.minimum of two floats (NaN propagates)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


@numba.njit(cache=True, nogil=True)
def _nmax(a: float, b: float) -> float:
    """np.maximum of two floats (NaN propagates): max(a, b) = -min(-a, -b), negation being exact."""
    return -_nmin(-a, -b)


@numba.njit(cache=True, nogil=True)
def _box_local(o0: float, o1: float, o2: float, d0: float, d1: float, d2: float,
               h0: float, h1: float, h2: float) -> float:  # fmt: skip
    """geometry.ray_box_local for one ray: distance to the box of half sizes h, inf if missed, 0 inside."""
    t_near = -math.inf
    t_far = math.inf
    for ax in range(3):
        if ax == 0:
            o, d, h = o0, d0, h0
        elif ax == 1:
            o, d, h = o1, d1, h1
        else:
            o, d, h = o2, d2, h2
        if d == 0.0:
            # parallel to this slab: always or never inside it
            if abs(o) <= h:
                lo, hi = -math.inf, math.inf
            else:
                lo, hi = math.inf, -math.inf
        else:
            inv = 1.0 / d
            t1 = (-h - o) * inv
            t2 = (h - o) * inv
            lo, hi = _nmin(t1, t2), _nmax(t1, t2)
        t_near = lo if ax == 0 else _nmax(t_near, lo)
        t_far = hi if ax == 0 else _nmin(t_far, hi)
    if t_near <= t_far and t_far >= 0.0:
        return _nmax(t_near, 0.0)
    return math.inf


@numba.njit(cache=True, nogil=True)
def _sphere_rel(oc0: float, oc1: float, oc2: float, d0: float, d1: float, d2: float, radius_sq: float) -> float:
    """geometry.ray_sphere_rel for one ray (oc = origin - centre)."""
    b = (oc0 * d0 + oc1 * d1) + oc2 * d2
    c = ((oc0 * oc0 + oc1 * oc1) + oc2 * oc2) - radius_sq
    disc = b * b - c
    sq = math.sqrt(_nmax(disc, 0.0))
    t0, t1 = -b - sq, -b + sq
    if not (disc >= 0.0 and t1 >= 0.0):
        return math.inf
    if c <= 0.0:
        return 0.0
    return t0 if t0 >= 0.0 else math.inf


@numba.njit(cache=True, nogil=True)
def _cylinder_local(o0: float, o1: float, o2: float, d0: float, d1: float, d2: float,
                    radius_sq: float, h: float) -> float:  # fmt: skip
    """geometry.ray_cylinder_local for one ray (axis = local z, half height h)."""
    a = d0 * d0 + d1 * d1
    b = o0 * d0 + o1 * d1
    c = (o0 * o0 + o1 * o1) - radius_sq
    abs_z = abs(o2)
    if c <= 0.0 and abs_z <= h:
        return 0.0
    disc = b * b - a * c
    best = math.inf
    if disc >= 0.0 and c > 0.0 and a != 0.0:
        t_side = (-b - math.sqrt(disc)) / a
        if t_side >= 0.0 and abs(o2 + t_side * d2) <= h:
            best = t_side
    if abs_z > h and d2 != 0.0:
        # caps z = -h, then z = +h: a cap replaces the hit so far only if strictly nearer
        for zc in (-h, h):
            t_cap = (zc - o2) / d2
            if t_cap >= 0.0:
                x = o0 + t_cap * d0
                y = o1 + t_cap * d1
                if x * x + y * y <= radius_sq and t_cap < best:
                    best = t_cap
    return best


@numba.njit(cache=True, nogil=True)
def _item_distance(shape: int, o: FloatArray, d: FloatArray, c: FloatArray, r: FloatArray,
                   half: FloatArray, radius_sq: float, half_height: float) -> float:  # fmt: skip
    """Exact distance along the unit ray o + t d (NED) to a target of centre c, rotation r (3, 3)."""
    p0, p1, p2 = o[0] - c[0], o[1] - c[1], o[2] - c[2]
    if shape == SHAPE_SPHERE:
        return _sphere_rel(p0, p1, p2, d[0], d[1], d[2], radius_sq)
    # into the target's frame: R^T (o - c) and R^T d
    l0 = (p0 * r[0, 0] + p1 * r[1, 0]) + p2 * r[2, 0]
    l1 = (p0 * r[0, 1] + p1 * r[1, 1]) + p2 * r[2, 1]
    l2 = (p0 * r[0, 2] + p1 * r[1, 2]) + p2 * r[2, 2]
    e0 = (d[0] * r[0, 0] + d[1] * r[1, 0]) + d[2] * r[2, 0]
    e1 = (d[0] * r[0, 1] + d[1] * r[1, 1]) + d[2] * r[2, 1]
    e2 = (d[0] * r[0, 2] + d[1] * r[1, 2]) + d[2] * r[2, 2]
    if shape == SHAPE_BOX:
        return _box_local(l0, l1, l2, e0, e1, e2, half[0], half[1], half[2])
    return _cylinder_local(l0, l1, l2, e0, e1, e2, radius_sq, half_height)


@numba.njit(cache=True, nogil=True)
def _pair(i: int, k: int, origin: FloatArray, rot: FloatArray, dirs: FloatArray, dirs_body: FloatArray,
          centers: FloatArray, rots: FloatArray, shape: NDArray[np.int8], half: FloatArray,
          radius_sq: FloatArray, half_height: FloatArray, rho: FloatArray, rho_range: FloatArray,
          prio: NDArray[np.intp], axis_body: FloatArray, cone_cos: float,
          best: FloatArray, best_t: NDArray[np.intp]) -> None:  # fmt: skip
    """Fold the hits of UAV i's rays on target k into best / best_t (the pre-tests first)."""
    v0 = centers[k, 0] - origin[i, 0]
    v1 = centers[k, 1] - origin[i, 1]
    v2 = centers[k, 2] - origin[i, 2]
    # the centre in the caster's body frame: R^T v
    b0 = (v0 * rot[i, 0, 0] + v1 * rot[i, 1, 0]) + v2 * rot[i, 2, 0]
    b1 = (v0 * rot[i, 0, 1] + v1 * rot[i, 1, 1]) + v2 * rot[i, 2, 1]
    b2 = (v0 * rot[i, 0, 2] + v1 * rot[i, 1, 2]) + v2 * rot[i, 2, 2]
    rr = rho[k]
    lim = ((v0 * v0 + v1 * v1) + v2 * v2) - rr * rr  # a ray passes within rr of the centre iff along^2 >= lim
    if cone_cos > 0.0:
        # can the sphere meet the cone around the fan's axis that holds every ray? (flightsim.rays)
        ax = (b0 * axis_body[0] + b1 * axis_body[1]) + b2 * axis_body[2]
        if not ax >= cone_cos * math.sqrt(max(lim, 0.0)) - rr:
            return
    sk = shape[k]
    rsq = radius_sq[k] if sk != SHAPE_BOX else 0.0
    hh = half_height[k] if sk == SHAPE_CYLINDER else 0.0
    pk = prio[k]
    for ray in range(dirs_body.shape[0]):
        along = (b0 * dirs_body[ray, 0] + b1 * dirs_body[ray, 1]) + b2 * dirs_body[ray, 2]
        if not (along * along >= lim and along <= rho_range[k]):
            continue
        t = _item_distance(sk, origin[i], dirs[i, ray], centers[k], rots[k], half[k], rsq, hh)
        bt = best[i, ray]
        if t < bt or (t == bt and best_t[i, ray] >= 0 and pk < prio[best_t[i, ray]]):
            best[i, ray] = t
            best_t[i, ray] = k


@numba.njit(cache=True, nogil=True)
def cast_kernel(origin: FloatArray, rot: FloatArray, dirs: FloatArray, dirs_body: FloatArray,
                pair_src: NDArray[np.intp], pair_tgt: NDArray[np.intp], uav_targets: bool,
                centers: FloatArray, rots: FloatArray, shape: NDArray[np.int8], half: FloatArray,
                radius_sq: FloatArray, half_height: FloatArray, rho: FloatArray, rho_range: FloatArray,
                prio: NDArray[np.intp], axis_body: FloatArray, cone_cos: float, n_obstacles: int,
                ground_down_m: float, has_ground: bool, range_m: float,
                best: FloatArray, best_t: NDArray[np.intp]) -> None:  # fmt: skip
    """Nearest hit of every ray of N UAVs, written into best (N, R) and best_t (N, R).

    origin (N, 3) ray origins and rot (N, 3, 3) body-to-NED rotations of the casters; dirs (N, R, 3)
    their rays in NED, dirs_body (R, 3) in the body frame. pair_src, pair_tgt (P,): candidate
    (caster, obstacle) pairs; with uav_targets every caster i also tests every UAV j != i, target
    n_obstacles + j. Targets t (obstacles, then UAVs): centers (T, 3), rots (T, 3, 3), shape (T,),
    half (T, 3) box half sizes, radius_sq and half_height (M,) of the obstacles, rho and rho_range (T,)
    padded bounding radii and range + rho, prio (T + 1,) tie ranks (index T: the ground, which is
    tested on every ray when has_ground). best must come in as +inf and best_t as -1: on return each
    ray holds its nearest distance and target (exact ties to the lowest prio); a ray whose nearest
    is beyond range_m (or none) reads range_m and -1.
    """
    n = origin.shape[0]
    for p in range(pair_src.shape[0]):
        _pair(pair_src[p], pair_tgt[p], origin, rot, dirs, dirs_body, centers, rots, shape, half, radius_sq,
              half_height, rho, rho_range, prio, axis_body, cone_cos, best, best_t)  # fmt: skip
    if uav_targets:
        for i in range(n):
            for j in range(n):
                if j != i:
                    _pair(i, n_obstacles + j, origin, rot, dirs, dirs_body, centers, rots, shape, half, radius_sq,
                          half_height, rho, rho_range, prio, axis_body, cone_cos, best, best_t)  # fmt: skip
    ground = n_obstacles + n
    for i in range(n):
        for ray in range(dirs_body.shape[0]):
            if has_ground:
                dz = dirs[i, ray, 2]
                if origin[i, 2] > ground_down_m:
                    t = 0.0  # the origin is under the ground
                elif dz > 0.0:
                    t = (ground_down_m - origin[i, 2]) / dz
                    if not t >= 0.0:
                        t = math.inf
                else:
                    t = math.inf
                bt = best[i, ray]
                if t < bt or (t == bt and best_t[i, ray] >= 0 and prio[ground] < prio[best_t[i, ray]]):
                    best[i, ray] = t
                    best_t[i, ray] = ground
            if not best[i, ray] <= range_m:
                best[i, ray] = range_m
                best_t[i, ray] = -1
