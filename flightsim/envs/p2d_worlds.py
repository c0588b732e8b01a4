"""Procedural P2D worlds: a new solvable map, swarm and set of starts and goals for every training episode.

:func:`generate_world` draws one world from a seed and :class:`WorldParams` (``presets/p2d_worlds.toml``):

1. the obstacle coverage, uniform in [coverage_min, coverage_max] (the paper's maps span 25-70 %);
2. a style, which gives every cell a rank in [0, 1] (cells ranked highest are filled first):
   ``blobs`` (a smooth random field, the paper maps' look), ``rectangles`` (axis-aligned blocks),
   ``walls`` (long thin walls with gaps), ``corridors`` (a maze of 3-cell passages) or ``mixed``
   (two of those in different regions of the map);
3. the swarm size (from ``swarm_sizes``), then starts and goals: from one edge band to the opposite
   one (north, south, east or west first) or, in ``scattered_fraction`` of the worlds, anywhere;
4. as :func:`flightsim.envs.p2d_maps.generate_map`: each UAV's route is found by A* over a cost
   that is high on high-ranked cells, kept free ``corridor_cells`` wide, and the highest-ranked
   cells outside the corridors become obstacles, ``round(coverage * H * W)`` of them.

So every start reaches its goal by a 3-cell-wide corridor whatever the coverage and style. Worlds
are 48 x 48 cells of 1 m (the paper maps' size), flown at 0.5 m/s, one step a second, 300 s.

Seeds. Generator seeds below :data:`HELDOUT_SEED_LIMIT` are reserved for test maps:
:data:`HELDOUT_SEEDS` are the held-out maps shipped in ``scenarios/p2d/heldout`` (written by
``python -m flightsim.envs.p2d_worlds``); training (:class:`WorldStream`) draws seeds at or above
the limit only and refuses any world equal to a test map (the paper's ten maps included:
:func:`test_map_name` knows them by the digest of their occupancy).

Cost (measured on the project's shared 2-core machine under a load of ~4, 150 worlds of the default
preset): 31-33 ms per world on average, 22 ms with 6 UAVs and 48 ms with 20 (the layout ~70 %, the
environment's distance table and fields the rest; both compiled, :mod:`flightsim.envs.grid_kernels`;
the pure-Python A*/Dijkstra version took ~300 ms), against 2.3-5.5 ms for one batched step of 4
copies with 20 UAV slots, i.e. 0.6-1.4 ms per copy-step: a 150-step episode flies for ~90-200 ms,
so drawing its world adds ~15-25 % to the environment's time and less to training's (the
networks' updates come on top). No pool is kept: every episode's world is new.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightsim.envs.grid_kernels import descend_path, distance_field_fast
from flightsim.envs.p2d_maps import GridFrame, MapLayout, _dilate, _smooth_rank, write_scenario
from flightsim.presets import build, read_toml

PRESET_PATH = Path(__file__).resolve().parent / "presets" / "p2d_worlds.toml"
"""The default world preset."""

STYLES: tuple[str, ...] = ("blobs", "rectangles", "walls", "corridors", "mixed")
"""Obstacle styles, in the order of the preset's weight_* fields."""

HELDOUT_SEED_LIMIT = 1_000_000
"""Generator seeds below this are reserved for test maps; training worlds use seeds >= it."""

