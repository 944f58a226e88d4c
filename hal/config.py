"""Validated, keyword-only config dataclasses and their construction from plain dicts (YAML, JSON, CLI).

Every device config is ``@dataclass(frozen=True, kw_only=True)`` next to its implementation, with units in field names
(``timeout_s``, ``force_n``, ``depth_m``) and validation in ``__post_init__`` through the ``check_*`` helpers below, which raise
:class:`~hal.errors.ConfigError` naming the field. :func:`config_from_dict` adds the field path (``gripper.timeout_s``).
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from hal.errors import ConfigError

T = TypeVar("T")


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value):
        raise ConfigError(name, f"must be a number, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(name, f"must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def check_int(name: str, value: object, *, low: int | None = None, high: int | None = None) -> None:
    """``value`` is an int (a bool is not) within ``[low, high]`` (either bound optional); else ConfigError naming ``name``."""
    ok = isinstance(value, int) and not isinstance(value, bool)
    if ok and low is not None and value < low:  # type: ignore[operator]
        ok = False
    if ok and high is not None and value > high:  # type: ignore[operator]
        ok = False
    if not ok:
        if low is not None and high is not None:
            what = f"an integer in {low}..{high}"
        elif low is not None:
            what = f"an integer >= {low}"
        elif high is not None:
            what = f"an integer <= {high}"
        else:
            what = "an integer"
        raise ConfigError(name, f"must be {what}, got {value!r}")


def check_range(name: str, value: float, lo: float, hi: float) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value):
        raise ConfigError(name, f"must be a number, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(name, f"must be in [{lo}, {hi}], got {value!r}")


def check_choice(name: str, value: object, choices: typing.Iterable[object]) -> None:
    options: list[object] = list(choices)
    if value not in options:
        raise ConfigError(name, f"must be one of {options}, got {value!r}")


def _convert(tp: Any, value: Any, path: str) -> Any:
    """Convert a plain value to the annotated field type (nested dataclasses, tuples, Optional)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        if len(args) == 1:
            return _convert(args[0], value, path)
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"expected a mapping for {tp.__name__}, got {type(value).__name__}")
        return config_from_dict(tp, value, path=path)
    if origin is tuple and isinstance(value, (list, tuple)):
        targs = typing.get_args(tp)
        if len(targs) == 2 and targs[1] is Ellipsis:
            return tuple(_convert(targs[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        return tuple(value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(tp, type) and issubclass(tp, enum.Enum) and not isinstance(value, tp):
        enum_type: type[enum.Enum] = tp
        try:
            return enum_type(value)
        except ValueError:
            try:
                return enum_type[str(value).upper()]
            except KeyError:
                names = [m.name.lower() for m in enum_type]
                raise ConfigError(path, f"must be one of {names}, got {value!r}") from None
    return value


def config_from_dict(cls: type[T], data: Mapping[str, Any], *, path: str = "") -> T:
    """Build the dataclass ``cls`` from ``data``; unknown or invalid fields raise ConfigError naming ``path.field``."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    if not isinstance(data, Mapping):
        raise ConfigError(path or cls.__name__, f"expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        full = f"{path}.{key}" if path else str(key)
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f"did you mean '{close[0]}'?" if close else f"known fields: {sorted(fields)}"
            raise ConfigError(full, "unknown field", hint=hint)
        kwargs[key] = _convert(hints.get(key, Any), value, full)
    missing = [
        n for n, f in fields.items()
        if n not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{path}.{missing[0]}" if path else missing[0], "is required")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if path and not exc.field.startswith(path):
            raise ConfigError(f"{path}.{exc.field}", str(exc).split(": ", 1)[-1]) from exc
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(path or cls.__name__, str(exc)) from exc


def config_to_dict(config: Any) -> dict[str, Any]:
    """Plain-dict (JSON/YAML-safe) form of a config dataclass; enums become their values."""
    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, enum.Enum):
            return v.value
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, Mapping):
            return {str(k): plain(x) for k, x in v.items()}
        return v

    result = plain(config)
    assert isinstance(result, dict)
    return result
