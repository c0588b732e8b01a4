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
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from flightsim.presets import PresetError, build

ALGOS = ("ddpg", "sac", "ppo", "trpo", "maddpg")
BASELINES = ("scripted",)
"""Pseudo-algorithms that need no training: flown by :func:`experiments.evaluation.evaluate` by name
('scripted': P2D's A* pilot with reactive avoidance, Course3D's checkpoint guidance with ray avoidance)."""
TrainWorlds = Literal["scenario", "procedural"]
TRAIN_WORLDS: tuple[str, ...] = typing.get_args(TrainWorlds)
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


# --- the preset file's tables as written (the one loader, flightsim.presets.build, checks them) ----


@dataclass(frozen=True)
class _P2DTable:
    """``[p2d]`` as written; every key documented in compare_quick.toml (None: derived from others)."""

    maps: tuple[int, ...]
    swarm_sizes: tuple[int, ...] = (6, 10, 20)
    map_sizes: tuple[int, ...] | None = None
    table_map: int | None = None
    train_map: int | None = None
    train_size: int | None = None
    episodes: int = 1
    max_steps: int | None = None
    train_steps: dict[str, Any] = dataclasses.field(default_factory=dict)
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    scenario_dir: str = "scenarios/p2d"
    train_worlds: TrainWorlds = "scenario"

    def check(self) -> None:
        for key in ("maps", "swarm_sizes", "map_sizes"):
            v = getattr(self, key)
            if v is not None and (not v or min(v) < 1):
                raise ValueError(f"p2d.{key}: expected a non-empty list of integers >= 1, got {list(v)}")
        if max(self.maps) > 10:
            raise ValueError(f"p2d.maps: the paper's maps are 1..10, got {list(self.maps)}")
        for key in ("table_map", "train_map", "train_size", "episodes", "max_steps"):
            v = getattr(self, key)
            if v is not None and v < 1:
                raise ValueError(f"p2d.{key}: expected an integer >= 1, got {v!r}")


@dataclass(frozen=True)
class _Course3DTable:
    """``[course3d]`` as written."""

    scenario: str = "scenarios/course3d.toml"
    count: int | None = None
    episodes: int = 1
    episode_limit_s: float | None = None
    train_episode_limit_s: float | None = None
    train_steps: dict[str, Any] = dataclasses.field(default_factory=dict)
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict)

    def check(self) -> None:
        for key in ("count", "episodes"):
            v = getattr(self, key)
            if v is not None and v < 1:
                raise ValueError(f"course3d.{key}: expected an integer >= 1, got {v!r}")
        for key in ("episode_limit_s", "train_episode_limit_s"):
            v = getattr(self, key)
            if v is not None and v <= 0:
                raise ValueError(f"course3d.{key}: expected a positive number, got {v!r}")


@dataclass(frozen=True)
class _TopTable:
    """The preset's top level as written."""

    name: str | None = None
    description: str = ""
    algos: tuple[str, ...] = ALGOS
    baselines: tuple[str, ...] = BASELINES
    seeds: int = 1
    train_evals: int = 10
    train_eval_episodes: int = 2
    p2d: dict[str, Any] | None = None
    course3d: dict[str, Any] | None = None

    def check(self) -> None:
        if not self.algos or any(a not in ALGOS for a in self.algos):
            raise ValueError(f"algos: expected a non-empty list of: {', '.join(ALGOS)}; got {list(self.algos)!r}")
        if any(b not in BASELINES for b in self.baselines):
            got = list(self.baselines)
            raise ValueError(f"baselines: expected a list of: {', '.join(BASELINES)} (or []); got {got!r}")
        for key in ("seeds", "train_evals", "train_eval_episodes"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key}: expected an integer >= 1, got {getattr(self, key)!r}")


def _table(cls: type[Any], data: Any, file: str, prefix: str) -> Any:
    try:
        return build(cls, data, file, prefix=prefix)
    except PresetError as exc:
        raise StudyError(str(exc)) from None


