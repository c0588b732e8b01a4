"""Algorithm configs: preset TOML files loaded into the algorithms' config dataclasses, validated.

Presets live in ``policies/presets/``:

* ``<env>/<algo>.toml`` for the swarm environments (``p2d``, ``course3d``), one flat table of
  config fields;
* ``gym.toml`` for Gymnasium ids: tables ``[<gym id>.<algo>]`` (e.g. ``[Pendulum-v1.sac]``) and
  ``[default.<algo>]`` for ids without their own table.

Precedence: dataclass defaults (the paper's Table 2 where it gives a value) < preset < overrides.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from flightsim.presets import PresetError, build

PRESETS = Path(__file__).parent / "presets"

C = TypeVar("C")


ConfigError = PresetError
"""A preset or override that does not fit the config dataclass (the one loader's error; the message names the key)."""


def preset_table(env: str, algo: str, root: Path = PRESETS) -> tuple[dict[str, Any], str]:
    """The preset values for (env, algo) and where they came from ('' when no preset exists)."""
    if env.startswith("gym:"):
        path = root / "gym.toml"
        if not path.exists():
            return {}, ""
        data = tomllib.loads(path.read_text())
        gid = env[4:]
        for key in (gid, "default"):
            if key in data and algo in data[key]:
                return dict(data[key][algo]), f"{path}[{key}.{algo}]"
        return {}, ""
    path = root / env / f"{algo}.toml"
    if not path.exists():
        return {}, ""
    return tomllib.loads(path.read_text()), str(path)


def build_config(cls: type[C], values: dict[str, Any], where: str = "config") -> C:
    """An instance of dataclass ``cls`` from ``values`` (:func:`flightsim.presets.build`); unknown keys,
    bad types and a failed ``validate()`` raise ConfigError."""
    return build(cls, values, where)


def load_config(cls: type[C], env: str, algo: str, overrides: dict[str, Any] | None = None) -> tuple[C, str]:
    """(config, description of its source) for ``algo`` on ``env`` with ``overrides`` applied last."""
    values, where = preset_table(env, algo)
    base = build_config(cls, values, where or f"{algo} defaults")  # validates the preset on its own
    if overrides:
        merged = {**dataclasses.asdict(base), **overrides}  # type: ignore[call-overload]
        base = build_config(cls, merged, "--set")
    return base, where or "defaults"


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` with a TOML value (``lr=3e-4``, ``hidden=[64, 64]``); bare words are strings."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE")
    key, raw = (s.strip() for s in text.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def to_toml(table: dict[str, Any]) -> str:
    """A flat or one-level-nested dict of scalars/lists as TOML text (for the saved resolved config)."""

    def fmt(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if v is None:
            return '""'
        raise TypeError(f"cannot write {v!r} as TOML")

    lines = [f"{k} = {fmt(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {fmt(vv)}" for kk, vv in v.items() if not isinstance(vv, dict)]
    return "\n".join(lines) + "\n"


# --- checks of the fields several algorithms share (each Config.validate calls these, then its own) ---


def check_network(cfg: Any) -> None:
    """``hidden`` (layer widths) and ``num_envs``, which every algorithm has."""
    if not cfg.hidden or min(cfg.hidden) < 1:
        raise ValueError("hidden needs at least one layer width >= 1")
    if cfg.num_envs < 1:
        raise ValueError("num_envs must be >= 1")


def check_replay(cfg: Any) -> None:
    """The off-policy fields (SAC, DDPG, MADDPG): buffer, batch, gamma, tau, training schedule, network."""
    if cfg.buffer_size < 1 or cfg.batch_size < 1:
        raise ValueError("buffer_size and batch_size must be >= 1")
    if not 0.0 <= cfg.gamma <= 1.0 or not 0.0 < cfg.tau <= 1.0:
        raise ValueError("gamma must be in [0, 1] and tau in (0, 1]")
    if cfg.train_freq < 1 or cfg.gradient_steps < 0 or cfg.learning_starts < 0:
        raise ValueError("train_freq >= 1; gradient_steps, learning_starts >= 0")
    check_network(cfg)


def check_rollout(cfg: Any) -> None:
    """The on-policy fields (PPO, TRPO): rollout size, gamma, GAE lambda, activation, network."""
    if cfg.rollout_size < 1:
        raise ValueError("rollout_size must be >= 1")
    if not 0.0 <= cfg.gamma <= 1.0 or not 0.0 <= cfg.gae_lambda <= 1.0:
        raise ValueError("gamma and gae_lambda must be in [0, 1]")
    if cfg.activation not in ("tanh", "relu", "elu"):
        raise ValueError(f"activation must be 'tanh', 'relu' or 'elu', got {cfg.activation!r}")
    check_network(cfg)
