"""The comparison study: presets, its units of work, and running them resumably on a process pool or Ray.

A *preset* (``ground_station/presets/compare_<name>.toml``, or any file of that form) says which
algorithms, P2D maps and swarm sizes, Course3D settings, seeds, training steps and evaluation
episodes the study has. It expands into *units*, each writing its own folder under the study's
output folder:

* ``train/<env>/<algo>/<map>n<N>/seed<s>/``: one training run (``policies.train.train``) and its
  exported policy (policy.onnx + sidecar) and training log (metrics.csv);
* ``cells/<env>/<map>/n<N>/<algo>/seed<s>/``: one *cell* = env x map x swarm size x algo x seed,
  the trained policy flown for the preset's episodes: result.json (the metrics) and
  trajectories.npz.

A unit is done when its ``result.json`` exists and records the same unit (same steps, episodes,
...); result.json is written last and atomically, so an interrupted study resumes by rerunning,
which skips every finished unit. Units run in worker processes (``concurrent.futures``) or Ray
tasks and return their files as bytes, which the driver writes: workers need no shared disk.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

ALGOS = ("ddpg", "sac", "ppo", "trpo", "maddpg")
PRESETS_DIR = Path(__file__).resolve().parent / "presets"
"""The shipped presets: compare_<name>.toml."""
SOURCE_ROOT = Path(__file__).resolve().parents[1]
"""The source tree holding ground_station/ (relative scenario paths in presets resolve against it)."""
SHIPPED_POLICIES = SOURCE_ROOT / "policies" / "shipped"
"""Where ``--reuse`` looks for policies by default: <env>/<algo>.onnx (or <env>/<algo>_n<N>.onnx)."""
RESULT = "result.json"
EVAL_SEED_BASE = 10_000
"""Evaluation episodes of seed index s start at EVAL_SEED_BASE + 1000 s (away from the training seeds)."""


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

    def with_seeds(self, seeds: int) -> StudyPreset:
        return dataclasses.replace(self, seeds=seeds)

    def as_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))


_TOP = {"name", "description", "algos", "seeds", "train_evals", "train_eval_episodes", "p2d", "course3d"}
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
    p2d = None
    if "p2d" in data:
        r = _Reader(top.get_table("p2d"), f, "p2d.", _P2D)
        maps = r.get_ints("maps")
        if any(m > 10 for m in maps):
            raise r.error("maps", f"the paper's maps are 1..10, got {list(maps)}")
        swarm_sizes = r.get_ints("swarm_sizes", (6, 10, 20))
        table_map = r.get_int("table_map", maps[0])
        train_size = r.get_int("train_size", optional=True)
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
        )
        needed = {p2d.scenario(m, n) for m, n in p2d.cells()}
        sizes = {p2d.train_size} if p2d.train_size else {n for _, n in p2d.cells()}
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
    )


# --- units ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Unit:
    """One unit of work: a training run or an evaluation cell. JSON-able (``dataclasses.asdict``)."""

    kind: Literal["train", "eval"]
    env: str
    algo: str
    seed: int
    """Seed index 0..K-1 (the training seed; evaluation seeds derive from it)."""
    size: int
    """UAVs flown."""
    map: int
    """P2D map number; 0 for Course3D."""
    scenario: str
    steps: int = 0
    """Training env steps (train units)."""
    episodes: int = 0
    """Evaluation episodes (eval units)."""
    options: dict[str, Any] = field(default_factory=dict)
    """Env options (count, max_steps, episode_limit_s), config overrides, training eval settings; for
    eval units ``policy``, the fingerprint of the training unit (or shipped file) behind the policy."""
    depends: str = ""
    """Key of the train unit whose policy an eval unit flies ('' when it flies policy_file)."""
    policy_file: str = ""
    """A shipped policy (``--reuse``) an eval unit flies."""

    def scenario_path(self) -> Path:
        """The scenario file (stored relative to the source tree when inside it, so a moved checkout
        or a Ray worker elsewhere still finds it)."""
        p = Path(self.scenario)
        return p if p.is_absolute() else SOURCE_ROOT / p

    @property
    def key(self) -> str:
        """The unit's folder, relative to the study's output folder."""
        where = f"map{self.map:02d}" if self.env == "p2d" else "course"
        if self.kind == "train":
            return f"train/{self.env}/{self.algo}/{where}_n{self.size}/seed{self.seed}"
        return f"cells/{self.env}/{where}/n{self.size}/{self.algo}/seed{self.seed}"

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Unit:
        return cls(**d)


def _rel(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(SOURCE_ROOT))
    except ValueError:
        return str(path.resolve())


def _merge(overrides: dict[str, dict[str, Any]], algo: str) -> dict[str, Any]:
    return {**overrides.get("default", {}), **overrides.get(algo, {})}


def _fingerprint(d: dict[str, Any]) -> str:
    """A short hash of a JSON-able dict: an eval cell records the training unit behind its policy, so
    retraining with other settings invalidates the cells that flew the old policy."""
    import hashlib

    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _file_fingerprint(path: Path | None) -> str:
    import hashlib

    return "" if path is None else hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def find_shipped(folder: Path, env: str, algo: str, size: int) -> Path | None:
    """``<folder>/<env>/<algo>_n<size>.onnx`` if present, else ``<folder>/<env>/<algo>.onnx``, else None."""
    for p in (folder / env / f"{algo}_n{size}.onnx", folder / env / f"{algo}.onnx"):
        if p.is_file():
            return p
    return None


def plan(preset: StudyPreset, reuse: Path | None = None) -> list[Unit]:
    """Every unit of the study, training units first (an eval unit follows the training it needs).

    reuse: fly the shipped policies in this folder instead of training (no train units);
    StudyError in one line when none (or not all) of the needed policies are there.
    """
    units: list[Unit] = []
    evals: list[Unit] = []
    missing: list[str] = []
    train_opts = {"train_evals": preset.train_evals, "train_eval_episodes": preset.train_eval_episodes}
    c3d_size = 0
    if preset.course3d is not None:
        from flightsim.scenario import load_scenario

        c3d_size = preset.course3d.count or load_scenario(preset.course3d.scenario).fleet.count
    for s in range(preset.seeds):
        for algo in preset.algos:
            if preset.p2d is not None:
                p = preset.p2d
                env_opts = {} if p.max_steps is None else {"max_steps": p.max_steps}
                trained: dict[int, Unit] = {}
                for m, n in p.cells():
                    tn = p.train_size or n
                    dep, pol, made_by = "", "", ""
                    if reuse is not None:
                        f = find_shipped(reuse, "p2d", algo, n)
                        if f is None:
                            missing.append(f"p2d/{algo}")
                        pol, made_by = str(f or ""), _file_fingerprint(f)
                    elif tn not in trained:
                        t = Unit(
                            "train",
                            "p2d",
                            algo,
                            s,
                            tn,
                            p.train_map,
                            _rel(p.scenario(p.train_map, tn)),
                            steps=p.train_steps[algo],
                            options={"env": env_opts, "overrides": _merge(p.overrides, algo), **train_opts},
                        )
                        units.append(t)
                        trained[tn] = t
                    if tn in trained:
                        dep, made_by = trained[tn].key, _fingerprint(trained[tn].as_dict())
                    evals.append(
                        Unit(
                            "eval",
                            "p2d",
                            algo,
                            s,
                            n,
                            m,
                            _rel(p.scenario(m, n)),
                            episodes=p.episodes,
                            options={"env": env_opts, "policy": made_by},
                            depends=dep,
                            policy_file=pol,
                        )
                    )
            if preset.course3d is not None:
                c = preset.course3d
                n = c3d_size
                dep, pol, made_by = "", "", ""
                if reuse is not None:
                    f = find_shipped(reuse, "course3d", algo, n)
                    if f is None:
                        missing.append(f"course3d/{algo}")
                    pol, made_by = str(f or ""), _file_fingerprint(f)
                else:
                    t_env: dict[str, Any] = {"count": n}
                    if c.train_episode_limit_s is not None:
                        t_env["episode_limit_s"] = c.train_episode_limit_s
                    t = Unit(
                        "train",
                        "course3d",
                        algo,
                        s,
                        n,
                        0,
                        _rel(c.scenario),
                        steps=c.train_steps[algo],
                        options={"env": t_env, "overrides": _merge(c.overrides, algo), **train_opts},
                    )
                    units.append(t)
                    dep, made_by = t.key, _fingerprint(t.as_dict())
                e_env: dict[str, Any] = {"count": n}
                if c.episode_limit_s is not None:
                    e_env["episode_limit_s"] = c.episode_limit_s
                evals.append(
                    Unit(
                        "eval",
                        "course3d",
                        algo,
                        s,
                        n,
                        0,
                        _rel(c.scenario),
                        episodes=c.episodes,
                        options={"env": e_env, "policy": made_by},
                        depends=dep,
                        policy_file=pol,
                    )
                )
    if reuse is not None and missing:
        need = sorted(set(missing))
        if len(need) == len({(u.env, u.algo) for u in evals}):
            raise StudyError(
                f"--reuse: no shipped policies in {reuse} (expected <env>/<algo>.onnx with its .onnx.json, "
                f"e.g. {reuse / 'p2d' / 'ddpg.onnx'})"
            )
        raise StudyError(f"--reuse: {len(need)} shipped policies missing in {reuse}: {', '.join(need)}")
    return units + evals


def is_done(out: Path, unit: Unit) -> bool:
    """True when the unit's result.json exists and records this same unit (a changed preset reruns it)."""
    p = out / unit.key / RESULT
    if not p.is_file():
        return False
    try:
        rec = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return bool(rec.get("unit") == json.loads(json.dumps(unit.as_dict())))


