"""The comparison study's preset schema: ``compare_<name>.toml`` read and checked into a :class:`StudyPreset`.

A *preset* (``experiments/presets/compare_<name>.toml``, or any file of that form) says which
algorithms, P2D maps and swarm sizes, Course3D settings, seeds, training steps and evaluation
episodes the study has (every key documented in the shipped ``compare_quick.toml``). Errors are
one line naming the file and the key (:class:`StudyError`).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ALGOS = ("ddpg", "sac", "ppo", "trpo", "maddpg")
BASELINES = ("scripted",)
"""Pseudo-algorithms that need no training: flown by :func:`experiments.evaluation.evaluate` by name
('scripted': P2D's A* pilot with reactive avoidance, Course3D's checkpoint guidance with ray avoidance)."""
TRAIN_WORLDS = ("scenario", "procedural")
"""Where P2D policies train: on ``train_map`` (the paper's protocol), or on a new procedural world every
episode (``swarm train --worlds procedural``; the paper's ten maps are never drawn)."""
PRESETS_DIR = Path(__file__).resolve().parents[1] / "presets"
"""The shipped presets: compare_<name>.toml."""
SOURCE_ROOT = Path(__file__).resolve().parents[2]
"""The source tree holding experiments/ (relative scenario paths in presets resolve against it)."""
SHIPPED_POLICIES = SOURCE_ROOT / "policies" / "shipped"
"""Where ``--reuse`` looks for policies by default: <env>/<algo>.onnx (or <env>/<algo>_n<N>.onnx)."""


class StudyError(ValueError):
    """A preset or study setup problem; the message is one line naming the file and key."""


# --- presets --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class P2DPart:
    """The P2D part of a study."""

    maps: tuple[int, ...]
    """Maps flown at every size in map_sizes (Tables A5-A7, Fig 7)."""
    swarm_sizes: tuple[int, ...]
    """Swarm sizes flown on table_map (Tables 4, A3, A4: 6, 10, 20)."""
    map_sizes: tuple[int, ...]
    """Swarm sizes flown on every map of ``maps``."""
    table_map: int
    """The map of Tables 4, A3, A4 and Fig 6."""
    train_map: int
    """The map policies are trained on (the observation is local, so they fly every map)."""
    train_size: int | None
    """Train one policy per algo and seed with this many UAVs and fly it at every size; None: one per size."""
    episodes: int
    """Evaluation episodes per cell."""
    max_steps: int | None
    """Episode limit in steps (None: the scenario's)."""
    train_steps: dict[str, int]
    """Training env steps per algorithm."""
    overrides: dict[str, dict[str, Any]]
    """Config overrides per algorithm (as ``swarm train --set``)."""
    scenario_dir: Path
    """Folder of map<MM>_n<N>.toml scenario files."""
    train_worlds: str = "scenario"
    """'scenario': train on train_map; 'procedural': a new world every episode (swarm sizes drawn), one
    policy per algorithm flown at every size, MADDPG one per flown size (its critic needs a fixed N)."""

    def scenario(self, map_no: int, n: int) -> Path:
        return self.scenario_dir / f"map{map_no:02d}_n{n}.toml"

    def cells(self) -> list[tuple[int, int]]:
        """(map, size) pairs flown, sorted."""
        pairs = {(self.table_map, n) for n in self.swarm_sizes} | {(m, n) for m in self.maps for n in self.map_sizes}
        return sorted(pairs)


@dataclass(frozen=True)
class Course3DPart:
    """The Course3D part of a study."""

    scenario: Path
    count: int | None
    """Fly the first N UAVs of the fleet (None: all)."""
    episodes: int
    episode_limit_s: float | None
    """Evaluation episode limit, simulated seconds (None: the scenario's)."""
    train_episode_limit_s: float | None
    """Training episode limit, simulated seconds (None: the scenario's)."""
    train_steps: dict[str, int]
    overrides: dict[str, dict[str, Any]]


@dataclass(frozen=True)
class StudyPreset:
    """A whole study."""

    name: str
    source: str
    """The file it was read from."""
    algos: tuple[str, ...]
    seeds: int
    """Independent seeds (the paper used 6)."""
    train_evals: int
    """Evaluations logged per training run (the training curves' points)."""
    train_eval_episodes: int
    p2d: P2DPart | None
    course3d: Course3DPart | None
    description: str = ""
    baselines: tuple[str, ...] = BASELINES
    """Pseudo-algorithms flown in every evaluation cell beside the trained ones (see :data:`BASELINES`)."""

    def with_seeds(self, seeds: int) -> StudyPreset:
        return dataclasses.replace(self, seeds=seeds)

    def as_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))


