"""The physical cells behind both TakkTile emulators: pressure, temperature, noise, drift, presses and dead cells.

:class:`CellBank` holds one emulated MPL115A2 per layout taxel and turns the state of the world (ambient pressure, presses,
baseline drift, noise, temperature) into the Padc/Tadc counts a real cell would convert, using the inverse codec
(:func:`hal.takktile.mpl115a2.padc_for_pressure`). The I2C emulator (:mod:`hal.takktile.emulator_i2c`) and the CAN bridge
emulator (:mod:`hal.takktile.emulator_can`) both sample it, so their fault injection is the same. Thread-safe: tests press
cells from one thread while the emulator samples from another.

Dead-cell modes (``kill``):
- ``"nack"``: the cell does not answer on I2C (the bridge reports it in an error frame and stops sending it);
- ``"stuck"``: it answers with the same counts forever (a hung converter);
- ``"zeros"`` / ``"ones"``: it answers 0x00 / 0xFF bytes (a shorted or floating data line).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from hal.layout import TaxelLayout
from hal.takktile import mpl115a2

DEAD_MODES = ("nack", "stuck", "zeros", "ones")
AMBIENT_KPA = 101.325


class CellBank:
    """Emulated cells of a layout. ``cell`` arguments take a taxel index (layout order) or a taxel name."""

    def __init__(
        self,
        layout: TaxelLayout,
        *,
        coefficients: Sequence[mpl115a2.Coefficients] | None = None,
        seed: int = 0,
        ambient_kpa: float = AMBIENT_KPA,
        temperature_c: float = 25.0,
        noise_kpa: float = 0.1,
    ) -> None:
        self.layout = layout
        n = layout.n_taxels
        self.coefficients = list(coefficients) if coefficients is not None else mpl115a2.make_cell_coefficients(n, seed=seed)
        if len(self.coefficients) != n:
            raise ValueError(f"need {n} coefficient sets, got {len(self.coefficients)}")
        self._stacked = mpl115a2.stack_coefficients(self.coefficients)
        self._rng = np.random.default_rng(seed + 1)
        self._lock = threading.Lock()
        self.ambient_kpa = float(ambient_kpa)
        self.temperature_c = float(temperature_c)
        self.noise_kpa = float(noise_kpa)
        self.temperature_noise_c = 0.05
        self._press = np.zeros(n)
        self._drift_rate = np.zeros(n)  # kPa/s, linear
        self._drift_walk = 0.0  # kPa/sqrt(s), random walk of every cell's baseline
        self._drift = np.zeros(n)  # accumulated baseline offset, kPa
        self._dead: list[str | None] = [None] * n
        self._stuck: dict[int, tuple[int, int]] = {}
        self._last_t: float | None = None
        self._last_counts: tuple[NDArray[np.uint16], NDArray[np.uint16]] | None = None

    # --- controls ---------------------------------------------------------------------------------------------------
    def index(self, cell: int | str) -> int:
        if isinstance(cell, str):
            for t in self.layout.taxels:
                if t.name == cell:
                    return t.index
            raise KeyError(f"no taxel named {cell!r} in layout {self.layout.layout_id}")
        if not 0 <= int(cell) < self.layout.n_taxels:
            raise IndexError(f"taxel index {cell} out of range 0..{self.layout.n_taxels - 1}")
        return int(cell)

    def press(self, cell: int | str, kpa: float) -> None:
        """Apply a contact pressure of ``kpa`` above ambient to one cell (0 releases it)."""
        with self._lock:
            self._press[self.index(cell)] = float(kpa)

    def press_all(self, kpa: Sequence[float] | NDArray[np.float64]) -> None:
        """Set the contact pressure of every cell at once (layout order, kPa above ambient)."""
        with self._lock:
            self._press = np.broadcast_to(np.asarray(kpa, dtype=np.float64), self._press.shape).copy()

    def release(self, cell: int | str | None = None) -> None:
        with self._lock:
            if cell is None:
                self._press[:] = 0.0
            else:
                self._press[self.index(cell)] = 0.0

    def set_noise(self, kpa: float) -> None:
        """White measurement noise (1 sigma, kPa) of every cell."""
        with self._lock:
            self.noise_kpa = float(kpa)

    def set_drift(self, kpa_per_s: float | Sequence[float], *, walk_kpa_per_sqrt_s: float = 0.0) -> None:
        """Baseline drift: a linear rate per cell (or one for all) plus an optional random walk."""
        with self._lock:
            self._drift_rate = np.broadcast_to(np.asarray(kpa_per_s, dtype=np.float64), self._press.shape).copy()
            self._drift_walk = float(walk_kpa_per_sqrt_s)

    def set_temperature(self, temperature_c: float) -> None:
        with self._lock:
            self.temperature_c = float(temperature_c)

    def set_ambient(self, kpa: float) -> None:
        with self._lock:
            self.ambient_kpa = float(kpa)

    def kill(self, cell: int | str, mode: str = "nack") -> None:
        """Make a cell dead in one of :data:`DEAD_MODES`."""
        if mode not in DEAD_MODES:
            raise ValueError(f"dead mode must be one of {DEAD_MODES}, got {mode!r}")
        with self._lock:
            i = self.index(cell)
            self._dead[i] = mode
            if mode == "stuck" and self._last_counts is not None:
                self._stuck[i] = (int(self._last_counts[0][i]), int(self._last_counts[1][i]))

    def revive(self, cell: int | str) -> None:
        with self._lock:
            i = self.index(cell)
            self._dead[i] = None
            self._stuck.pop(i, None)

    def dead_mode(self, cell: int | str) -> str | None:
        return self._dead[self.index(cell)]

    # --- truth ------------------------------------------------------------------------------------------------------
    def pressed(self, threshold_kpa: float = 0.0) -> NDArray[np.bool_]:
        """Ground truth: which cells are pressed by more than ``threshold_kpa``."""
        with self._lock:
            return np.asarray(self._press > threshold_kpa)

    def true_pressure_kpa(self) -> NDArray[np.float64]:
        with self._lock:
            return np.asarray(self.ambient_kpa + self._press + self._drift)

    # --- sampling ---------------------------------------------------------------------------------------------------
    def sample(self, t_s: float) -> tuple[NDArray[np.uint16], NDArray[np.uint16], NDArray[np.bool_]]:
        """Convert every cell at time ``t_s``: (Padc, Tadc, answers). A cell with ``answers False`` NACKs on the bus."""
        with self._lock:
            n = self._press.shape[0]
            dt = 0.0 if self._last_t is None else max(0.0, t_s - self._last_t)
            self._last_t = t_s
            self._drift += self._drift_rate * dt
            if self._drift_walk > 0 and dt > 0:
                self._drift += self._rng.normal(0.0, self._drift_walk * math.sqrt(dt), n)
            kpa = self.ambient_kpa + self._press + self._drift + self._rng.normal(0.0, self.noise_kpa, n)
            temp = self.temperature_c + self._rng.normal(0.0, self.temperature_noise_c, n)
            tadc = np.asarray(mpl115a2.tadc_for_temperature(temp), dtype=np.uint16)
            padc = np.asarray(mpl115a2.padc_for_pressure(kpa, tadc, self._stacked), dtype=np.uint16)
            answers = np.ones(n, dtype=bool)
            for i, mode in enumerate(self._dead):
                if mode is None:
                    continue
                if mode == "nack":
                    answers[i] = False
                elif mode == "zeros":
                    padc[i], tadc[i] = 0, 0
                elif mode == "ones":
                    padc[i], tadc[i] = mpl115a2.ADC_MAX, mpl115a2.ADC_MAX
                elif mode == "stuck":
                    stuck = self._stuck.setdefault(i, (int(padc[i]), int(tadc[i])))
                    padc[i], tadc[i] = stuck
            self._last_counts = (padc.copy(), tadc.copy())
            return padc, tadc, answers