def preset_path(name_or_path: str) -> Path:
    """'quick' / 'paper' (shipped presets) or a path to a preset file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    return PRESETS_DIR / f"compare_{name_or_path}.toml"


def shipped_presets() -> list[str]:
    return sorted(p.stem.removeprefix("compare_") for p in PRESETS_DIR.glob("compare_*.toml"))


def _steps(t: dict[str, Any], algos: tuple[str, ...], where: str) -> dict[str, int]:
    out = {}
    for a in algos:
        v = t.get(a, t.get("default"))
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise StudyError(f"{where}train_steps.{a}: expected a positive integer (or train_steps.default), got {v!r}")
        out[a] = v
    for k in t:
        if k not in ALGOS and k != "default":
            raise StudyError(f"{where}train_steps.{k}: unknown algorithm; expected one of: {', '.join(ALGOS)}, default")
    return out


def _overrides(t: dict[str, Any], where: str) -> dict[str, dict[str, Any]]:
    for k, v in t.items():
        if k not in ALGOS and k != "default":
            raise StudyError(f"{where}overrides.{k}: unknown algorithm; expected one of: {', '.join(ALGOS)}, default")
        if not isinstance(v, dict):
            raise StudyError(f"{where}overrides.{k}: expected a table of config fields, got {v!r}")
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
    top = _table(_TopTable, data, f, "")
    algos = tuple(dict.fromkeys(top.algos))
    baselines = tuple(dict.fromkeys(top.baselines))
    p2d = None
    if top.p2d is not None:
        t = _table(_P2DTable, top.p2d, f, "p2d.")
        table_map = t.table_map if t.table_map is not None else t.maps[0]
        p2d = P2DPart(
            maps=t.maps,
            swarm_sizes=t.swarm_sizes,
            map_sizes=t.map_sizes if t.map_sizes is not None else (t.swarm_sizes[0],),
            table_map=table_map,
            train_map=t.train_map if t.train_map is not None else table_map,
            train_size=t.train_size,
            episodes=t.episodes,
            max_steps=t.max_steps,
            train_steps=_steps(t.train_steps, algos, f"{f}: p2d."),
            overrides=_overrides(t.overrides, f"{f}: p2d."),
            scenario_dir=_resolve(t.scenario_dir, path.parent),
            train_worlds=t.train_worlds,
        )
        needed = {p2d.scenario(m, n) for m, n in p2d.cells()}
        sizes = {p2d.train_size} if p2d.train_size else {n for _, n in p2d.cells()}
        if p2d.train_worlds == "scenario":
            needed |= {p2d.scenario(p2d.train_map, n) for n in sizes}
        missing = sorted(str(p) for p in needed if not p.is_file())
        if missing:
            raise StudyError(f"{f}: p2d.maps: {len(missing)} scenario file(s) missing, e.g. {missing[0]}")
    c3d = None
    if top.course3d is not None:
        t3 = _table(_Course3DTable, top.course3d, f, "course3d.")
        scn = _resolve(t3.scenario, path.parent)
        if not scn.is_file():
            raise StudyError(f"{f}: course3d.scenario: scenario file not found: {scn}")
        c3d = Course3DPart(
            scenario=scn,
            count=t3.count,
            episodes=t3.episodes,
            episode_limit_s=t3.episode_limit_s,
            train_episode_limit_s=t3.train_episode_limit_s,
            train_steps=_steps(t3.train_steps, algos, f"{f}: course3d."),
            overrides=_overrides(t3.overrides, f"{f}: course3d."),
        )
    if p2d is None and c3d is None:
        raise StudyError(f"{f}: p2d: a study needs a [p2d] or a [course3d] table (or both)")
    return StudyPreset(
        name=top.name if top.name is not None else path.stem.removeprefix("compare_"),
        source=f,
        algos=algos,
        seeds=top.seeds,
        train_evals=top.train_evals,
        train_eval_episodes=top.train_eval_episodes,
        p2d=p2d,
        course3d=c3d,
        description=top.description,
        baselines=baselines,
    )