_TOP = {"name", "description", "algos", "baselines", "seeds", "train_evals", "train_eval_episodes", "p2d", "course3d"}
_P2D = {
    "maps",
    "swarm_sizes",
    "map_sizes",
    "table_map",
    "train_map",
    "train_size",
    "episodes",
    "max_steps",
    "train_steps",
    "overrides",
    "scenario_dir",
    "train_worlds",
}
_C3D = {"scenario", "count", "episodes", "episode_limit_s", "train_episode_limit_s", "train_steps", "overrides"}


def preset_path(name_or_path: str) -> Path:
    """'quick' / 'paper' (shipped presets) or a path to a preset file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    return PRESETS_DIR / f"compare_{name_or_path}.toml"


def shipped_presets() -> list[str]:
    return sorted(p.stem.removeprefix("compare_") for p in PRESETS_DIR.glob("compare_*.toml"))


class _Reader:
    """Typed access to one TOML table with ``FILE: key.path: problem`` errors."""

    def __init__(self, data: dict[str, Any], file: str, prefix: str, allowed: set[str]) -> None:
        self.data, self.file, self.prefix = data, file, prefix
        for k in data:
            if k not in allowed:
                raise self.error(k, f"unknown key; expected one of: {', '.join(sorted(allowed))}")

    def error(self, key: str, what: str) -> StudyError:
        return StudyError(f"{self.file}: {self.prefix}{key}: {what}")

    def get_int(self, key: str, default: int | None = None, low: int = 1, optional: bool = False) -> Any:
        if key not in self.data:
            if default is None and not optional:
                raise self.error(key, "missing")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise self.error(key, f"expected an integer >= {low}, got {v!r}")
        return v

    def get_float(self, key: str) -> float | None:
        if key not in self.data:
            return None
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or v <= 0:
            raise self.error(key, f"expected a positive number, got {v!r}")
        return float(v)

    def get_ints(self, key: str, default: tuple[int, ...] | None = None, low: int = 1) -> tuple[int, ...]:
        if key not in self.data:
            if default is None:
                raise self.error(key, "missing")
            return default
        v = self.data[key]
        if not isinstance(v, list) or not v or any(isinstance(x, bool) or not isinstance(x, int) or x < low for x in v):
            raise self.error(key, f"expected a non-empty list of integers >= {low}, got {v!r}")
        return tuple(v)

    def get_str(self, key: str, default: str | None = None) -> str:
        v = self.data.get(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {v!r}")
        return v

    def get_table(self, key: str) -> dict[str, Any]:
        v = self.data.get(key, {})
        if not isinstance(v, dict):
            raise self.error(key, f"expected a table, got {v!r}")
        return v


def _steps(r: _Reader, algos: tuple[str, ...]) -> dict[str, int]:
    t = r.get_table("train_steps")
    out = {}
    for a in algos:
        v = t.get(a, t.get("default"))
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise r.error(f"train_steps.{a}", f"expected a positive integer (or train_steps.default), got {v!r}")
        out[a] = v
    for k in t:
        if k not in ALGOS and k != "default":
            raise r.error(f"train_steps.{k}", f"unknown algorithm; expected one of: {', '.join(ALGOS)}, default")
    return out


def _overrides(r: _Reader) -> dict[str, dict[str, Any]]:
    t = r.get_table("overrides")
    for k, v in t.items():
        if k not in ALGOS and k != "default":
            raise r.error(f"overrides.{k}", f"unknown algorithm; expected one of: {', '.join(ALGOS)}, default")
        if not isinstance(v, dict):
            raise r.error(f"overrides.{k}", f"expected a table of config fields, got {v!r}")
    return {k: dict(v) for k, v in t.items()}


def _resolve(path: str, base: Path) -> Path:
    p = Path(path)
    if p.is_absolute():
        return p
    # relative to the preset's folder first, then to the source tree (shipped presets name scenarios/...)
    return (base / p) if (base / p).exists() else SOURCE_ROOT / p


def load_preset(name_or_path: str) -> StudyPreset:
    """Read and check a preset (see the shipped ``compare_quick.toml`` for every key, documented)."""
    path = preset_path(name_or_path)
    if not path.is_file():
        names = ", ".join(shipped_presets())
        raise StudyError(f"--preset {name_or_path}: no such preset file ({path}); shipped presets: {names}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    f = str(path)
    top = _Reader(data, f, "", _TOP)
    algos_raw = data.get("algos", list(ALGOS))
    if not isinstance(algos_raw, list) or not algos_raw or any(a not in ALGOS for a in algos_raw):
        raise top.error("algos", f"expected a non-empty list of: {', '.join(ALGOS)}; got {algos_raw!r}")
    algos = tuple(dict.fromkeys(algos_raw))
    base_raw = data.get("baselines", list(BASELINES))
    if not isinstance(base_raw, list) or any(not isinstance(b, str) or b not in BASELINES for b in base_raw):
        raise top.error("baselines", f"expected a list of: {', '.join(BASELINES)} (or []); got {base_raw!r}")
    baselines = tuple(dict.fromkeys(base_raw))
    p2d = None
    if "p2d" in data:
        r = _Reader(top.get_table("p2d"), f, "p2d.", _P2D)
        maps = r.get_ints("maps")
        if any(m > 10 for m in maps):
            raise r.error("maps", f"the paper's maps are 1..10, got {list(maps)}")
        swarm_sizes = r.get_ints("swarm_sizes", (6, 10, 20))
        table_map = r.get_int("table_map", maps[0])
        train_size = r.get_int("train_size", optional=True)
        train_worlds = r.get_str("train_worlds", "scenario")
        if train_worlds not in TRAIN_WORLDS:
            raise r.error("train_worlds", f"expected one of: {', '.join(TRAIN_WORLDS)}; got {train_worlds!r}")
        p2d = P2DPart(
            maps=maps,
            swarm_sizes=swarm_sizes,
            map_sizes=r.get_ints("map_sizes", (swarm_sizes[0],)),
            table_map=table_map,
            train_map=r.get_int("train_map", table_map),
            train_size=train_size,
            episodes=r.get_int("episodes", 1),
            max_steps=r.get_int("max_steps", optional=True),
            train_steps=_steps(r, algos),
            overrides=_overrides(r),
            scenario_dir=_resolve(r.get_str("scenario_dir", "scenarios/p2d"), path.parent),
            train_worlds=train_worlds,
        )
        needed = {p2d.scenario(m, n) for m, n in p2d.cells()}
        sizes = {p2d.train_size} if p2d.train_size else {n for _, n in p2d.cells()}
        if train_worlds == "scenario":
            needed |= {p2d.scenario(p2d.train_map, n) for n in sizes}
        missing = sorted(str(p) for p in needed if not p.is_file())
        if missing:
            raise r.error("maps", f"{len(missing)} scenario file(s) missing, e.g. {missing[0]}")
    c3d = None
    if "course3d" in data:
        r = _Reader(top.get_table("course3d"), f, "course3d.", _C3D)
        scn = _resolve(r.get_str("scenario", "scenarios/course3d.toml"), path.parent)
        if not scn.is_file():
            raise r.error("scenario", f"scenario file not found: {scn}")
        c3d = Course3DPart(
            scenario=scn,
            count=r.get_int("count", optional=True),
            episodes=r.get_int("episodes", 1),
            episode_limit_s=r.get_float("episode_limit_s"),
            train_episode_limit_s=r.get_float("train_episode_limit_s"),
            train_steps=_steps(r, algos),
            overrides=_overrides(r),
        )
    if p2d is None and c3d is None:
        raise top.error("p2d", "a study needs a [p2d] or a [course3d] table (or both)")
    return StudyPreset(
        name=top.get_str("name", path.stem.removeprefix("compare_")),
        source=f,
        algos=algos,
        seeds=top.get_int("seeds", 1),
        train_evals=top.get_int("train_evals", 10),
        train_eval_episodes=top.get_int("train_eval_episodes", 2),
        p2d=p2d,
        course3d=c3d,
        description=top.get_str("description", ""),
        baselines=baselines,
    )
