"""Preset and config files: TOML tables loaded into config dataclasses, with one-line errors.

The one config loader (:func:`build`): the environments' presets (P2D, its procedural worlds,
Course3D's sections), the algorithms' configs (:mod:`policies.config`), the policy autopilot's
command mapping and the study presets all go through it, so unknown keys, missing keys, types
(including ``Literal`` options) and range checks read the same everywhere.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

PRESETS_DIR = Path(__file__).resolve().parent / "envs" / "presets"
"""The shipped environment presets (data files; reading them imports no RL code)."""

COURSE3D_PRESET = PRESETS_DIR / "course3d.toml"
"""Course3D's preset: [reward], [episode], [command], [observation]."""


class PresetError(ValueError):
    """A preset or config problem, one line naming the file (or option) and the key: ``WHERE: KEY: what``."""


def coerce(name: str, tp: Any, value: Any) -> Any:
    """Check one TOML value against a field's annotated type and convert it (int -> float, list ->
    tuple); ``name`` leads the error message. Types: bool, int, float, str, Literal[...], unions
    (``X | None``), tuple[T, ...], dict (a TOML table, checked by the caller)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return coerce(name, arg, value)
            except PresetError as exc:
                errors.append(str(exc))
        raise PresetError(errors[0])
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            allowed = ", ".join(repr(a) for a in typing.get_args(tp))
            raise PresetError(f"{name}: expected one of: {allowed}; got {value!r}")
        return value
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise PresetError(f"{name}: expected a table, got {value!r}")
        return dict(value)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise PresetError(f"{name}: expected a list, got {value!r}")
        (elem,) = typing.get_args(tp)[:1]
        return tuple(coerce(f"{name}[{i}]", elem, v) for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise PresetError(f"{name}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise PresetError(f"{name}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise PresetError(f"{name}: expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise PresetError(f"{name}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise PresetError(f"{name}: expected a string, got {value!r}")
        return value
    return value


def build(cls: type[T], values: Mapping[str, Any], where: str, *, prefix: str = "", require_all: bool = False) -> T:
    """The dataclass ``cls`` from a mapping of field -> TOML value: the one config loader.

    Unknown keys (with the closest field as a hint), missing keys (``require_all``, or fields
    without a default) and values that do not fit the field's annotation raise PresetError as
    ``WHERE: PREFIX+KEY: ...``; so do ValueErrors from the dataclass's ``__post_init__``,
    ``validate()`` or ``check()`` (``WHERE: message``).
    """
    assert dataclasses.is_dataclass(cls)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise PresetError(f"{where}: {prefix}{key}: unknown key{hint}; expected one of: {', '.join(fields)}")
        kwargs[key] = coerce(f"{where}: {prefix}{key}", hints[key], value)
    no_default = dataclasses.MISSING
    missing = [
        n for n, f in fields.items()
        if n not in kwargs and (require_all or (f.default is no_default and f.default_factory is no_default))
    ]  # fmt: skip
    if missing:
        raise PresetError(f"{where}: missing key(s) {', '.join(prefix + m for m in missing)}")
    try:
        obj = cls(**kwargs)
        for name in ("validate", "check"):
            method = getattr(obj, name, None)
            if callable(method):
                method()
    except ValueError as exc:
        raise PresetError(f"{where}: {exc}") from None
    return obj


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file's tables; unreadable or invalid files raise PresetError naming the file."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PresetError(f"{p}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"{p}: not valid TOML: {exc}") from None


def section(cls: type[Any], table: Any, file: str, name: str) -> Any:
    """The dataclass ``cls`` from one TOML table of a preset file (:func:`build` with ``name.`` keys)."""
    if not isinstance(table, dict):
        raise PresetError(f"{file}: {name}: expected a table, got {table!r}")
    try:
        return build(cls, table, file, prefix=f"{name}.")
    except PresetError as exc:
        # build reports a failed check as "FILE: message"; name the section as well
        msg = str(exc)
        if not msg.startswith(f"{file}: {name}."):
            msg = msg.replace(f"{file}: ", f"{file}: {name}: ", 1)
        raise PresetError(msg) from None


def load_sections(path: str | Path, sections: dict[str, type[Any]], ignore: tuple[str, ...] = ()) -> dict[str, Any]:
    """Read a preset file and build each named section's dataclass (a missing section: its defaults).

    A section in the file that is neither in ``sections`` nor in ``ignore`` is an error.
    """
    p = Path(path)
    data = read_toml(p)
    unknown = sorted(set(data) - set(sections) - set(ignore))
    if unknown:
        expected = ", ".join([*sections, *ignore])
        raise PresetError(f"{p}: {unknown[0]}: unknown section; expected {expected}")
    return {name: section(cls, data.get(name, {}), str(p), name) for name, cls in sections.items()}
