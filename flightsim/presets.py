"""Preset files: TOML sections loaded into frozen config dataclasses, with one-line errors.

Shared by the environments (rewards, episode rules) and the policy autopilot (the command mapping
and observation settings a policy was trained with), so both read a preset the same way.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
from pathlib import Path
from typing import Any

PRESETS_DIR = Path(__file__).resolve().parent / "envs" / "presets"
"""The shipped environment presets (data files; reading them imports no RL code)."""

COURSE3D_PRESET = PRESETS_DIR / "course3d.toml"
"""Course3D's preset: [reward], [episode], [command], [observation]."""


class PresetError(ValueError):
    """A preset file problem: ``FILE: SECTION.KEY: what was expected``."""


def section(cls: type[Any], table: Any, file: str, name: str) -> Any:
    """The dataclass ``cls`` from one TOML table; unknown keys and wrong types raise PresetError."""
    if not isinstance(table, dict):
        raise PresetError(f"{file}: {name}: expected a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key, value in table.items():
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise PresetError(f"{file}: {name}.{key}: unknown key{hint}; expected one of: {', '.join(fields)}")
        default = getattr(cls(), key)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            value = float(value) if ok else value
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise PresetError(f"{file}: {name}.{key}: expected {type(default).__name__}, got {value!r}")
        values[key] = value
    try:
        return cls(**values)
    except ValueError as exc:
        raise PresetError(f"{file}: {name}: {exc}") from None


def load_sections(path: str | Path, sections: dict[str, type[Any]], ignore: tuple[str, ...] = ()) -> dict[str, Any]:
    """Read a preset file and build each named section's dataclass (a missing section: its defaults).

    A section in the file that is neither in ``sections`` nor in ``ignore`` is an error.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PresetError(f"{p}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"{p}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(sections) - set(ignore))
    if unknown:
        expected = ", ".join([*sections, *ignore])
        raise PresetError(f"{p}: {unknown[0]}: unknown section; expected {expected}")
    return {name: section(cls, data.get(name, {}), str(p), name) for name, cls in sections.items()}
