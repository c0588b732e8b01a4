"""The comparison study's planning: a preset expands into *units*, each writing its own folder.

* ``train/<env>/<algo>/<map>n<N>/seed<s>/``: one training run (``policies.train.train``) and its
  exported policy (policy.onnx + sidecar) and training log (metrics.csv)
  (``train/p2d/<algo>/procedural[_n<N>]/seed<s>/`` with ``train_worlds = "procedural"``);
* ``cells/<env>/<map>/n<N>/<algo>/seed<s>/``: one *cell* = env x map x swarm size x algo x seed,
  the trained policy flown for the preset's episodes: result.json (the metrics) and
  trajectories.npz; ``<algo>`` is also a baseline (``scripted``), flown in the same cells.

A unit is done when its ``result.json`` exists and records the same unit (same steps, episodes,
...): :func:`is_done`. A baseline's cell records the baseline's name as its policy, so a changed
pilot (flightsim's code) is not detected: delete its cells to fly it again.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from experiments.study.schema import SOURCE_ROOT, Course3DPart, P2DPart, StudyError, StudyPreset

RESULT = "result.json"
"""The file that marks a unit done (written last, atomically)."""
EVAL_SEED_BASE = 10_000
"""Evaluation episodes of seed index s start at EVAL_SEED_BASE + 1000 s (away from the training seeds)."""


# --- units ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Unit:
    """One unit of work: a training run or an evaluation cell. JSON-able (``dataclasses.asdict``)."""

    kind: Literal["train", "eval"]
    env: str
    algo: str
    """An algorithm of :data:`~experiments.study.schema.ALGOS`, or (eval units) a baseline of
    :data:`~experiments.study.schema.BASELINES`, flown by name without a policy file."""
    seed: int
    """Seed index 0..K-1 (the training seed; evaluation seeds derive from it)."""
    size: int
    """UAVs flown (0: a training on procedural worlds, which draw the swarm size every episode)."""
    map: int
    """P2D map number; 0 for Course3D and procedural trainings."""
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
        or a Ray worker elsewhere still finds it); a training on procedural P2D worlds has none ('')."""
        p = Path(self.scenario)
        return p if p.is_absolute() else SOURCE_ROOT / p

    @property
    def procedural(self) -> bool:
        """A training on procedural worlds (``swarm train --worlds procedural``)."""
        return self.kind == "train" and self.options.get("env", {}).get("worlds") == "procedural"

    @property
    def key(self) -> str:
        """The unit's folder, relative to the study's output folder."""
        where = f"map{self.map:02d}" if self.env == "p2d" else "course"
        if self.kind == "train":
            if self.procedural:  # size 0: drawn every episode
                where = "procedural" + (f"_n{self.size}" if self.size else "")
                return f"train/{self.env}/{self.algo}/{where}/seed{self.seed}"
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
    StudyError in one line when none (or not all) of the needed policies are there. The preset's
    baselines (the scripted pilot) are eval units of their own in every cell the algorithms fly,
    with the same episodes and seeds, needing no policy.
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
                    dep, pol, made_by = "", "", ""
                    if reuse is not None:
                        f = find_shipped(reuse, "p2d", algo, n)
                        if f is None:
                            missing.append(f"p2d/{algo}")
                        pol, made_by = str(f or ""), _file_fingerprint(f)
                    else:
                        t = _p2d_train(p, algo, s, n, env_opts, train_opts, trained)
                        if t is not None:
                            units.append(t)
                        t = trained[_p2d_train_size(p, algo, n)]
                        dep, made_by = t.key, _fingerprint(t.as_dict())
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
                        options={"env": _c3d_eval_env(c, n), "policy": made_by},
                        depends=dep,
                        policy_file=pol,
                    )
                )
        # the baselines: the same cells, episodes and seeds; no training, no policy file
        for b in preset.baselines:
            if preset.p2d is not None:
                p = preset.p2d
                env_opts = {} if p.max_steps is None else {"max_steps": p.max_steps}
                for m, n in p.cells():
                    evals.append(
                        Unit(
                            "eval",
                            "p2d",
                            b,
                            s,
                            n,
                            m,
                            _rel(p.scenario(m, n)),
                            episodes=p.episodes,
                            options={"env": env_opts, "policy": b},
                        )
                    )
            if preset.course3d is not None:
                c = preset.course3d
                evals.append(
                    Unit(
                        "eval",
                        "course3d",
                        b,
                        s,
                        c3d_size,
                        0,
                        _rel(c.scenario),
                        episodes=c.episodes,
                        options={"env": _c3d_eval_env(c, c3d_size), "policy": b},
                    )
                )
    if reuse is not None and missing:
        need = sorted(set(missing))
        if len(need) == len({(u.env, u.algo) for u in evals if u.algo in preset.algos}):
            raise StudyError(
                f"--reuse: no shipped policies in {reuse} (expected <env>/<algo>.onnx with its .onnx.json, "
                f"e.g. {reuse / 'p2d' / 'ddpg.onnx'})"
            )
        raise StudyError(f"--reuse: {len(need)} shipped policies missing in {reuse}: {', '.join(need)}")
    return units + evals


def _c3d_eval_env(c: Course3DPart, n: int) -> dict[str, Any]:
    e_env: dict[str, Any] = {"count": n}
    if c.episode_limit_s is not None:
        e_env["episode_limit_s"] = c.episode_limit_s
    return e_env


def _fixed_size_critic(p: P2DPart, algo: str) -> bool:
    """MADDPG with a joint-input critic ('heads' or 'shared': a fixed swarm size), not the pooled one."""
    if algo != "maddpg":
        return False
    from policies.config import preset_table

    critic = _merge(p.overrides, algo).get("critic", preset_table("p2d", algo)[0].get("critic", "heads"))
    return critic != "pooled"


def _p2d_train_size(p: P2DPart, algo: str, n: int) -> int:
    """The swarm size of the training whose policy flies n UAVs; 0: sizes drawn (procedural worlds)."""
    if p.train_worlds == "procedural":
        # a joint-input MADDPG critic sees a fixed swarm: one policy per flown size (the pooled one: one)
        return n if _fixed_size_critic(p, algo) else 0
    return p.train_size or n


def _p2d_train(
    p: P2DPart,
    algo: str,
    seed: int,
    n: int,
    env_opts: dict[str, Any],
    train_opts: dict[str, Any],
    trained: dict[int, Unit],
) -> Unit | None:
    """The P2D train unit whose policy flies n UAVs, recorded in ``trained`` by its size; None when
    an earlier cell already planned it."""
    tn = _p2d_train_size(p, algo, n)
    if tn in trained:
        return None
    overrides = _merge(p.overrides, algo)
    if p.train_worlds == "procedural":
        # swarm train --worlds procedural: no scenario; a new world (and swarm size) every episode
        t_env: dict[str, Any] = {"worlds": "procedural", **env_opts}
        if tn:
            t_env["swarm_sizes"] = [tn]
        opts: dict[str, Any] = {"env": t_env, "overrides": overrides, **train_opts}
        t = Unit("train", "p2d", algo, seed, tn, 0, "", steps=p.train_steps[algo], options=opts)
    else:
        opts = {"env": env_opts, "overrides": overrides, **train_opts}
        scn = _rel(p.scenario(p.train_map, tn))
        t = Unit("train", "p2d", algo, seed, tn, p.train_map, scn, steps=p.train_steps[algo], options=opts)
    trained[tn] = t
    return t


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
