"""Standard JSON, strictly: what Python's own parser lets through but RFC 8259 does not have is refused.

``json.loads`` accepts ``NaN``, ``Infinity`` and ``-Infinity``, reads ``1e400`` as ``inf`` and keeps lone UTF-16 surrogates
(``"\\ud800"``) in strings; each of these has broken a caller here (a NaN threshold in a model's metadata, a request body
the API could not serialise back). Written once for the model metadata (:mod:`policy.predictor`) and the daemon's request
guard (:mod:`runtime.daemon.guard`).
"""

from __future__ import annotations

import json
import math
from typing import Any


class NonStandardJSON(ValueError):
    """A JSON document with a value standard JSON does not have (NaN, Infinity, an overflowing number, a lone surrogate)."""


def _no_constant(name: str) -> Any:
    raise NonStandardJSON(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise NonStandardJSON(f"the number {text[:40]} overflows a 64-bit float")
    return value


def _check_strings(value: Any) -> None:
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise NonStandardJSON("a string holds a lone UTF-16 surrogate (not a character)") from None
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_strings(k)
            _check_strings(v)
    elif isinstance(value, list):
        for v in value:
            _check_strings(v)


def loads_strict(text: str) -> Any:
    """``json.loads`` that raises :class:`NonStandardJSON` for NaN, Infinity, overflowing numbers and lone surrogates
    (and ``json.JSONDecodeError``, also a ValueError, for text that is not JSON)."""
    value = json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)
    _check_strings(value)
    return value


__all__ = ["NonStandardJSON", "loads_strict"]