# --- running one unit (in a worker) ----------------------------------------------------------------


def run_unit(unit_dict: dict[str, Any], inputs: dict[str, bytes]) -> dict[str, bytes]:
    """Do one unit in a scratch folder; returns its output files {name: bytes}, result.json among them.

    Train: train + export; files policy.onnx, policy.onnx.json, metrics.csv (the training log),
    run.json, result.json. Eval: inputs hold policy.onnx and policy.onnx.json; files
    trajectories.npz and result.json (the metrics of every episode, see
    :func:`ground_station.evaluation.metrics_document`).
    """
    unit = Unit.from_dict(unit_dict)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="swarm-cell-") as tmp:
        work = Path(tmp)
        if unit.kind == "train":
            files, result = _run_train(unit, work)
        else:
            files, result = _run_eval(unit, work, inputs)
    result.update({"unit": unit.as_dict(), "key": unit.key, "wall_s": time.perf_counter() - t0})
    files[RESULT] = json.dumps(result, indent=1, default=float).encode()
    return files


def _run_train(unit: Unit, work: Path) -> tuple[dict[str, bytes], dict[str, Any]]:
    from policies.export import export_run
    from policies.train import TrainSpec, train

    run_dir = work / "run"
    o = unit.options
    evals = max(int(o.get("train_evals", 10)), 1)
    summary = train(
        TrainSpec(
            env=unit.env,
            algo=unit.algo,
            steps=unit.steps,
            out=run_dir,
            seed=unit.seed,
            scenario=str(unit.scenario_path()),
            overrides=dict(o.get("overrides", {})),
            env_options=dict(o.get("env", {})),
            eval_every=max(unit.steps // evals, 1),
            eval_episodes=int(o.get("train_eval_episodes", 2)),
            checkpoint_every=unit.steps,  # one checkpoint, at the end: the cell is the unit of resume
            log_every=max(unit.steps // 50, 1),
            tensorboard=False,
            progress=False,
            # the study's train units still fly the paper's protocol (train on map 1): it is a test map
            allow_test_map=True,
        )
    )
    onnx = run_dir / "policy.onnx"
    sidecar = export_run(run_dir, onnx)
    sidecar["run_dir"] = unit.key  # the scratch folder is gone; name the unit instead
    files = {
        "policy.onnx": onnx.read_bytes(),
        "policy.onnx.json": (json.dumps(sidecar, indent=2) + "\n").encode(),
        "metrics.csv": (run_dir / "metrics.csv").read_bytes(),
        "run.json": (run_dir / "run.json").read_bytes(),
    }
    summary.pop("run_dir", None)
    return files, {"kind": "train", "summary": summary}


def _run_eval(unit: Unit, work: Path, inputs: dict[str, bytes]) -> tuple[dict[str, bytes], dict[str, Any]]:
    import io

    import numpy as np

    from deploy.onnx_policy import load_policy
    from ground_station.evaluation import evaluate, metrics_document, trajectory_arrays

    (work / "policy.onnx").write_bytes(inputs["policy.onnx"])
    (work / "policy.onnx.json").write_bytes(inputs["policy.onnx.json"])
    policy = load_policy(work / "policy.onnx")
    env_opts = dict(unit.options.get("env", {}))
    ev = evaluate(
        unit.env,
        unit.scenario_path(),
        policy,
        unit.episodes,
        EVAL_SEED_BASE + 1000 * unit.seed,
        count=env_opts.get("count"),
        max_steps=env_opts.get("max_steps"),
        episode_limit_s=env_opts.get("episode_limit_s"),
        policy_name=unit.algo,
    )
    buf = io.BytesIO()
    np.savez_compressed(buf, **trajectory_arrays(ev, rays=False))  # type: ignore[arg-type]
    doc = metrics_document(ev, {"policy_sidecar": {k: policy.meta.get(k) for k in ("algo", "env", "run_dir", "seed")}})
    return {"trajectories.npz": buf.getvalue()}, {"kind": "eval", "metrics": doc}


# --- running the study ----------------------------------------------------------------------------


class _Inline:
    """Runs units in this process, one at a time (``--workers 1``; no start-up cost)."""

    def __init__(self) -> None:
        self._queue: dict[int, tuple[dict[str, Any], dict[str, bytes]]] = {}
        self._n = 0

    def submit(self, unit: dict[str, Any], inputs: dict[str, bytes]) -> int:
        self._n += 1
        self._queue[self._n] = (unit, inputs)
        return self._n

    def wait_one(self, handles: list[Any]) -> tuple[Any, Any]:
        h = handles[0]
        unit, inputs = self._queue.pop(h)
        try:
            return h, run_unit(unit, inputs)
        except Exception as exc:  # noqa: BLE001 - a failed unit is recorded, the study goes on
            return h, exc

    def close(self) -> None:
        self._queue.clear()


class _Pool:
    """A local process pool (spawned processes: torch and forked threads do not mix)."""

    def __init__(self, workers: int) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, unit: dict[str, Any], inputs: dict[str, bytes]) -> Any:
        return self.pool.submit(run_unit, unit, inputs)

    def wait_one(self, handles: list[Any]) -> tuple[Any, Any]:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        h = next(iter(done))
        exc = h.exception()
        return h, exc if exc is not None else h.result()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class _Ray:
    """Ray tasks on the cluster at ``address`` (one CPU each); imported only here."""

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError:
            raise StudyError("--ray: Ray is not installed (pip install 'uavswarm[ray]')") from None
        self.ray = ray
        # workers import this source tree: put it on their path (a cluster with the package installed
        # ignores it)
        env = {"PYTHONPATH": os.pathsep.join([str(SOURCE_ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        try:
            ray.init(address=address, runtime_env={"env_vars": env}, log_to_driver=False, logging_level=logging.ERROR)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise StudyError(
                f"--ray {address}: cannot connect to the Ray cluster ({str(exc).splitlines()[0][:160]})"
            ) from None
        self.remote = ray.remote(num_cpus=1, max_retries=0)(run_unit)

    def submit(self, unit: dict[str, Any], inputs: dict[str, bytes]) -> Any:
        return self.remote.remote(unit, inputs)

    def wait_one(self, handles: list[Any]) -> tuple[Any, Any]:
        ready, _ = self.ray.wait(handles, num_returns=1)
        h = ready[0]
        try:
            return h, self.ray.get(h)
        except Exception as exc:  # noqa: BLE001 - RayTaskError wraps the unit's exception
            return h, exc

    def close(self) -> None:
        self.ray.shutdown()


@dataclass
class StudyRun:
    """What :func:`run_study` did."""

    total: int
    skipped: int
    """Units already done before this run."""
    ran: int
    failed: dict[str, str]
    """Unit key -> one-line reason."""
    wall_s: float


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _inputs(out: Path, unit: Unit) -> dict[str, bytes]:
    if unit.kind == "train":
        return {}
    src = Path(unit.policy_file) if unit.policy_file else out / unit.depends / "policy.onnx"
    side = src.with_name(src.name + ".json")
    return {"policy.onnx": src.read_bytes(), "policy.onnx.json": side.read_bytes()}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[-1] if text else ''}"[:300]


def run_study(
    units: list[Unit],
    out: Path,
    workers: int = 0,
    ray_address: str | None = None,
    progress: bool = True,
    desc: str = "study",
    on_done: Callable[[Unit], None] | None = None,
    runner: Callable[..., Any] | None = None,
) -> StudyRun:
    """Run every unit not done yet (see :func:`is_done`); eval units start once their training is done.

    workers: processes of the local pool (0: one per CPU; 1: in this process). ray_address: run on
    the Ray cluster there instead. Progress: one tqdm bar over all units (done of total, ETA).
    A unit that fails is recorded in ``<unit>/error.txt`` and its dependents are skipped; the study
    goes on. runner: replaces the backend (tests), an object with submit / wait_one / close.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    done = {u.key for u in units if is_done(out, u)}
    todo = [u for u in units if u.key not in done]
    skipped = len(units) - len(todo)
    failed: dict[str, str] = {}
    n_train = sum(u.kind == "train" for u in units)
    counts = {"train": sum(u.kind == "train" and u.key in done for u in units), "eval": 0}
    counts["eval"] = skipped - counts["train"]
    if not todo:
        return StudyRun(len(units), skipped, 0, failed, time.perf_counter() - t0)
    if runner is not None:
        backend: Any = runner
    elif ray_address:
        backend = _Ray(ray_address)
    else:
        w = workers or os.cpu_count() or 1
        backend = _Inline() if w == 1 else _Pool(min(w, len(todo)))
    bar = tqdm(
        total=len(units), initial=skipped, unit="cell", desc=desc, file=sys.stderr, disable=not progress, smoothing=0.1
    )

    def postfix() -> None:
        bar.set_postfix_str(
            f"train {counts['train']}/{n_train}, eval {counts['eval']}/{len(units) - n_train}, failed {len(failed)}",
            refresh=False,
        )

    postfix()
    waiting = list(todo)
    in_flight: dict[Any, Unit] = {}
    ran = 0
    try:
        while waiting or in_flight:
            still = []
            for u in waiting:
                if u.depends and u.depends in failed:
                    failed[u.key] = f"skipped: {u.depends} failed"
                    bar.update(1)
                elif not u.depends or u.depends in done:
                    try:
                        in_flight[backend.submit(u.as_dict(), _inputs(out, u))] = u
                    except OSError as exc:  # the policy to fly is unreadable
                        failed[u.key] = _one_line(exc)
                        bar.update(1)
                else:
                    still.append(u)
            waiting = still
            if not in_flight:
                break
            handle, result = backend.wait_one(list(in_flight))
            u = in_flight.pop(handle)
            ran += 1
            folder = out / u.key
            if isinstance(result, BaseException):
                failed[u.key] = _one_line(result)
                _write_atomic(folder / "error.txt", (failed[u.key] + "\n").encode())
            else:
                for name, data in result.items():
                    if name != RESULT:
                        _write_atomic(folder / name, data)
                _write_atomic(folder / RESULT, result[RESULT])  # last: marks the unit done
                (folder / "error.txt").unlink(missing_ok=True)
                done.add(u.key)
                counts[u.kind] += 1
                if on_done is not None:
                    on_done(u)
            bar.update(1)
            postfix()
        for u in waiting:  # dependencies that never finished
            failed.setdefault(u.key, f"skipped: {u.depends} did not finish")
    finally:
        bar.close()
        backend.close()
    return StudyRun(len(units), skipped, ran, failed, time.perf_counter() - t0)


def load_results(out: Path, units: Iterable[Unit]) -> dict[str, dict[str, Any]]:
    """result.json of every finished unit, by key."""
    res = {}
    for u in units:
        p = out / u.key / RESULT
        if p.is_file():
            res[u.key] = json.loads(p.read_text())
    return res
