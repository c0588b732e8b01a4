"""Range rays: the layout of the rays in the body frame and a sensor that casts them into a World.

Frames and units: body frame x forward, y right, z down; local NED; metres. Elevation is
positive up (towards body -z), azimuth positive to the right (towards body +y).

python-fcl has no ray query, so :class:`RaySensor` uses FCL for the broadphase only: every
UAV's fan of rays is enclosed in an axis-aligned box that is collided with the world's obstacle
tree, and the obstacles that touch it are the candidates. Exact distances then come from the
analytic ray-box, ray-cylinder and ray-sphere functions of :mod:`flightsim.geometry`, evaluated
for all candidate pairs and all rays at once with numpy. The ground (a plane) and other UAVs
(oriented boxes, pre-filtered by centre distance) are analytic too.

By default the FCL query is cached per UAV (``cache_margin_m``): FCL finds the obstacles touching
a cube of half-side range + margin around the ray origin, which holds every fan the UAV can cast
until its origin has moved more than the margin (max-norm), whatever its attitude; each cast then
keeps the cached obstacles whose bounding boxes overlap the current fan's box. That is a superset
of the uncached candidates with the same exact distances, so the hits are the same; ties between
obstacles at exactly the same distance go to the lowest obstacle index on both paths.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import fcl
import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightsim import geometry
from flightsim.world import World

if TYPE_CHECKING:
    from flightsim.scenario import Rays, Scenario

FloatArray = NDArray[np.float64]

HIT_NONE = 0
"""hit_kind: nothing within range."""
HIT_OBSTACLE = 1
"""hit_kind: a static obstacle."""
HIT_GROUND = 2
"""hit_kind: the ground plane."""
HIT_UAV = 3
"""hit_kind: another UAV's airframe box."""

# the candidate boxes are padded by this much so that rays grazing their faces stay candidates
_PAD_M = 1e-3
DEFAULT_CACHE_MARGIN_M = 30.0
"""Default max-norm travel of a UAV's ray origin, metres, before its cached candidates are re-queried."""
# the cached query cube is this much larger again, so every fan box it must hold is strictly inside it
_CUBE_SLACK_M = 1.0


@dataclass(frozen=True, eq=False)
class RayLayout:
    """Unit ray directions in the body frame, plane by plane, each plane left to right."""

    dirs_body: FloatArray
    """(R, 3) unit directions, body frame."""
    elevation_deg: FloatArray
    """(R,) elevation of each ray above the body x-y plane, degrees (positive up)."""
    azimuth_deg: FloatArray
    """(R,) azimuth of each ray, degrees (positive right of the nose)."""
    range_m: float
    """Maximum range, metres; a ray that hits nothing reports this."""

    @classmethod
    def make(
        cls,
        planes_deg: ArrayLike = (0.0, 30.0, -30.0),
        per_plane: int = 5,
        half_angle_deg: float = 70.0,
        range_m: float = 250.0,
    ) -> RayLayout:
        """Rays on planes of the given elevations, per_plane of them evenly over [-half, +half] azimuth.

        One ray per plane points straight ahead in azimuth. The defaults are the paper's 15 rays.
        """
        planes = np.atleast_1d(np.asarray(planes_deg, dtype=float))
        if per_plane < 1 or planes.size == 0:
            raise ValueError("expected at least one ray")
        if range_m <= 0.0:
            raise ValueError(f"expected a positive range, got {range_m}")
        az_one = np.linspace(-half_angle_deg, half_angle_deg, per_plane) if per_plane > 1 else np.zeros(1)
        el = np.repeat(planes, per_plane)
        az = np.tile(az_one, planes.size)
        el_r, az_r = np.radians(el), np.radians(az)
        dirs = np.stack([np.cos(el_r) * np.cos(az_r), np.cos(el_r) * np.sin(az_r), -np.sin(el_r)], axis=-1)
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        return cls(dirs_body=dirs, elevation_deg=el, azimuth_deg=az, range_m=float(range_m))

    @classmethod
    def from_config(cls, rays: Rays) -> RayLayout:
        """The layout of a scenario's ``sensors.rays`` table."""
        return cls.make(rays.planes_deg, rays.per_plane, rays.half_angle_deg, rays.range_m)

    @classmethod
    def from_scenario(cls, scn: Scenario) -> RayLayout:
        """The layout of a scenario's sensors."""
        return cls.from_config(scn.sensors.rays)

    @property
    def n_rays(self) -> int:
        """Number of rays R."""
        return int(self.dirs_body.shape[0])

    def fan_vertices_body_m(self) -> FloatArray:
        """(R + 1, 3) the origin and every ray's end point, body frame: their hull holds every ray."""
        return np.vstack([np.zeros((1, 3)), self.range_m * self.dirs_body])


