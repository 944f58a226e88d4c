"""Per-taxel calibration: an absolute offset (kPa), a sensitivity gain and a residual temperature coefficient.

File format (JSON), keyed by taxel name so that a file can never be applied to the wrong cell order::

    {
      "layout_id": "robotiq3f-takkstrip-2x3-v1",
      "taxels": {
        "taxel_a_proximal_0": {"offset_kpa": 0.0, "gain": 1.0, "temp_coeff_kpa_per_c": 0.0},
        ...
      }
    }

Taxels missing from the file get the identity (offset 0, gain 1, no temperature coefficient). A file whose ``layout_id``
differs from the layout's, or that names a taxel the layout does not have, is a :class:`~hal.errors.ConfigError`.

How the values are used (see :mod:`hal.takktile.processing`):
``pressure_kpa = p_cell + offset_kpa - temp_coeff_kpa_per_c * (T - T_tare)`` and ``delta_kpa = gain * (pressure_kpa - baseline)``.
``offset_kpa`` aligns a cell's absolute reading with a reference barometer; ``gain`` equalises the cells' sensitivity to the
same contact pressure (the rubber over each cell differs); ``temp_coeff_kpa_per_c`` removes what the chip's own compensation
leaves of the temperature dependence of the cast rubber and die.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.layout import TaxelLayout

FIELDS = ("offset_kpa", "gain", "temp_coeff_kpa_per_c")


@dataclass(frozen=True, kw_only=True, eq=False)
class Calibration:
    """Per-taxel calibration arrays in layout order."""

    offset_kpa: NDArray[np.float64]
    gain: NDArray[np.float64]
    temp_coeff_kpa_per_c: NDArray[np.float64]
    layout_id: str = ""
    source: str = field(default="identity")

    def __post_init__(self) -> None:
        n = len(self.offset_kpa)
        for name in FIELDS:
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != (n,):
                raise ConfigError(f"calibration.{name}", f"expected shape ({n},), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ConfigError(f"calibration.{name}", "values must be finite")
            object.__setattr__(self, name, a)
        if np.any(self.gain <= 0):
            raise ConfigError("calibration.gain", "gains must be > 0")

    @property
    def n_taxels(self) -> int:
        return len(self.offset_kpa)

    @classmethod
    def identity(cls, n_taxels: int, *, layout_id: str = "") -> Calibration:
        return cls(
            offset_kpa=np.zeros(n_taxels), gain=np.ones(n_taxels), temp_coeff_kpa_per_c=np.zeros(n_taxels),
            layout_id=layout_id,
        )

    def to_dict(self, layout: TaxelLayout) -> dict[str, Any]:
        if layout.n_taxels != self.n_taxels:
            raise ConfigError("calibration", f"has {self.n_taxels} taxels, the layout {layout.n_taxels}")
        return {
            "layout_id": layout.layout_id,
            "taxels": {
                t.name: {name: float(getattr(self, name)[t.index]) for name in FIELDS} for t in layout.taxels
            },
        }


def calibration_from_dict(data: dict[str, Any], layout: TaxelLayout, *, source: str = "calibration") -> Calibration:
    if not isinstance(data, dict) or not isinstance(data.get("taxels"), dict):
        raise ConfigError(source, "a calibration file is an object with a 'taxels' mapping")
    file_layout = data.get("layout_id")
    if file_layout is not None and file_layout != layout.layout_id:
        raise ConfigError(
            f"{source}.layout_id", f"file is for layout {file_layout!r}, the reader uses {layout.layout_id!r}",
            hint="calibrate this layout, or point the config at the matching file",
        )
    cal = Calibration.identity(layout.n_taxels, layout_id=layout.layout_id)
    arrays = {name: getattr(cal, name).copy() for name in FIELDS}
    index = {t.name: t.index for t in layout.taxels}
    for name, entry in data["taxels"].items():
        if name not in index:
            raise ConfigError(f"{source}.taxels.{name}", "no such taxel in the layout")
        if not isinstance(entry, dict):
            raise ConfigError(f"{source}.taxels.{name}", "must be an object")
        for key, value in entry.items():
            if key not in FIELDS:
                raise ConfigError(f"{source}.taxels.{name}.{key}", f"unknown field; known: {list(FIELDS)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{source}.taxels.{name}.{key}", f"must be a finite number, got {value!r}")
            arrays[key][index[name]] = float(value)
    return Calibration(layout_id=layout.layout_id, source=source, **arrays)


def load_calibration(path: str | Path, layout: TaxelLayout) -> Calibration:
    p = Path(path)
    if not p.is_file():
        raise ConfigError("calibration", f"calibration file not found: {p}")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError("calibration", f"{p} is not valid JSON: {exc}") from exc
    return calibration_from_dict(data, layout, source=str(p))


def save_calibration(path: str | Path, calibration: Calibration, layout: TaxelLayout) -> None:
    Path(path).write_text(json.dumps(calibration.to_dict(layout), indent=2) + "\n")


def fit_gains(measured_delta_kpa: Sequence[Sequence[float]] | NDArray[np.float64],
              reference_delta_kpa: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares gain per taxel (through the origin) from presses of known pressure.

    ``measured_delta_kpa`` is [n_presses, n_taxels] (uncalibrated deltas, NaN where a taxel was not pressed or invalid),
    ``reference_delta_kpa`` is [n_presses] (the applied pressure). Taxels with no usable press keep gain 1.
    """
    m = np.asarray(measured_delta_kpa, dtype=np.float64)
    r = np.asarray(reference_delta_kpa, dtype=np.float64).reshape(-1, 1)
    if m.ndim != 2 or m.shape[0] != r.shape[0]:
        raise ConfigError("fit_gains", f"measured shape {m.shape} does not match {r.shape[0]} references")
    ok = np.isfinite(m)
    mm = np.where(ok, m, 0.0)
    rr = np.where(ok, r, 0.0)
    num = np.sum(mm * rr, axis=0)
    den = np.sum(mm * mm, axis=0)
    gains = np.ones(m.shape[1])
    usable = den > 1e-12
    gains[usable] = num[usable] / den[usable]
    return gains
