"""Parameters: the store (values with metadata from ``params.toml``) and the MAVLink parameter protocol.

The metadata (name, type, default, range, units, description) lives in the data file
``autopilot/params.toml``; this module only loads it. Values are checked against their range on
every set. Integer parameters travel in PARAM_VALUE's float field *bytewise* (the int32's bytes
reinterpreted as a float), as PX4 does and as AUTOPILOT_VERSION advertises
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger(__name__)

PARAMS_FILE = Path(__file__).with_name("params.toml")
AIRFRAMES_DIR = Path(__file__).with_name("airframes")
"""Airframe files: ``<aircraft model>.toml`` with a ``[defaults]`` table, PX4's airframe defaults."""


class ParamError(ValueError):
    """A parameter file or override names an unknown parameter or a value outside its range."""


@dataclass(frozen=True)
class ParamDef:
    """Metadata of one parameter (from params.toml)."""

    name: str
    """MAVLink param_id, at most 16 characters."""
    type: str
    """'float' or 'int32'."""
    default: float
    """Default value, in the parameter's units."""
    min: float
    """Smallest accepted value."""
    max: float
    """Largest accepted value."""
    units: str
    """Units (text, e.g. 'm/s', 'deg')."""
    description: str
    """What it does."""
    px4: bool = False
    """True when PX4 has a parameter of this name and meaning."""

    @property
    def mav_type(self) -> int:
        """MAV_PARAM_TYPE of the parameter."""
        return mavlink.MAV_PARAM_TYPE_INT32 if self.type == "int32" else mavlink.MAV_PARAM_TYPE_REAL32


def load_param_defs(path: Path = PARAMS_FILE) -> dict[str, ParamDef]:
    """Parameter definitions by name, sorted by name (the MAVLink index order)."""
    with open(path, "rb") as f:
        data = tomllib.load(f)
    defs: dict[str, ParamDef] = {}
    for name in sorted(data):
        d = data[name]
        if len(name) > 16:
            raise ValueError(f"{path}: parameter {name!r} is longer than 16 characters")
        pd = ParamDef(
            name=name,
            type=str(d["type"]),
            default=float(d["default"]),
            min=float(d["min"]),
            max=float(d["max"]),
            units=str(d.get("units", "")),
            description=str(d.get("description", "")),
            px4=bool(d.get("px4", False)),
        )
        if pd.type not in ("float", "int32") or not pd.min <= pd.default <= pd.max:
            raise ValueError(f"{path}: parameter {name!r}: bad type or default outside [min, max]")
        defs[name] = pd
    return defs


def check_value(d: ParamDef, value: float) -> str | None:
    """None when ``value`` is a valid value of ``d``, else why not (one line)."""
    if not math.isfinite(value):
        return f"{d.name}: value must be finite"
    if d.type == "int32" and value != int(value):
        return f"{d.name}: integer parameter, got {value!r}"
    if not d.min <= value <= d.max:
        return f"{d.name}: {value:g} outside [{d.min:g}, {d.max:g}]"
    return None


def with_defaults(defs: dict[str, ParamDef], values: dict[str, float], where: str) -> dict[str, ParamDef]:
    """``defs`` with the defaults in ``values`` (name -> value); ParamError naming ``where`` on a bad one."""
    out = dict(defs)
    for name, value in values.items():
        d = defs.get(name)
        if d is None:
            raise ParamError(f"{where}: unknown parameter {name!r}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{where}: {name}: not a number: {value!r}") from None
        why = check_value(d, v)
        if why is not None:
            raise ParamError(f"{where}: {why}")
        out[name] = dataclasses.replace(d, default=v)
    return out


def airframe_param_defs(
    model: str, defs: dict[str, ParamDef] | None = None, directory: Path = AIRFRAMES_DIR
) -> dict[str, ParamDef]:
    """The parameter definitions of an aircraft model: its airframe file's defaults over the generic ones.

    A model without a file in ``directory`` (:data:`AIRFRAMES_DIR`) keeps the generic defaults. ParamError
    on a bad file.
    """
    base = defs if defs is not None else load_param_defs()
    path = directory / f"{model}.toml"
    if not path.is_file():
        return base
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ParamError(f"{path}: {e}") from None
    extra = set(data) - {"defaults"}
    if extra:
        raise ParamError(f"{path}: unknown table(s) {sorted(extra)} (only [defaults])")
    return with_defaults(base, data.get("defaults", {}), str(path))