HELDOUT_SEEDS: tuple[int, ...] = tuple(range(1, 11))
"""Seeds of the shipped held-out maps ``scenarios/p2d/heldout/heldNN_n*.toml`` (NN = 1..10)."""

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class WorldParams:
    """The distribution of procedural worlds; the values live in ``presets/p2d_worlds.toml``."""

    size_cells: int
    """Worlds are size_cells x size_cells cells."""
    cell_m: float
    """Edge length of one cell, metres."""
    coverage_min: float
    """Lowest obstacle coverage drawn, fraction of the cells."""
    coverage_max: float
    """Highest obstacle coverage drawn, fraction of the cells."""
    weight_blobs: float
    """Relative frequency of the 'blobs' style (smooth random field, the paper maps' look)."""
    weight_rectangles: float
    """Relative frequency of the 'rectangles' style (axis-aligned blocks)."""
    weight_walls: float
    """Relative frequency of the 'walls' style (long thin walls with gaps)."""
    weight_corridors: float
    """Relative frequency of the 'corridors' style (a maze of 3-cell passages)."""
    weight_mixed: float
    """Relative frequency of the 'mixed' style (two of the others in different regions)."""
    swarm_sizes: tuple[int, ...]
    """Swarm sizes a world is drawn with (uniformly)."""
    scattered_fraction: float
    """Share of worlds whose starts and goals lie anywhere (the others: opposite edge bands)."""
    band_cells: int
    """Width of the start and goal edge bands, cells."""
    min_sep_cells: float
    """Starts (and goals) lie at least this far apart, cells."""
    min_route_cells: float
    """Scattered worlds: each goal lies at least this far from its start, cells."""
    corridor_cells: int
    """Width of the free corridor kept along each UAV's route, cells (odd)."""
    rank_cost: float
    """Route cost factor on high-ranked cells (routes follow the style's free valleys)."""
    reuse_cost: float
    """Cost factor on cells already in a corridor (routes merge into trunks)."""
    max_attempts: int
    """Layouts drawn until the corridors leave room for the coverage (the last one is kept anyway)."""
    airspeed_m_s: float
    """Initial (cruise) speed of the UAVs, m/s."""
    control_hz: float
    """Decisions per second."""
    episode_limit_s: float
    """Episode time limit, seconds."""
    goal_radius_m: float
    """Goal acceptance radius, metres."""

    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> WorldParams:
        """Load a preset file (default :data:`PRESET_PATH`); every field required, unknown keys rejected."""
        p = Path(path) if path is not None else PRESET_PATH
        return cls.from_mapping(read_toml(p), source=str(p))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<world params>") -> WorldParams:
        """Build from a flat mapping of field -> value (:func:`flightsim.presets.build`: every field
        required, names, types and :meth:`check` verified); PresetError (a ValueError) otherwise."""
        return build(cls, data, source, require_all=True)

    def replace(self, **overrides: Any) -> WorldParams:
        """A copy with some fields changed (checked like a preset)."""
        return WorldParams.from_mapping({**dataclasses.asdict(self), **overrides}, source="world overrides")

    @property
    def style_weights(self) -> NDArray[np.float64]:
        """(5,) probabilities of :data:`STYLES`."""
        w = np.array([getattr(self, f"weight_{s}") for s in STYLES], dtype=float)
        return np.asarray(w / w.sum())

    def check(self) -> None:
        """Raise ValueError on values outside their meaningful range."""
        if self.size_cells < 16:
            raise ValueError(f"size_cells must be at least 16, got {self.size_cells}")
        if not 0.0 <= self.coverage_min <= self.coverage_max < 0.9:
            raise ValueError(f"need 0 <= coverage_min <= coverage_max < 0.9, got "
                             f"{self.coverage_min}, {self.coverage_max}")  # fmt: skip
        w = self.style_weights if all(getattr(self, f"weight_{s}") >= 0 for s in STYLES) else None
        if w is None or not np.isfinite(w).all():
            raise ValueError("weight_* must be >= 0 and not all 0")
        if not self.swarm_sizes or min(self.swarm_sizes) < 1:
            raise ValueError(f"swarm_sizes must be positive, got {list(self.swarm_sizes)}")
        if not 0.0 <= self.scattered_fraction <= 1.0:
            raise ValueError(f"scattered_fraction must be in [0, 1], got {self.scattered_fraction}")
        if self.corridor_cells < 1 or self.corridor_cells % 2 == 0:
            raise ValueError(f"corridor_cells must be odd and positive, got {self.corridor_cells}")
        for n in ("cell_m", "airspeed_m_s", "control_hz", "episode_limit_s", "goal_radius_m"):
            if getattr(self, n) <= 0.0:
                raise ValueError(f"{n} must be positive, got {getattr(self, n)}")
        if self.band_cells < 1 or self.max_attempts < 1:
            raise ValueError("band_cells and max_attempts must be at least 1")


@functools.lru_cache(maxsize=4)
def default_world_params() -> WorldParams:
    """The shipped world preset."""
    return WorldParams.from_toml(PRESET_PATH)


# --- style fields: a rank in [0, 1] per cell, highest filled first ------------------------------


