"""Range rays: the layout of the rays in the body frame and a sensor that casts them into a World.

Frames and units: body frame x forward, y right, z down; local NED; metres. Elevation is
positive up (towards body -z), azimuth positive to the right (towards body +y).

python-fcl has no ray query, so :class:`RaySensor` uses FCL for the broadphase only: every
UAV's fan of rays is enclosed in an axis-aligned box that is collided with the world's obstacle
tree, and the obstacles that touch it are the candidates. Exact distances then come from the
analytic ray-box, ray-cylinder and ray-sphere functions of :mod:`flightsim.geometry`, evaluated
for all candidate pairs and all rays at once with numpy. The ground (a plane) and other UAVs
(oriented boxes, pre-filtered by centre distance) are analytic too.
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

    def __init__(self, world: World, layout: RayLayout) -> None:
        self.world = world
        self.layout = layout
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
        self._fan_body = layout.fan_vertices_body_m()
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
            q, k = self._candidates(origin, rot)
            if len(q):
                dist = self._obstacle_distances(origin[q], dirs[q], k)  # (P, R)
                rows, cols = np.repeat(q, r), np.tile(np.arange(r), len(q))
                _scatter_min(best, kind, index, rows, cols, dist.reshape(-1), HIT_OBSTACLE, np.repeat(k, r))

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

    def _candidates(self, origin: FloatArray, rot: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Pairs (UAV, obstacle) whose FCL objects touch the axis-aligned box around the UAV's fan."""
        n = len(origin)
        self._alloc(n)
        # the fan's vertices in NED; their bounding box holds every ray segment
        verts = origin[:, None, :] + np.einsum("nij,vj->nvi", rot, self._fan_body)
        lo = verts.min(axis=1) - _PAD_M
        hi = verts.max(axis=1) + _PAD_M
        sides, centres = hi - lo, 0.5 * (hi + lo)
        for i in range(n):
            geom = self._query_geoms[i]
            geom.side = sides[i]
            geom.computeLocalAABB()
            # identity rotation: FCL then keeps the box's own AABB (a rotated one gets a loose cube)
            self._query_objs[i].setTranslation(centres[i])
        self._query_manager.update()
        return self.world.obstacle_pairs(self._query_manager, self._query_index)

    def _obstacle_distances(self, origin: FloatArray, dirs: FloatArray, k: NDArray[np.intp]) -> FloatArray:
        """Distances (P, R) along rays dirs (P, R, 3) from origins (P, 3) to obstacles k (P,)."""
        out = np.full(dirs.shape[:2], np.inf)
        o = np.broadcast_to(origin[:, None, :], dirs.shape)
        for code in (0, 1, 2):
            sel = np.nonzero(self._shape[k] == code)[0]
            if not len(sel):
                continue
            ks = k[sel]
            c = self._center[ks][:, None, :]
            if code == 0:
                out[sel] = geometry.ray_box(o[sel], dirs[sel], c, self._size[ks][:, None, :], self._rot[ks])
            elif code == 1:
                out[sel] = geometry.ray_cylinder(
                    o[sel], dirs[sel], c, self._radius[ks][:, None], self._height[ks][:, None], self._rot[ks]
                )
            else:
                out[sel] = geometry.ray_sphere(o[sel], dirs[sel], c, self._radius[ks][:, None])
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
        centre = np.linalg.norm(offset, axis=-1)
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