def parse_param_assignments(items: list[str], where: str = "--param") -> dict[str, float]:
    """``["NAME=VALUE", ...]`` -> {name: value}; ParamError naming ``where`` on a malformed item."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParamError(f"{where}: expected NAME=VALUE, got {item!r}")
        try:
            out[name] = float(value)
        except ValueError:
            raise ParamError(f"{where}: {name}: not a number: {value.strip()!r}") from None
    return out


class ParamStore:
    """Current values of every parameter of one vehicle; listeners hear about each change."""

    def __init__(self, defs: dict[str, ParamDef] | None = None) -> None:
        self.defs = defs if defs is not None else load_param_defs()
        self.names = list(self.defs)
        """Names in index order."""
        self.values: dict[str, float] = {n: d.default for n, d in self.defs.items()}
        self._listeners: list[Callable[[str, float], None]] = []

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def on_change(self, callback: Callable[[str, float], None]) -> None:
        """Call ``callback(name, value)`` after every accepted change."""
        self._listeners.append(callback)

    def set(self, name: str, value: float) -> str | None:
        """Set a value; returns None when accepted, else the reason it was rejected (value unchanged)."""
        d = self.defs.get(name)
        if d is None:
            return f"unknown parameter {name!r}"
        why = check_value(d, value)
        if why is not None:
            return why
        if d.type == "int32":
            value = float(int(value))
        self.values[name] = value
        for cb in self._listeners:
            cb(name, value)
        return None

    # --- wire encoding ------------------------------------------------------------------------

    def encode(self, name: str) -> float:
        """The PARAM_VALUE float of a parameter (int32 bytewise)."""
        v = self.values[name]
        if self.defs[name].type == "int32":
            return float(struct.unpack("<f", struct.pack("<i", int(v)))[0])
        return v

    def decode(self, name: str, wire: float, mav_type: int) -> float:
        """A PARAM_SET float to a value: bytewise for integer types, as sent by MAVSDK and QGC for PX4."""
        if self.defs[name].type == "int32" and mav_type != mavlink.MAV_PARAM_TYPE_REAL32:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        if self.defs[name].type == "int32" and wire != int(wire) and math.isfinite(wire):
            # a REAL32-typed set of an int parameter that is not integral: read it as bytewise
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)


def _param_id(raw: Any) -> str:
    """PARAM_* param_id (bytes or str, NUL padded) as a str."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class ParamProtocol:
    """The MAVLink parameter microservice for one vehicle: PARAM_REQUEST_LIST, _READ and PARAM_SET.

    ``send(msg)`` sends a message to the link the request came from; ``notify(text, severity)``
    reports a rejected set as STATUSTEXT.
    """

    def __init__(self, store: ParamStore, notify: Callable[[str, int], None]) -> None:
        self.store = store
        self.notify = notify

    def value_msg(self, name: str) -> Any:
        s = self.store
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), s.encode(name), s.defs[name].mav_type, len(s.names), s.names.index(name)
        )

    def handle(self, msg: Any, send: Callable[[Any], None]) -> bool:
        """Handle a parameter message; returns False when ``msg`` is not one."""
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            for name in self.store.names:
                send(self.value_msg(name))
            return True
        if t == "PARAM_REQUEST_READ":
            name = _param_id(msg.param_id)
            if msg.param_index >= 0:
                if msg.param_index >= len(self.store.names):
                    log.warning("PARAM_REQUEST_READ: index %d out of range", msg.param_index)
                    return True
                name = self.store.names[msg.param_index]
            if name not in self.store.defs:
                log.warning("PARAM_REQUEST_READ: unknown parameter %r", name)
                return True  # PX4 stays silent on unknown names; the client times out
            send(self.value_msg(name))
            return True
        if t == "PARAM_SET":
            name = _param_id(msg.param_id)
            if name not in self.store.defs:
                log.warning("PARAM_SET: unknown parameter %r", name)
                self.notify(f"param set rejected: unknown parameter {name}", mavlink.MAV_SEVERITY_WARNING)
                return True
            err = self.store.set(name, self.store.decode(name, float(msg.param_value), int(msg.param_type)))
            if err is not None:
                log.warning("PARAM_SET rejected: %s", err)
                self.notify(f"param set rejected: {err}", mavlink.MAV_SEVERITY_WARNING)
            # the reply carries the value now in force (the old one when rejected), as PX4 does
            send(self.value_msg(name))
            return True
        return False
