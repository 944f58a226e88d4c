"""The array logic shared by every TakkTile transport (I2C, CAN) and by the simulated taxels.

Raw counts in (Padc, Tadc per cell, in layout order, plus which cells answered) -> :class:`hal.types.TactileFrame` out:

1. compensation to kPa and degrees C with each cell's factory coefficients (:mod:`hal.takktile.mpl115a2`, vectorised);
2. calibration: absolute offset, residual temperature coefficient, gain (:mod:`hal.takktile.calibration`);
3. validity: a cell that did not answer (MISSING), has no coefficients yet (NO_COEFFICIENTS), reads an implausible
   temperature or the same counts for ``stuck_frames`` frames (DEAD), sits at an ADC rail that does not read as an overload
   or below the rated pressure range (SATURATED), or whose newest sample is too old (STALE) is invalid: NaN pressures,
   never contact. A missing cell is never read as zero pressure. A cell whose compensated pressure is above
   ``saturation_high_kpa`` (rail or not: with the usual negative ``b1`` the compensation falls as Padc rises, so the
   overload rail is Padc 0) is OVERLOADED: pressed harder than it can measure, which is the surest contact there is, so
   it stays valid with its pressure clipped at ``saturation_high_kpa`` (a lower bound) and reports contact;
4. baseline: the tare (median of N frames with the pads free) and, between contacts, a scalar Kalman filter per taxel
   that tracks slow drift of the baseline (random-walk state, process noise ``drift_kpa_per_sqrt_s**2`` per second,
   measurement noise ``measurement_noise_kpa**2``); the baseline is frozen while the taxel is in contact;
5. contact with hysteresis on ``delta_kpa = gain * (pressure - baseline)``: on above ``contact_on_kpa``, off below
   ``contact_off_kpa``.

Two implementations of exactly the same arithmetic: ``"vectorised"`` (numpy over all cells, the default) and ``"per_cell"``
(a Python loop with one ``filterpy`` KalmanFilter per taxel, kept as the reference the vectorised path is tested against and
as the benchmark's comparison).

Before any tare, a cell's baseline starts at its first valid sample; call :meth:`TaxelProcessor.tare` with the pads free.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.config import check_choice, check_int, check_positive
from hal.errors import ConfigError
from hal.layout import TaxelLayout
from hal.takktile import mpl115a2
from hal.takktile.calibration import Calibration
from hal.types import TactileFrame

log = logging.getLogger(__name__)


class CellStatus(IntEnum):
    """Why a cell of the last frame is (in)valid. Only OK cells carry pressures."""

    OK = 0
    MISSING = 1  # the cell did not answer in this cycle (NACK, lost CAN frame, absent from the bus)
    NO_COEFFICIENTS = 2  # its factory coefficients have not been read (yet)
    DEAD = 3  # implausible temperature (floating bus, 0x0000 / 0xFFFF) or counts stuck for stuck_frames frames
    SATURATED = 4  # Padc at the low converter rail, or the pressure below the rated range: a fault, not a reading
    STALE = 5  # the newest sample of this cell is older than stale_after_s
    OVERLOADED = 6  # pressed past the top of the range: valid, pressure clipped at saturation_high_kpa, in contact


@dataclass(frozen=True, kw_only=True)
class ProcessingConfig:
    """Tare, contact, drift, saturation, dead-cell and staleness settings of the array logic."""

    # frames whose per-taxel median is the baseline (hardware-facts: a 3F with TakkStrips used the median of 100 samples)
    tare_frames: int = 100
    # contact turns on when delta rises above this (about 8 Padc counts at 0.125 kPa per count, well above noise)
    contact_on_kpa: float = 1.0
    # and off when delta falls below this; the gap is the hysteresis that stops chatter at the threshold
    contact_off_kpa: float = 0.5
    # Kalman measurement noise (1 sigma) of one cell's compensated pressure: about 1.5 Padc counts
    measurement_noise_kpa: float = 0.2
    # Kalman process noise of the baseline random walk: how fast the baseline may drift (kPa per sqrt(second));
    # 0.02 gives a tracking time constant of about 1 s at 100 Hz, much slower than a grasp's press
    drift_kpa_per_sqrt_s: float = 0.02
    # MPL115A2 rated range 50..115 kPa: below low a cell is SATURATED (invalid); above high it is OVERLOADED (valid, clipped
    # at high, in contact: a cell under a firm grasp of a few newtons reads past the top of its range)
    saturation_low_kpa: float = mpl115a2.PRESSURE_MIN_KPA
    saturation_high_kpa: float = mpl115a2.PRESSURE_MAX_KPA
    # die temperatures outside the operating range mean the counts are garbage (floating bus, 0x0000, 0xFFFF): DEAD
    temperature_min_c: float = -40.0
    temperature_max_c: float = 105.0
    # identical Padc and Tadc for this many consecutive frames marks a cell DEAD (a live cell always shows ADC noise);
    # 0 disables the check (use 0 for noise-free simulated counts)
    stuck_frames: int = 200
    # a cell whose newest sample is older than this is STALE (only checked where the transport gives per-cell times)
    stale_after_s: float = 0.1
    # "vectorised" (numpy, default) or "per_cell" (filterpy per taxel; the reference implementation)
    implementation: str = "vectorised"

    def __post_init__(self) -> None:
        check_int("tare_frames", self.tare_frames, low=1)
        check_int("stuck_frames", self.stuck_frames, low=0)
        check_positive("contact_on_kpa", self.contact_on_kpa)
        check_positive("contact_off_kpa", self.contact_off_kpa, allow_zero=True)
        if self.contact_off_kpa > self.contact_on_kpa:
            raise ConfigError("contact_off_kpa", "must be <= contact_on_kpa (hysteresis)")
        check_positive("measurement_noise_kpa", self.measurement_noise_kpa)
        check_positive("drift_kpa_per_sqrt_s", self.drift_kpa_per_sqrt_s, allow_zero=True)
        check_positive("stale_after_s", self.stale_after_s)
        if not self.saturation_low_kpa < self.saturation_high_kpa:
            raise ConfigError("saturation_low_kpa", "must be below saturation_high_kpa")
        if not self.temperature_min_c < self.temperature_max_c:
            raise ConfigError("temperature_min_c", "must be below temperature_max_c")
        check_choice("implementation", self.implementation, ("vectorised", "per_cell"))


_NAN_COEFFICIENTS = mpl115a2.Coefficients(a0=math.nan, b1=math.nan, b2=math.nan, c12=math.nan)


class TaxelProcessor:
    """Turns raw counts of every taxel into :class:`~hal.types.TactileFrame` s (cells in layout order).

    ``coefficients`` holds one set per taxel in layout order; ``None`` marks a cell whose coefficients are unknown (it is
    invalid until :meth:`set_coefficients` gives them). Not thread-safe: one owner calls ``process`` (the reader thread).
    """

    def __init__(
        self,
        layout: TaxelLayout,
        coefficients: Sequence[mpl115a2.Coefficients | None],
        config: ProcessingConfig | None = None,
        *,
        calibration: Calibration | None = None,
    ) -> None:
        self.layout = layout
        self.config = config or ProcessingConfig()
        n = layout.n_taxels
        if len(coefficients) != n:
            raise ConfigError("coefficients", f"need one set per taxel ({n}), got {len(coefficients)}")
        self.calibration = calibration or Calibration.identity(n, layout_id=layout.layout_id)
        if self.calibration.n_taxels != n:
            raise ConfigError("calibration", f"has {self.calibration.n_taxels} taxels, the layout {n}")
        self._cells = [c if c is not None else _NAN_COEFFICIENTS for c in coefficients]
        self._known: list[mpl115a2.Coefficients | None] = list(coefficients)  # the last coefficients seen per taxel
        self._coeff = mpl115a2.stack_coefficients(self._cells)
        self._r = self.config.measurement_noise_kpa**2
        self._q = self.config.drift_kpa_per_sqrt_s**2
        self._kf: list[Any] | None = None  # filterpy filters of the per-cell implementation
        self.reset()
        if self.config.implementation == "per_cell":
            self._make_filters()  # import filterpy (and scipy) here, not in the first time-critical frame

    def _make_filters(self) -> list[Any]:
        from filterpy.kalman import KalmanFilter

        if self._kf is None:
            filters: list[Any] = []
            for _ in range(self.layout.n_taxels):
                kf = KalmanFilter(dim_x=1, dim_z=1)
                kf.F[:] = 1.0
                kf.H[:] = 1.0
                kf.R[:] = self._r
                filters.append(kf)
            self._kf = filters
        return self._kf

    # --- state ------------------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget baselines, contacts and history (as after construction)."""
        n = self.layout.n_taxels
        self._baseline = np.zeros(n)
        self._var = np.full(n, self._r)
        self._initialised = np.zeros(n, dtype=bool)
        self._contact = np.zeros(n, dtype=bool)
        self._tref = np.full(n, 25.0)
        self._tref_set = np.zeros(n, dtype=bool)
        self._stuck = np.zeros(n, dtype=np.int64)
        self._last_padc = np.zeros(n, dtype=np.uint16)
        self._last_tadc = np.zeros(n, dtype=np.uint16)
        self._last_present = np.zeros(n, dtype=bool)
        self._last_t: float | None = None
        self.status: NDArray[Any] = np.full(n, CellStatus.MISSING, dtype=np.uint8)
        self.tared = False
        self._kf = None

    @property
    def baseline_kpa(self) -> NDArray[np.float64]:
        """Current per-taxel baseline (NaN where none yet)."""
        return np.where(self._initialised, self._baseline, np.nan)

    @property
    def coefficients(self) -> list[mpl115a2.Coefficients | None]:
        return [None if math.isnan(float(c.a0)) else c for c in self._cells]

    def set_coefficients(self, index: int, coefficients: mpl115a2.Coefficients | None) -> None:
        """Give (or withdraw, with None) the coefficients of one taxel.

        Withdrawn, the taxel is invalid (NO_COEFFICIENTS) but keeps its baseline; given back unchanged (a bridge that
        restarted), it goes on with the same baseline and tare. Different coefficients mean a different cell: its
        baseline and history restart.
        """
        self._cells[index] = coefficients if coefficients is not None else _NAN_COEFFICIENTS
        self._coeff = mpl115a2.stack_coefficients(self._cells)
        if coefficients is not None and coefficients != self._known[index]:
            self._known[index] = coefficients
            self._initialised[index] = False
            self._contact[index] = False
            self._stuck[index] = 0
            self._tref_set[index] = False

    # --- tare -------------------------------------------------------------------------------------------------------
    def tare(self, frames: Sequence[TactileFrame]) -> NDArray[np.float64]:
        """Set each taxel's baseline to the median over ``frames`` (taken with nothing touching) of its valid samples.

        Uses the frames' raw counts and validity, so the result does not depend on the baseline they were processed with.
        Taxels with no valid sample keep their state. Returns the new baseline (NaN where none).
        """
        if not frames:
            raise ConfigError("tare", "needs at least one frame")
        padc = np.stack([f.padc for f in frames])
        tadc = np.stack([f.tadc for f in frames])
        valid = np.stack([f.valid for f in frames])
        return self.tare_raw(padc, tadc, valid)

    def tare_raw(self, padc: ArrayLike, tadc: ArrayLike, valid: ArrayLike) -> NDArray[np.float64]:
        """:meth:`tare` on raw arrays of shape [frames, taxels]."""
        pa = np.asarray(padc, dtype=np.float64)
        ta = np.asarray(tadc, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool)
        n = self.layout.n_taxels
        if pa.ndim != 2 or pa.shape[1] != n or ta.shape != pa.shape or ok.shape != pa.shape:
            raise ConfigError("tare", f"expected arrays of shape [frames, {n}], got {pa.shape}, {ta.shape}, {ok.shape}")
        p = mpl115a2.pressure_kpa(pa, ta, self._coeff) + self.calibration.offset_kpa
        t = mpl115a2.temperature_c(ta)
        with np.errstate(invalid="ignore"):
            ok = ok & ~(p > self.config.saturation_high_kpa)  # an overloaded cell is pressed: no tare
        p = np.where(ok, p, np.nan)
        t = np.where(ok, t, np.nan)
        counts = ok.sum(axis=0)
        have = counts > 0
        if np.any(have):
            base = np.nanmedian(p[:, have], axis=0)
            tref = np.nanmedian(t[:, have], axis=0)
            self._baseline[have] = base
            self._tref[have] = tref
            self._tref_set[have] = True
            # variance of a median of k samples is about pi/2 * r / k
            self._var[have] = (math.pi / 2.0) * self._r / counts[have]
            self._initialised[have] = True
            self._contact[have] = False
        few = have & (counts < max(1, pa.shape[0] // 2))
        if np.any(~have) or np.any(few):
            log.warning(
                "tare over %d frames: %d taxels had no valid sample, %d fewer than half",
                pa.shape[0], int(np.sum(~have)), int(np.sum(few)),
            )
        self.tared = True
        return self.baseline_kpa

    # --- processing -------------------------------------------------------------------------------------------------
    def process(
        self,
        padc: ArrayLike,
        tadc: ArrayLike,
        present: ArrayLike,
        *,
        timestamp_s: float,
        seq: int,
        dropped_before: int = 0,
        cell_timestamp_s: ArrayLike | None = None,
    ) -> TactileFrame:
        """One frame: raw counts of every taxel (layout order) and which answered -> the HAL tactile frame.

        ``cell_timestamp_s`` (optional) is when each cell was last sampled; cells older than ``stale_after_s`` are STALE.
        """
        n = self.layout.n_taxels
        pa = np.asarray(padc, dtype=np.uint16).reshape(-1)
        ta = np.asarray(tadc, dtype=np.uint16).reshape(-1)
        pr = np.asarray(present, dtype=bool).reshape(-1)
        if pa.shape != (n,) or ta.shape != (n,) or pr.shape != (n,):
            raise ConfigError("process", f"expected {n} cells, got {pa.shape}, {ta.shape}, {pr.shape}")
        dt = 0.0 if self._last_t is None else max(0.0, float(timestamp_s) - self._last_t)
        self._last_t = float(timestamp_s)
        stale = None
        if cell_timestamp_s is not None:
            ct = np.asarray(cell_timestamp_s, dtype=np.float64).reshape(-1)
            stale = (float(timestamp_s) - ct) > self.config.stale_after_s
        if self.config.implementation == "per_cell":
            out = self._process_per_cell(pa, ta, pr, dt, stale)
        else:
            out = self._process_vectorised(pa, ta, pr, dt, stale)
        pressure, delta, temp, contact, valid = out
        return TactileFrame(
            seq=int(seq), timestamp_s=float(timestamp_s), layout_id=self.layout.layout_id,
            padc=np.where(pr, pa, 0).astype(np.uint16), tadc=np.where(pr, ta, 0).astype(np.uint16),
            pressure_kpa=pressure.astype(np.float32), delta_kpa=delta.astype(np.float32),
            temperature_c=temp.astype(np.float32), contact=contact.copy(), valid=valid.copy(),
            dropped_before=int(dropped_before),
        )

    def _process_vectorised(
        self, pa: NDArray[np.uint16], ta: NDArray[np.uint16], pr: NDArray[np.bool_], dt: float,
        stale: NDArray[np.bool_] | None,
    ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any], NDArray[np.bool_], NDArray[np.bool_]]:
        cfg = self.config
        cal = self.calibration
        with np.errstate(invalid="ignore"):
            p_cell = mpl115a2.pressure_kpa(pa, ta, self._coeff)
        temp = mpl115a2.temperature_c(ta)
        status = np.full(pr.shape, CellStatus.OK, dtype=np.uint8)
        # stuck counts: identical counts to the previous frame while present in both
        p_off = p_cell + cal.offset_kpa
        over = p_off > cfg.saturation_high_kpa
        # (an overloaded cell held at a rail repeats its counts by nature: that is an overload, not a stuck converter)
        same = pr & self._last_present & (pa == self._last_padc) & (ta == self._last_tadc) & ~over
        self._stuck = np.where(same, self._stuck + 1, 0)
        self._last_padc, self._last_tadc, self._last_present = pa.copy(), ta.copy(), pr.copy()
        dead = (temp < cfg.temperature_min_c) | (temp > cfg.temperature_max_c)
        if cfg.stuck_frames > 0:
            dead |= self._stuck >= cfg.stuck_frames
        sat = ~over & ((pa == 0) | (pa >= mpl115a2.ADC_MAX) | ~(p_off >= cfg.saturation_low_kpa))
        p_off = np.where(over, cfg.saturation_high_kpa, p_off)
        no_coeff = ~np.isfinite(self._coeff.a0)
        # the order sets which reason is reported when several apply
        status[over] = CellStatus.OVERLOADED
        status[sat] = CellStatus.SATURATED
        if stale is not None:
            status[stale] = CellStatus.STALE
        status[dead] = CellStatus.DEAD
        status[no_coeff] = CellStatus.NO_COEFFICIENTS
        status[~pr] = CellStatus.MISSING
        valid = (status == CellStatus.OK) | (status == CellStatus.OVERLOADED)
        self.status = status
        # temperature reference: set at the first valid sample (or at tare)
        new_ref = valid & ~self._tref_set
        self._tref[new_ref] = temp[new_ref]
        self._tref_set |= new_ref
        z = p_off - cal.temp_coeff_kpa_per_c * (temp - self._tref)
        # Kalman predict for every tracked cell
        self._var = self._var + self._q * dt
        first = valid & ~self._initialised
        self._baseline[first] = z[first]
        self._var[first] = self._r
        self._initialised |= first
        delta = cal.gain * (z - self._baseline)
        contact = valid & np.where(self._contact, delta > cfg.contact_off_kpa, delta > cfg.contact_on_kpa)
        self._contact = contact
        upd = valid & ~first & ~contact
        gain_k = self._var / (self._var + self._r)
        self._baseline = np.where(upd, self._baseline + gain_k * (z - self._baseline), self._baseline)
        self._var = np.where(upd, (1.0 - gain_k) * self._var, self._var)
        temp_out = np.where(pr & ~dead, temp, np.nan)
        return np.where(valid, z, np.nan), np.where(valid, delta, np.nan), temp_out, contact, valid

    def _process_per_cell(
        self, pa: NDArray[np.uint16], ta: NDArray[np.uint16], pr: NDArray[np.bool_], dt: float,
        stale: NDArray[np.bool_] | None,
    ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any], NDArray[np.bool_], NDArray[np.bool_]]:
        cfg = self.config
        cal = self.calibration
        n = self.layout.n_taxels
        filters = self._make_filters()
        pressure = np.full(n, np.nan)
        delta = np.full(n, np.nan)
        temp_out = np.full(n, np.nan)
        contact = np.zeros(n, dtype=bool)
        valid = np.zeros(n, dtype=bool)
        status = np.zeros(n, dtype=np.uint8)
        for i in range(n):
            c = self._cells[i]
            p_i, t_i, present = int(pa[i]), int(ta[i]), bool(pr[i])
            has_coeff = math.isfinite(float(c.a0))
            p_off = (mpl115a2.pressure_kpa(p_i, t_i, c) if has_coeff else math.nan) + float(cal.offset_kpa[i])
            over = p_off > cfg.saturation_high_kpa
            same = (present and bool(self._last_present[i]) and p_i == self._last_padc[i] and t_i == self._last_tadc[i]
                    and not over)
            self._stuck[i] = self._stuck[i] + 1 if same else 0
            self._last_padc[i], self._last_tadc[i], self._last_present[i] = p_i, t_i, present
            temp = mpl115a2.temperature_c(t_i)
            dead = not (cfg.temperature_min_c <= temp <= cfg.temperature_max_c) or (
                cfg.stuck_frames > 0 and self._stuck[i] >= cfg.stuck_frames
            )
            if not present:
                st = CellStatus.MISSING
            elif not has_coeff:
                st = CellStatus.NO_COEFFICIENTS
            elif dead:
                st = CellStatus.DEAD
            elif stale is not None and stale[i]:
                st = CellStatus.STALE
            elif over:
                st = CellStatus.OVERLOADED
                p_off = cfg.saturation_high_kpa
            elif p_i == 0 or p_i >= mpl115a2.ADC_MAX or not cfg.saturation_low_kpa <= p_off:
                st = CellStatus.SATURATED
            else:
                st = CellStatus.OK
            status[i] = st
            if present and not dead:
                temp_out[i] = temp
            kf = filters[i]
            kf.x[0, 0] = self._baseline[i]
            kf.P[0, 0] = self._var[i]
            kf.Q[0, 0] = self._q * dt
            kf.predict()
            if st not in (CellStatus.OK, CellStatus.OVERLOADED):
                self._contact[i] = False
                self._baseline[i], self._var[i] = float(kf.x[0, 0]), float(kf.P[0, 0])
                continue
            if not self._tref_set[i]:
                self._tref[i] = temp
                self._tref_set[i] = True
            z = p_off - float(cal.temp_coeff_kpa_per_c[i]) * (temp - float(self._tref[i]))
            if not self._initialised[i]:
                kf.x[0, 0] = z
                kf.P[0, 0] = self._r
                self._initialised[i] = True
                first = True
            else:
                first = False
            d = float(cal.gain[i]) * (z - float(kf.x[0, 0]))
            on = d > (cfg.contact_off_kpa if self._contact[i] else cfg.contact_on_kpa)
            self._contact[i] = on
            if not first and not on:
                kf.update(z)
            self._baseline[i], self._var[i] = float(kf.x[0, 0]), float(kf.P[0, 0])
            pressure[i], delta[i], contact[i], valid[i] = z, d, on, True
        self.status = status
        return pressure, delta, temp_out, contact, valid
