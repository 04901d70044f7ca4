"""Every config checked in one place: a dataclass config built from a plain dict (a TOML
table, a saved report) or an already resolved one re-checked, with unknown keys, wrong types
(`"ten"` for a number, `1` for a flag) and out-of-range values refused by the key's dotted
name (`center.toml: save_period_s: Input should be a valid number`).

Types come from the dataclass annotations (pydantic 2 does the checking, strictly: no
string-to-number coercion); ranges from `RANGES` below plus one naming rule: a number whose
name says it is a duration, rate, count, distance or range (`*_s`, `*_hz`, `*_range`,
`*_distance`, `max_*`, `min_*`, `*_capacity`, `iterations*`) may not be negative. NaN and
infinities are refused everywhere.
"""

from __future__ import annotations

import dataclasses
import enum
import re
import typing
import warnings
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, create_model

from .errors import MappingError

T = TypeVar("T")

# "ClassName.field" -> pydantic Field constraints beyond the naming rule
RANGES: dict[str, dict[str, float]] = {
    "GridConfig.resolution": {"gt": 0.0},
    "GridConfig.levels": {"ge": 1, "le": 8},
    "GridConfig.tile_size": {"ge": 4, "le": 1024},
    "RegisterConfig.logodds_max": {"gt": 0.0},
    "RegisterConfig.logodds_min": {"lt": 0.0},
    "RegisterConfig.fill_gap": {"ge": 0.0},
    "GMappingConfig.sigma": {"gt": 0.0},
    "GMappingConfig.occupied_threshold": {"gt": 0.0, "lt": 1.0},
    "HectorConfig.rescue_below_score": {"ge": 0.0, "le": 1.0},
    "CenterConfig.stats_period_s": {"gt": 0.0},
    "CenterConfig.queue_capacity": {"ge": 1},
    "AgentTuning.view_every_scans": {"ge": 1},
    "AgentTuning.installs_per_scan": {"ge": 1},
    "AgentTuning.tile_channel_samples": {"ge": 1},
}
_NON_NEGATIVE = re.compile(r"(_s|_hz|_range|_distance|_capacity|_size|_points|_inliers"
                           r"|_evaluations|_step|_margin|_shift|_translation|_angle)$"
                           r"|^(max_|min_|iterations)")

_STRICT = {float: Annotated[float, Strict()], int: Annotated[int, Strict()],
           bool: Annotated[bool, Strict()], str: Annotated[str, Strict()]}


def _field_type(tp, constraints: dict | None = None):
    """The pydantic type of one annotation: strict scalars, tuples from lists, nested
    dataclasses as their own models, enums by value."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _model(tp)
    if tp in _STRICT:
        base = _STRICT[tp]
        return Annotated[base, Field(**constraints)] if constraints else base
    if isinstance(tp, type) and issubclass(tp, enum.Enum | Path):
        return tp
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple[_field_type(args[0], constraints), ...]
        return tuple[tuple(_field_type(a, constraints) for a in args)]
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [_field_type(a, constraints) if a is not type(None) else type(None)
                for a in typing.get_args(tp)]
        return typing.Union[tuple(args)]  # noqa: UP007 - built from a runtime tuple
    return tp


def _constraints(cls: type, name: str, tp) -> dict | None:
    given = RANGES.get(f"{cls.__name__}.{name}")
    if given is not None:
        return given
    numeric = tp in (int, float) or float in typing.get_args(tp) or int in typing.get_args(tp)
    if numeric and _NON_NEGATIVE.search(name):
        return {"ge": 0}
    return None


def _model(cls: type):
    hints = typing.get_type_hints(cls)
    spec: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else (
            ... if f.default_factory is dataclasses.MISSING else None)
        spec[f.name] = (_field_type(tp, _constraints(cls, f.name, tp)), default)
    with warnings.catch_warnings():  # a field named like a BaseModel attribute ("register")
        warnings.simplefilter("ignore", UserWarning)
        return create_model(cls.__name__, __config__=ConfigDict(
            extra="forbid", allow_inf_nan=False, arbitrary_types_allowed=True), **spec)


def _build(cls: type[T], values: dict, raw: dict) -> T:
    """The dataclass from validated values; a field the input did not give keeps the
    dataclass's own default (so defaults live in one place: the dataclass)."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if not f.init or f.name not in raw:
            continue
        value, tp = values[f.name], hints[f.name]
        if dataclasses.is_dataclass(tp):
            value = _build(tp, values[f.name], raw[f.name])
        elif typing.get_origin(tp) is tuple and value is not None:
            inner = typing.get_args(tp)[0]
            if dataclasses.is_dataclass(inner):
                value = tuple(_build(inner, v, r) for v, r in zip(value, raw[f.name],
                                                                 strict=True))
        kwargs[f.name] = value
    return cls(**kwargs)


def _text(exc: ValidationError, name: str) -> str:
    parts = []
    for err in exc.errors()[:3]:
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            parts.append(f"{loc}: unknown key")
            continue
        given = err.get("input")
        shown = "" if isinstance(given, dict) or err["type"] == "missing" else f" (got {given!r})"
        parts.append(f"{loc}: {err['msg'][0].lower()}{err['msg'][1:]}{shown}")
    more = len(exc.errors()) - len(parts)
    return f"{name}: " + "; ".join(parts) + (f" (and {more} more)" if more > 0 else "")


def config_from_dict(cls: type[T], raw: dict, name: str = "config") -> T:
    """An instance of the dataclass `cls` from `raw`; MappingError names the key and why."""
    if not isinstance(raw, dict):
        raise MappingError(f"{name}: expected a table of keys, got {type(raw).__name__}")
    try:
        validated = _model(cls).model_validate(raw)
    except ValidationError as exc:
        raise MappingError(_text(exc, name)) from None
    try:
        return _build(cls, _as_values(validated), raw)
    except (TypeError, ValueError) as exc:  # a dataclass's own __post_init__ check
        raise MappingError(f"{name}: {exc}") from None


def _as_values(model: BaseModel) -> dict:
    def value(v):
        if isinstance(v, BaseModel):
            return _as_values(v)
        return tuple(value(x) for x in v) if isinstance(v, tuple) else v
    return {k: value(v) for k, v in model}


def check_config(config: T, name: str = "config") -> T:
    """`config` (a resolved dataclass config) if every field is of its type and in range;
    MappingError naming the field otherwise."""
    config_from_dict(type(config), _shallow(config), name)
    return config


def _shallow(obj) -> dict:
    """A dataclass as a dict of its init fields, nested dataclasses as dicts (tuples kept)."""
    out = {}
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            v = _shallow(v)
        elif isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            v = tuple(_shallow(x) for x in v)
        out[f.name] = v
    return out