@dataclass(frozen=True, eq=False)
class RayHits:
    """What N UAVs' R rays hit."""

    distance_m: FloatArray
    """(N, R) distance from the ray origin to the first hit, metres; range_m where nothing is hit."""
    hit_vec_ned_m: FloatArray
    """(N, R, 3) vector from the ray origin to the hit point (or to the ray's end), NED metres."""
    hit_kind: NDArray[np.int8]
    """(N, R) HIT_NONE (0), HIT_OBSTACLE (1), HIT_GROUND (2) or HIT_UAV (3)."""
    hit_index: NDArray[np.int32]
    """(N, R) obstacle index (World.obstacles) or UAV index of the hit; -1 for none and the ground."""


_SHAPE_CODES = {"box": 0, "cylinder": 1, "sphere": 2}


class RaySensor:
    """Casts a :class:`RayLayout` into a :class:`World` for a fleet of N UAVs at once."""

    def __init__(self, world: World, layout: RayLayout, cache_margin_m: float | None = DEFAULT_CACHE_MARGIN_M) -> None:
        """cache_margin_m: max-norm travel (metres) of a ray origin before its cached obstacle
        candidates are queried again from FCL; None queries FCL for every cast (the reference path)."""
        self.world = world
        self.layout = layout
        if cache_margin_m is not None and not (cache_margin_m >= 0.0 and np.isfinite(cache_margin_m)):
            raise ValueError(f"cache_margin_m must be finite and >= 0 (or None), got {cache_margin_m!r}")
        self.cache_margin_m = None if cache_margin_m is None else float(cache_margin_m)
        if self.cache_margin_m is not None:
            side = 2.0 * (layout.range_m + _PAD_M + self.cache_margin_m + _CUBE_SLACK_M)
            # axis-aligned (identity rotation): FCL keeps the cube's own AABB
            self._cube = fcl.CollisionObject(fcl.Box(side, side, side), fcl.Transform())
        obs = world.obstacles
        m = len(obs)
        # obstacle parameters as arrays, gathered per candidate pair
        self._shape = np.array([_SHAPE_CODES[o.shape] for o in obs], dtype=np.int8)
        self._center = np.array([o.center_ned_m for o in obs], dtype=float).reshape(m, 3)
        self._rot = np.array([o.rot_ned_body for o in obs], dtype=float).reshape(m, 3, 3)
        self._size = np.array([o.size_m if o.size_m is not None else np.zeros(3) for o in obs], dtype=float).reshape(
            m, 3
        )
        self._radius = np.array([o.radius_m for o in obs], dtype=float)
        self._height = np.array([o.height_m for o in obs], dtype=float)
        # what the analytic functions derive from those, once (the same operations, so the same bits)
        self._half = 0.5 * self._size
        self._radius_sq = self._radius**2
        self._half_height = 0.5 * self._height
        self._fan_body = layout.fan_vertices_body_m()
        self._fan_body_t = np.ascontiguousarray(self._fan_body.T)  # (3, R + 1)
        self._n = -1
        self._alloc(0)

    def _alloc(self, n: int) -> None:
        """One FCL query box per UAV, created once for a fleet of n."""
        if n == self._n:
            return
        self._query_geoms = [fcl.Box(1.0, 1.0, 1.0) for _ in range(n)]
        self._query_objs = [fcl.CollisionObject(g, fcl.Transform()) for g in self._query_geoms]
        self._query_index = {id(g): i for i, g in enumerate(self._query_geoms)}
        self._query_manager = fcl.DynamicAABBTreeCollisionManager()
        if n:
            self._query_manager.registerObjects(self._query_objs)
        self._query_manager.setup()
        self._n = n
        # per-UAV cache: the origin the cube was centred on (NaN: none yet) and its obstacles (ascending)
        self._cache_ref = np.full((n, 3), np.nan)
        self._cache_lists: list[NDArray[np.intp]] = [np.zeros(0, dtype=np.intp)] * n
        self._cache_q = np.zeros(0, dtype=np.intp)
        self._cache_k = np.zeros(0, dtype=np.intp)

    def cast(
        self,
        origin_ned_m: ArrayLike,
        rot_ned_body: ArrayLike,
        uav_pos_ned_m: ArrayLike | None = None,
        uav_rot_ned_body: ArrayLike | None = None,
    ) -> RayHits:
        """Cast every UAV's rays.

        origin_ned_m: (N, 3) ray origins (the noses), NED metres.
        rot_ned_body: (N, 3, 3) body-to-NED rotations that orient each UAV's rays.
        uav_pos_ned_m, uav_rot_ned_body: (N, 3) and (N, 3, 3) poses of the same N UAVs as
            targets (airframe box centres); None for no UAV targets. UAV i's rays never hit UAV i.

        Rays hit obstacles, the ground and other UAVs; a ray whose origin is inside something
        reports 0. Returns :class:`RayHits`.
        """
        origin = np.asarray(origin_ned_m, dtype=float).reshape(-1, 3)
        rot = np.asarray(rot_ned_body, dtype=float).reshape(-1, 3, 3)
        n, r = len(origin), self.layout.n_rays
        if rot.shape[0] != n:
            raise ValueError(f"expected {n} rotations, got {rot.shape[0]}")
        range_m = self.layout.range_m
        dirs = np.einsum("nij,rj->nri", rot, self.layout.dirs_body)  # (N, R, 3) NED
        best = np.full((n, r), np.inf)
        kind = np.zeros((n, r), dtype=np.int8)
        index = np.full((n, r), -1, dtype=np.int32)

        if self.world.obstacles and n:
            if self.cache_margin_m is None:
                q, k = self._candidates(origin, rot)
            else:
                q, k = self._candidates_cached(origin, rot)
            if len(q):
                dist = self._obstacle_distances(origin[q], dirs[q], k)  # (P, R)
                _fold_obstacles(best, kind, index, q, k, dist)

        ground_down = self.world.ground_down_m
        if ground_down is not None and n:
            dz = dirs[..., 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (ground_down - origin[:, 2:3]) / dz
            below = origin[:, 2:3] > ground_down  # the origin is under the ground
            t_ground = np.where(below, 0.0, np.where((dz > 0.0) & (t >= 0.0), t, np.inf))
            closer = t_ground < best
            best = np.where(closer, t_ground, best)
            kind[closer] = HIT_GROUND
            index[closer] = -1

        if uav_pos_ned_m is not None and n > 1:
            upos = np.asarray(uav_pos_ned_m, dtype=float).reshape(-1, 3)
            if uav_rot_ned_body is None:
                raise ValueError("uav_rot_ned_body is required with uav_pos_ned_m")
            urot = np.asarray(uav_rot_ned_body, dtype=float).reshape(-1, 3, 3)
            if len(upos) != n or len(urot) != n:
                raise ValueError(f"expected {n} UAV poses, got {len(upos)} and {len(urot)}")
            self._cast_uavs(origin, dirs, upos, urot, best, kind, index)

        miss = ~(best <= range_m)
        best[miss] = range_m
        kind[miss] = HIT_NONE
        index[miss] = -1
        return RayHits(distance_m=best, hit_vec_ned_m=dirs * best[..., None], hit_kind=kind, hit_index=index)

    def cast_from_uavs(self, pos_ned_m: ArrayLike, rot_ned_body: ArrayLike) -> RayHits:
        """Cast from each UAV's nose with the UAVs themselves as targets (the usual sensor reading).

        pos_ned_m: (N, 3) airframe box centres, NED metres; rot_ned_body: (N, 3, 3).
        """
        pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
        rot = np.asarray(rot_ned_body, dtype=float).reshape(-1, 3, 3)
        return self.cast(self.world.airframe.nose_ned_m(pos, rot), rot, pos, rot)

    def _fan_boxes(self, origin: FloatArray, rot: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(N, 3) lower and upper corners of the padded axis-aligned box around each UAV's fan, NED m."""
        # the fan's vertices in NED; their bounding box holds every ray segment
        # (N, 3, V); matmul is ~5x faster than einsum here, and the 1 mm pad dwarfs any rounding
        verts = origin[:, :, None] + rot @ self._fan_body_t
        return verts.min(axis=2) - _PAD_M, verts.max(axis=2) + _PAD_M

    def _candidates(self, origin: FloatArray, rot: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Pairs (UAV, obstacle) whose FCL objects touch the axis-aligned box around the UAV's fan,
        sorted by UAV, then obstacle. FCL is queried for every UAV (the uncached reference path)."""
        n = len(origin)
        self._alloc(n)
        lo, hi = self._fan_boxes(origin, rot)
        sides, centres = hi - lo, 0.5 * (hi + lo)
        for i in range(n):
            geom = self._query_geoms[i]
            geom.side = sides[i]
            geom.computeLocalAABB()
            # identity rotation: FCL then keeps the box's own AABB (a rotated one gets a loose cube)
            self._query_objs[i].setTranslation(centres[i])
        self._query_manager.update()
        q, k = self.world.obstacle_pairs(self._query_manager, self._query_index)
        order = np.lexsort((k, q))
        return q[order], k[order]

    def _candidates_cached(self, origin: FloatArray, rot: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """:meth:`_candidates`' superset from the per-UAV cache (see the module docstring), sorted alike.

        Every pair of the uncached path is here: its obstacle touches the fan box, which lies inside
        the UAV's cached cube, and so its bounding box overlaps the fan box.
        """
        n = len(origin)
        self._alloc(n)
        assert self.cache_margin_m is not None
        lo, hi = self._fan_boxes(origin, rot)
        # NaN references (no cache yet) compare False, so they are stale too
        fresh = np.abs(origin - self._cache_ref).max(axis=1) <= self.cache_margin_m
        if not fresh.all():
            for i in np.flatnonzero(~fresh).tolist():
                self._cube.setTranslation(origin[i])
                self._cache_lists[i] = self.world.obstacles_touching(self._cube)
                self._cache_ref[i] = origin[i]
            counts = [len(c) for c in self._cache_lists]
            self._cache_q = np.repeat(np.arange(n), counts)
            self._cache_k = np.concatenate(self._cache_lists)
        q, k = self._cache_q, self._cache_k
        w = self.world
        sep = (lo[q] <= w._obstacle_hi[k]) & (hi[q] >= w._obstacle_lo[k])  # (P, 3) overlap per axis
        keep = sep[:, 0] & sep[:, 1] & sep[:, 2]
        return q[keep], k[keep]

    def _obstacle_distances(self, origin: FloatArray, dirs: FloatArray, k: NDArray[np.intp]) -> FloatArray:
        """Distances (P, R) along rays dirs (P, R, 3) from origins (P, 3) to obstacles k (P,)."""
        # bitwise geometry.ray_box / ray_cylinder / ray_sphere per pair; boxes and cylinders share one
        # rotation into their frames (a batched matmul: each pair's product is computed on its own)
        out = np.empty(dirs.shape[:2])  # every pair is one of the three shapes
        o = np.broadcast_to(origin[:, None, :], dirs.shape)
        shape = self._shape[k]
        sphere = shape == 2
        sel = np.flatnonzero(sphere)
        if len(sel):
            ks = k[sel]
            out[sel] = geometry.ray_sphere(o[sel], dirs[sel], self._center[ks][:, None, :], self._radius[ks][:, None])
        sel = np.flatnonzero(~sphere)
        if len(sel):
            ks = k[sel]
            rot = self._rot[ks]
            ol = np.asarray((o[sel] - self._center[ks][:, None, :]) @ rot)  # R^T (p - c), as _to_local
            dl = np.asarray(dirs[sel] @ rot)
            is_box = shape[sel] == 0
            b = np.flatnonzero(is_box)
            if len(b):
                out[sel[b]] = geometry.ray_box_local(ol[b], dl[b], self._half[ks[b]][:, None, :])
            cyl = np.flatnonzero(~is_box)
            if len(cyl):
                kc = ks[cyl]
                out[sel[cyl]] = geometry.ray_cylinder_local(
                    ol[cyl], dl[cyl], self._radius_sq[kc][:, None], self._half_height[kc][:, None]
                )
        return out

    def _cast_uavs(
        self,
        origin: FloatArray,
        dirs: FloatArray,
        upos: FloatArray,
        urot: FloatArray,
        best: FloatArray,
        kind: NDArray[np.int8],
        index: NDArray[np.int32],
    ) -> None:
        """Rays against the other UAVs' boxes, for the (UAV, ray, target) triples that can hit.

        A ray can only hit a target box if it passes within the box's bounding radius of the
        target's centre; that cheap test runs on every pair in range, the slab test on the rest.
        """
        radius = self.world.airframe.bounding_radius_m
        reach = self.layout.range_m + radius
        offset = upos[None, :, :] - origin[:, None, :]  # (N, N, 3) origin i -> target j
        sq = offset * offset  # np.linalg.norm(offset, axis=-1), bitwise, without its slow short-axis reduction
        centre = np.sqrt((sq[..., 0] + sq[..., 1]) + sq[..., 2])
        np.fill_diagonal(centre, np.inf)  # a UAV's rays never hit itself
        i, j = np.nonzero(centre <= reach)
        if not len(i):
            return
        v = offset[i, j]  # (P, 3)
        along = np.einsum("pk,prk->pr", v, dirs[i])  # (P, R) target centre's projection on each ray
        perp2 = np.einsum("pk,pk->p", v, v)[:, None] - along**2
        near = (along >= -radius) & (along <= reach) & (perp2 <= radius**2 * (1.0 + 1e-9))
        p, ray = np.nonzero(near)
        if not len(p):
            return
        rows, targets = i[p], j[p]
        size = np.broadcast_to(self.world.airframe.size_body_m, (len(p), 1, 3))
        dist = geometry.ray_box(
            origin[rows][:, None, :], dirs[rows, ray][:, None, :], upos[targets][:, None, :], size, urot[targets]
        )[:, 0]
        _scatter_min(best, kind, index, rows, ray, dist, HIT_UAV, targets)


def _fold_obstacles(
    best: FloatArray,
    kind: NDArray[np.int8],
    index: NDArray[np.int32],
    q: NDArray[np.intp],
    k: NDArray[np.intp],
    dist: FloatArray,
) -> None:
    """Fold obstacle distances dist (P, R) of pairs (UAV q, obstacle k), sorted by (q, k), into
    best / kind / index (N, R) (all still empty): the nearest hit of each ray; ties go to the
    lowest obstacle index (the first of the pairs), whatever the order a broadphase found them in.
    """
    n, r = best.shape
    counts = np.bincount(q, minlength=n)
    kmax = int(counts.max())
    # the pairs into a dense (N, kmax, R) block, padded with misses; slot = rank within the UAV's pairs
    slot = np.arange(len(q)) - (np.cumsum(counts) - counts)[q]
    dense = np.full((n, kmax, r), np.inf)
    dense[q, slot] = dist
    first = dense.argmin(axis=1)  # (N, R): the first minimum
    best[:] = np.take_along_axis(dense, first[:, None, :], axis=1)[:, 0, :]
    obst = np.full((n, kmax), -1, dtype=np.int32)
    obst[q, slot] = k
    hit = best < np.inf
    kind[hit] = HIT_OBSTACLE
    index[hit] = np.take_along_axis(obst, first, axis=1)[hit]


def _scatter_min(
    best: FloatArray,
    kind: NDArray[np.int8],
    index: NDArray[np.int32],
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
    dist: FloatArray,
    hit_kind: int,
    hit_index: NDArray[np.intp],
) -> None:
    """Fold candidate distances dist (K,) for (UAV rows (K,), ray cols (K,)) into best (N, R).

    Where a candidate improves on best, kind and index take its hit_kind and hit_index (K,).
    """
    before = best.copy()
    np.minimum.at(best, (rows, cols), dist)
    # attribute each improved (UAV, ray) to a candidate that attains the new minimum
    won = (dist == best[rows, cols]) & (best[rows, cols] < before[rows, cols])
    kind[rows[won], cols[won]] = hit_kind
    index[rows[won], cols[won]] = hit_index[won]


__all__ = ["HIT_GROUND", "HIT_NONE", "HIT_OBSTACLE", "HIT_UAV", "RayHits", "RayLayout", "RaySensor"]