def _to_rank(field: F64) -> F64:
    """Ranks in [0, 1] of a field's values (ties broken by position)."""
    order = np.argsort(field, axis=None, kind="stable")
    rank = np.empty(field.size)
    rank[order] = np.arange(field.size) / (field.size - 1)
    return rank.reshape(field.shape)


def _blobs(rng: np.random.Generator, shape: tuple[int, int]) -> F64:
    return _smooth_rank(rng, shape, float(rng.uniform(1.5, 4.0)))


def _rectangles(rng: np.random.Generator, shape: tuple[int, int]) -> F64:
    h, w = shape
    field = 0.5 * _smooth_rank(rng, shape, 3.0)
    for _ in range(int(rng.integers(20, 60))):
        rh, rw = (int(x) for x in rng.integers(2, 11, size=2))
        r0, c0 = int(rng.integers(0, h - rh + 1)), int(rng.integers(0, w - rw + 1))
        block = field[r0 : r0 + rh, c0 : c0 + rw]
        field[r0 : r0 + rh, c0 : c0 + rw] = np.maximum(block, float(rng.uniform(0.5, 1.0)))
    return _to_rank(field + 1e-6 * rng.random(shape))


def _walls(rng: np.random.Generator, shape: tuple[int, int]) -> F64:
    h, w = shape
    field = 0.5 * _smooth_rank(rng, shape, 3.0)
    base = field.copy()
    for _ in range(int(rng.integers(4, 11))):
        vertical = bool(rng.random() < 0.5)
        span = w if vertical else h  # along the wall's perpendicular axis
        length = h if vertical else w
        at = int(rng.integers(1, span - 2))
        thick = int(rng.integers(1, 3))
        lo = int(rng.integers(0, length // 3))
        hi = length - int(rng.integers(0, length // 3))
        mask = np.zeros(shape, dtype=bool)
        if vertical:
            mask[lo:hi, at : at + thick] = True
        else:
            mask[at : at + thick, lo:hi] = True
        for _ in range(int(rng.integers(1, 4))):  # gaps
            g0 = int(rng.integers(lo, max(lo + 1, hi - 3)))
            gw = int(rng.integers(3, 6))
            if vertical:
                mask[g0 : g0 + gw, :] = False
            else:
                mask[:, g0 : g0 + gw] = False
        field = np.where(mask, np.maximum(field, float(rng.uniform(0.6, 1.0))), field)
    field = np.where(field > base, field, base)
    return _to_rank(field + 1e-6 * rng.random(shape))


def _corridors(rng: np.random.Generator, shape: tuple[int, int]) -> F64:
    """A maze: coarse cells of 3 x 3 passage cells and 1-cell walls, carved by a random depth-first walk."""
    h, w = shape
    ch, cw = h // 4, w // 4
    wall = np.zeros(shape, dtype=bool)
    wall[3::4, :] = True
    wall[:, 3::4] = True
    seen = np.zeros((ch, cw), dtype=bool)
    stack = [(int(rng.integers(ch)), int(rng.integers(cw)))]
    seen[stack[0]] = True
    while stack:
        r, c = stack[-1]
        nbrs = [(r + dr, c + dc) for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))
                if 0 <= r + dr < ch and 0 <= c + dc < cw and not seen[r + dr, c + dc]]  # fmt: skip
        if not nbrs:
            stack.pop()
            continue
        nr, nc = nbrs[int(rng.integers(len(nbrs)))]
        # open the wall between coarse cells (r, c) and (nr, nc)
        if nr != r:
            wr = 4 * max(r, nr) - 1
            wall[wr, 4 * c : 4 * c + 3] = False
        else:
            wc = 4 * max(c, nc) - 1
            wall[4 * r : 4 * r + 3, wc] = False
        seen[nr, nc] = True
        stack.append((nr, nc))
    # extra openings make loops (a perfect maze has one way only)
    for r in range(ch):
        for c in range(cw):
            if r + 1 < ch and rng.random() < 0.1:
                wall[4 * r + 3, 4 * c : 4 * c + 3] = False
            if c + 1 < cw and rng.random() < 0.1:
                wall[4 * r : 4 * r + 3, 4 * c + 3] = False
    # whole wall segments go first or last (no speckle), pillars last; passages fill as blobs
    prio = np.ones(shape)
    seg_h = rng.random((ch, cw))
    seg_v = rng.random((ch, cw))
    for r in range(ch):
        for c in range(cw):
            prio[4 * r + 3, 4 * c : 4 * c + 3] = seg_h[r, c]
            prio[4 * r : 4 * r + 3, 4 * c + 3] = seg_v[r, c]
    prio[3::4, 3::4] = 1.0
    fill = _smooth_rank(rng, shape, 2.0)
    return _to_rank(np.where(wall, 0.55 + 0.44 * prio, 0.45 * fill) + 1e-6 * rng.random(shape))


_BASE_STYLES = {"blobs": _blobs, "rectangles": _rectangles, "walls": _walls, "corridors": _corridors}


def style_rank(style: str, rng: np.random.Generator, shape: tuple[int, int]) -> F64:
    """(H, W) rank in [0, 1] of every cell under ``style`` (one of :data:`STYLES`), highest filled first."""
    if style == "mixed":
        a, b = rng.choice(len(_BASE_STYLES), size=2, replace=False)
        names = list(_BASE_STYLES)
        ra = _BASE_STYLES[names[int(a)]](rng, shape)
        rb = _BASE_STYLES[names[int(b)]](rng, shape)
        region = _smooth_rank(rng, shape, 8.0) < 0.5
        return _to_rank(np.where(region, ra, rb))
    if style not in _BASE_STYLES:
        raise ValueError(f"unknown world style {style!r}; expected one of: {', '.join(STYLES)}")
    return _BASE_STYLES[style](rng, shape)


# --- starts and goals ------------------------------------------------------------------------------


def _pick(
    rng: np.random.Generator,
    cand: NDArray[np.int64],
    weight: F64,
    count: int,
    min_sep: float,
    avoid: NDArray[np.int64] | None = None,
    pair_with: NDArray[np.int64] | None = None,
    min_route: float = 0.0,
) -> NDArray[np.int64] | None:
    """count cells of cand (K, 2) drawn by weight, min_sep apart (and from avoid); the k-th at least
    min_route from pair_with[k]. None when they do not fit."""
    # a weighted draw without replacement: sort by log(weight) + Gumbel noise (one vectorised pass)
    keys = np.log(weight) - np.log(-np.log(rng.random(len(cand))))
    order = np.argsort(-keys, kind="stable")
    chosen = np.zeros((count, 2), dtype=np.int64)
    k = 0
    sep2 = min_sep * min_sep
    avoid_i = np.zeros((0, 2), dtype=np.int64) if avoid is None else avoid
    for j in order:
        c = cand[j]
        if k and (((chosen[:k] - c) ** 2).sum(axis=1) < sep2).any():
            continue
        if len(avoid_i) and (((avoid_i - c) ** 2).sum(axis=1) < sep2).any():
            continue
        if pair_with is not None and float(((pair_with[k] - c) ** 2).sum()) < min_route * min_route:
            continue
        chosen[k] = c
        k += 1
        if k == count:
            return chosen
    return None


def _band(side: int, h: int, w: int, band: int) -> NDArray[np.int64]:
    """Cells of the band along side 0 west, 1 east, 2 north, 3 south (one cell in from the border)."""
    if side in (0, 1):
        cols = range(1, 1 + band) if side == 0 else range(w - 1 - band, w - 1)
        return np.array([(r, c) for r in range(1, h - 1) for c in cols], dtype=np.int64)
    rows = range(1, 1 + band) if side == 2 else range(h - 1 - band, h - 1)
    return np.array([(r, c) for r in rows for c in range(1, w - 1)], dtype=np.int64)


def _endpoints(
    rng: np.random.Generator, rank: F64, n: int, scattered: bool, p: WorldParams
) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    h, w = rank.shape
    weight_of = lambda cells: (1.05 - rank[cells[:, 0], cells[:, 1]]) ** 2  # noqa: E731 - low rank stays free
    if scattered:
        inner = np.array([(r, c) for r in range(1, h - 1) for c in range(1, w - 1)], dtype=np.int64)
        starts = _pick(rng, inner, weight_of(inner), n, p.min_sep_cells)
        if starts is None:
            return None
        goals = _pick(rng, inner, weight_of(inner), n, p.min_sep_cells, avoid=starts, pair_with=starts,
                      min_route=p.min_route_cells)  # fmt: skip
    else:
        side = int(rng.integers(4))
        a, b = _band(side, h, w, p.band_cells), _band(side ^ 1, h, w, p.band_cells)
        starts = _pick(rng, a, weight_of(a), n, p.min_sep_cells)
        goals = _pick(rng, b, weight_of(b), n, p.min_sep_cells)
    if starts is None or goals is None:
        return None
    return starts, goals


# --- the world -------------------------------------------------------------------------------------


def generate_world(
    seed: int,
    params: WorldParams | None = None,
    *,
    n_uavs: int | None = None,
    style: str | None = None,
    coverage: float | None = None,
    training: bool = False,
) -> MapLayout:
    """One procedural world from ``seed`` (see the module docstring); every start reaches its goal.

    n_uavs / style / coverage: fix what is otherwise drawn (swarm size from ``swarm_sizes``, style
    by the weights, coverage uniform in the range). training: refuse the seeds reserved for test
    maps (below :data:`HELDOUT_SEED_LIMIT`). The layout's ``generator`` names the call.
    """
    p = params or default_world_params()
    if training and seed < HELDOUT_SEED_LIMIT:
        raise ValueError(f"world seed {seed} is reserved for test maps (< {HELDOUT_SEED_LIMIT}); training draws >= it")
    rng = np.random.default_rng(seed)
    cov = float(rng.uniform(p.coverage_min, p.coverage_max)) if coverage is None else float(coverage)
    if not 0.0 <= cov < 1.0:
        raise ValueError(f"coverage must be in [0, 1), got {cov}")
    sty = STYLES[int(rng.choice(len(STYLES), p=p.style_weights))] if style is None else style
    n = int(rng.choice(np.array(p.swarm_sizes))) if n_uavs is None else int(n_uavs)
    if n < 1:
        raise ValueError(f"n_uavs must be at least 1, got {n}")
    scattered = bool(rng.random() < p.scattered_fraction)
    h = w = p.size_cells
    n_obstacles = round(cov * h * w)
    frame = GridFrame(north_max_m=h * p.cell_m, east_min_m=0.0, cell_m=p.cell_m, n_rows=h, n_cols=w)
    free = np.zeros((h, w), dtype=bool)
    occ = free
    attempt = 0
    starts = goals = np.zeros((0, 2), dtype=np.int64)
    for attempt in range(1, p.max_attempts + 1):  # noqa: B007 - the count is recorded
        rank = style_rank(sty, rng, (h, w))
        ends = _endpoints(rng, rank, n, scattered, p)
        if ends is None:
            if attempt == p.max_attempts:
                raise RuntimeError(f"world seed {seed}: cannot place {n} starts/goals {p.min_sep_cells} cells apart")
            continue
        starts, goals = ends
        corridor = np.zeros((h, w), dtype=bool)
        for s, g in zip(starts, goals, strict=True):
            cost = np.where(corridor, 1.0 + p.reuse_cost * p.rank_cost * rank, 1.0 + p.rank_cost * rank**2)
            field = distance_field_fast(free, (int(g[0]), int(g[1])), diagonal=False, cell_cost=cost, stop=(s[0], s[1]))
            path = descend_path(field, free, (int(s[0]), int(s[1])), diagonal=False, cell_cost=cost)
            corridor[path[:, 0], path[:, 1]] = True
        reserved = _dilate(corridor, p.corridor_cells // 2)
        candidates = np.flatnonzero(~reserved.ravel())
        if len(candidates) < n_obstacles and attempt < p.max_attempts:
            continue  # corridors too wide for this coverage: draw another layout
        order = np.argsort(-rank.ravel()[candidates], kind="stable")
        flat = np.zeros(h * w, dtype=bool)
        flat[candidates[order[:n_obstacles]]] = True
        occ = flat.reshape(h, w)
        break
    starts_m = frame.center_m(starts)
    goals_m = frame.center_m(goals)
    headings, lengths, fields = [], [], []
    for i in range(n):
        f = distance_field_fast(occ, (int(goals[i, 0]), int(goals[i, 1])))
        fields.append(f)
        path = descend_path(f, occ, (int(starts[i, 0]), int(starts[i, 1])))
        assert len(path) >= 1 and np.isfinite(f[tuple(starts[i])]), "the corridors keep every goal reachable"
        step = frame.center_m(path[1]) - starts_m[i] if len(path) > 1 else goals_m[i] - starts_m[i]
        headings.append(round(math.degrees(math.atan2(step[1], step[0])), 1))
        lengths.append(float(f[tuple(starts[i])]) * p.cell_m)
    return MapLayout(
        occupied=occ,
        frame=frame,
        starts_m=starts_m,
        headings_deg=np.array(headings),
        goals_m=goals_m,
        reference_lengths_m=np.array(lengths),
        coverage=float(occ.mean()),
        target_coverage=cov,
        seed=seed,
        attempts=attempt,
        generator=f"flightsim.envs.p2d_worlds.generate_world(seed={seed}, style={sty!r}, coverage={cov:.4f}, "
        f"n_uavs={n})",
        style=sty,
        goal_fields=np.stack(fields),
    )


# --- test maps: the paper's ten and the held-out ones ---------------------------------------------


def occupancy_digest(occupied: NDArray[np.bool_]) -> str:
    """sha256 of a grid's shape and cells: identifies a map whatever its file is called."""
    occ = np.asarray(occupied, dtype=bool)
    return hashlib.sha256(f"{occ.shape[0]}x{occ.shape[1]}:".encode() + np.packbits(occ).tobytes()).hexdigest()


TEST_MAP_DIGESTS: dict[str, str] = {}
"""occupancy digest -> name of every test map (paper maps 1-10, held-out maps 1-10); filled below,
checked against the generators by the tests."""

_PAPER_DIGESTS = (
    "b401a764700605b070d8b9c00e99a85476d7863ccee1d43e1e5131b2025524b7",  # paper map 1
    "9e1b01743c84e18307819be86b15487ecb017aaf0044c9c02e6a4b387ee6b86b",  # paper map 2
    "783c9faacffa7224b747f8a3b288f025b1e109bcc7e152de82d821b947084061",  # paper map 3
    "b053eaa67b6a0cbaf837f7777b143b2d948b1e9887ba67caf76a9f0d4acefdcc",  # paper map 4
    "01c9dcf42c596e375ad1a6a6b25a6877ee0124ed93974db190e4d9796734f296",  # paper map 5
    "a2043dc969f0ed92e09ddadd3c76898d9fd2a72cdd8d3be806401a70a396b7ed",  # paper map 6
    "4f5c2a5f76b21980ec063dd4a6062986893283c9b1201aee63454efc49a0f945",  # paper map 7
    "1aa44c6aa0dd5126abafc7826e9ba4d8bb25737260ca7ca1fd4d530428777d65",  # paper map 8
    "a899aa888694b9170d120257b91b22174d58d581a35154c9ed24b2a2c1322aac",  # paper map 9
    "6cdb84b6464d097d92d16ac5dd15a0e5ceb2e8144303b87cee3ee17dc1557ce5",  # paper map 10
)
_HELDOUT_DIGESTS = (
    "cdc46d08f2bfbd11736b5cae4a4f0fbbf7acfe011f82decf6481ca84e82f8d2e",  # held-out map 1: blobs, 25.0%
    "9629ed4df975b83a23edd8e1cc322a736c3fe7c68bc3b926dc2a5ae669f4b981",  # held-out map 2: rectangles, 30.0%
    "6db86ef687f85dc23ee13e12573a559695500f6f2430b9e7e66e3b7aaf2bba86",  # held-out map 3: walls, 35.0%
    "05c83c1a823f7d85b32337d930de574b0b1fb0dcac27c4c024220c82ade0b1e4",  # held-out map 4: corridors, 40.0%
    "1d995114ce1e7f6f78eb2466de57450998d558e4839f7054104c890baedb179e",  # held-out map 5: mixed, 45.0%
    "5dfc7f24f69501b14f4543a9e5327758b7cce80f151030a31e3b9b893531766b",  # held-out map 6: blobs, 50.0%
    "79e23698b5862ecc9c32fd543074a5744c74d47566fe6931588f4574f9338947",  # held-out map 7: rectangles, 55.0%
    "6bb5273284f2a1e0de3e9096c6c37b70cf12344e5319e69291e8d01e3a2df93b",  # held-out map 8: walls, 60.0%
    "67f3265b6b6f4dcf412c8055e53b3826729cb19d7fee8b6375c4d06365fc697f",  # held-out map 9: corridors, 60.5%
    "c66c2b182f2784471af4d3ee1e01781db986fe74d881971df5c6b1fa4051665c",  # held-out map 10: mixed, 70.0%
)
TEST_MAP_DIGESTS.update({d: f"paper map {k}" for k, d in enumerate(_PAPER_DIGESTS, 1)})
TEST_MAP_DIGESTS.update({d: f"held-out map {k}" for k, d in enumerate(_HELDOUT_DIGESTS, 1)})


def test_map_name(occupied: NDArray[np.bool_]) -> str | None:
    """The name of the test map with this occupancy ('paper map 3', 'held-out map 7'), or None."""
    return TEST_MAP_DIGESTS.get(occupancy_digest(occupied))


# --- training streams ------------------------------------------------------------------------------


class WorldStream:
    """The worlds one batched copy flies in training: world k's seed is drawn from ``default_rng([seed, copy, 1])``.

    Seeds are drawn in [HELDOUT_SEED_LIMIT, 2**62), so no held-out seed is ever used; a world equal
    to a test map (never seen, but checked) raises.
    """

    def __init__(self, params: WorldParams, seed: int, copy: int) -> None:
        self.params = params
        self.reseed(seed, copy)

    def reseed(self, seed: int, copy: int) -> None:
        self._rng = np.random.default_rng([int(seed), int(copy), 1])

    def next_seed(self) -> int:
        """The next world's generator seed."""
        return int(self._rng.integers(HELDOUT_SEED_LIMIT, 2**62))

    def next_world(self) -> MapLayout:
        """Draw the next world."""
        layout = generate_world(self.next_seed(), self.params, training=True)
        name = test_map_name(layout.occupied)
        if name is not None:
            raise RuntimeError(f"training world seed {layout.seed} reproduced {name}, a test map")
        return layout


# --- held-out maps as scenario files -------------------------------------------------------------


HELDOUT_SWARM_SIZES: tuple[int, ...] = (6, 20)
"""Swarm sizes written for each held-out map (the first N of its 20 UAVs)."""


def heldout_layout(k: int) -> MapLayout:
    """Held-out map k (1..10): seed HELDOUT_SEEDS[k-1], style STYLES[(k-1) % 5], coverage 25 %..70 % in steps of 5."""
    if not 1 <= k <= len(HELDOUT_SEEDS):
        raise ValueError(f"held-out map number must be in 1..{len(HELDOUT_SEEDS)}, got {k}")
    return generate_world(
        HELDOUT_SEEDS[k - 1], n_uavs=max(HELDOUT_SWARM_SIZES), style=STYLES[(k - 1) % len(STYLES)],
        coverage=0.25 + 0.05 * (k - 1),
    )  # fmt: skip


def write_heldout_maps(out_dir: str | Path) -> list[Path]:
    """Write ``heldNN_nK.toml`` for the held-out maps and K in :data:`HELDOUT_SWARM_SIZES`; returns the paths."""
    out: list[Path] = []
    for k in range(1, len(HELDOUT_SEEDS) + 1):
        layout = heldout_layout(k)
        for count in HELDOUT_SWARM_SIZES:
            name = f"held{k:02d}_n{count}"
            desc = (
                f"P2D held-out test map {k} ({layout.style}, {layout.coverage:.0%} obstacle coverage), {count} UAVs; "
                f"generator seed {layout.seed} is reserved: training never draws it"
            )
            out.append(write_scenario(Path(out_dir) / f"{name}.toml", layout, name, count, description=desc))
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m flightsim.envs.p2d_worlds [OUT_DIR]``: write the held-out maps (default scenarios/p2d/heldout)."""
    ap = argparse.ArgumentParser(description="Write the P2D held-out test maps from their reserved seeds.")
    ap.add_argument("out_dir", nargs="?", default="scenarios/p2d/heldout")
    args = ap.parse_args(argv)
    for path in write_heldout_maps(args.out_dir):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
