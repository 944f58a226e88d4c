"""Pure codec of the NXP (Freescale) MPL115A2 barometer, the cell of every TakkTile taxel. No I/O here.

Register map and arithmetic follow the NXP MPL115A2 datasheet as summarised in ``hardware-facts.md``:

- registers 0x00-0x01 Padc, 0x02-0x03 Tadc: 10-bit **unsigned** values, left-aligned in a big-endian 16-bit word
  (``word >> 6``). Some open readers treat them as signed or take ``abs()``; that is wrong.
- registers 0x04-0x0B: the coefficients a0, b1, b2, c12, big-endian 16-bit two's complement:
  a0 = word / 8 (12 integer + 3 fractional bits), b1 = word / 8192 (2 + 13), b2 = word / 16384 (1 + 14),
  c12 = (word >> 2) / 4194304 (a 14-bit signed value held in the top 14 bits, 13 fractional bits + 9 zero pad bits).
- Pcomp = a0 + (b1 + c12 * Tadc) * Padc + b2 * Tadc; pressure kPa = Pcomp * 65 / 1023 + 50;
  temperature C = 25 + (Tadc - 498) / -5.35.

Every numeric function is vectorised: scalars or numpy arrays (one element per cell), and :class:`Coefficients` may hold
arrays too (see :func:`stack_coefficients`). The inverse functions (``padc_for_pressure``, ``tadc_for_temperature``,
``encode_*``) exist for the simulated taxels and the emulators, which must produce the counts a real cell would.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.errors import DeviceOperationError

# --- wire constants (datasheet) ---------------------------------------------------------------------------------------
I2C_ADDRESS = 0x60  # 7-bit, fixed on every cell: cells are multiplexed by the TakkStrip's ATtiny
REG_PADC = 0x00
REG_TADC = 0x02
REG_A0 = 0x04
REG_B1 = 0x06
REG_B2 = 0x08
REG_C12 = 0x0A
REG_CONVERT = 0x12  # write 0x12 then a byte to start a pressure + temperature conversion
CONVERT_VALUE = 0x01  # the TakkTile firmware writes 0x01 (the datasheet shows 0x00; both start a conversion)
DATA_LENGTH = 4  # Padc + Tadc bytes read from REG_PADC
COEFFICIENT_LENGTH = 8  # a0, b1, b2, c12 bytes read from REG_A0
ADC_MAX = 1023  # 10-bit converter
CONVERSION_TIME_S = 0.0016  # 1 to 1.6 ms typical (datasheet); one source gives 3 ms maximum
PRESSURE_MIN_KPA = 50.0  # rated range of the compensated output
PRESSURE_MAX_KPA = 115.0
TEMPERATURE_TADC_AT_25C = 498.0
TEMPERATURE_COUNTS_PER_C = -5.35

_A0_SCALE = 8.0
_B1_SCALE = 8192.0
_B2_SCALE = 16384.0
_C12_SCALE = 4194304.0


class CodecError(DeviceOperationError, ValueError):
    """Bytes that cannot be an MPL115A2 answer (wrong length)."""


@dataclass(frozen=True)
class Coefficients:
    """Factory calibration coefficients of one cell (floats) or of many cells (equal-length arrays, one per cell)."""

    a0: Any  # float | NDArray[np.float64]
    b1: Any
    b2: Any
    c12: Any

    def __len__(self) -> int:
        return int(np.size(self.a0))

    def cell(self, i: int) -> Coefficients:
        """The coefficients of cell ``i`` of a stacked set."""
        return Coefficients(
            a0=float(np.asarray(self.a0).reshape(-1)[i]), b1=float(np.asarray(self.b1).reshape(-1)[i]),
            b2=float(np.asarray(self.b2).reshape(-1)[i]), c12=float(np.asarray(self.c12).reshape(-1)[i]),
        )

    def to_dict(self) -> dict[str, Any]:
        def plain(v: Any) -> Any:
            a = np.asarray(v, dtype=np.float64)
            return float(a) if a.ndim == 0 else a.tolist()

        return {"a0": plain(self.a0), "b1": plain(self.b1), "b2": plain(self.b2), "c12": plain(self.c12)}


def _s16(hi: int, lo: int) -> int:
    word = (hi << 8) | lo
    return word - 0x10000 if word & 0x8000 else word


def decode_coefficients(raw: bytes | bytearray | Sequence[int]) -> Coefficients:
    """The 8 coefficient bytes (registers 0x04..0x0B, in order) -> a0, b1, b2, c12 (signed, scaled)."""
    b = bytes(raw)
    if len(b) != COEFFICIENT_LENGTH:
        raise CodecError(f"MPL115A2 coefficients are {COEFFICIENT_LENGTH} bytes, got {len(b)}")
    a0 = _s16(b[0], b[1]) / _A0_SCALE
    b1 = _s16(b[2], b[3]) / _B1_SCALE
    b2 = _s16(b[4], b[5]) / _B2_SCALE
    c12 = (_s16(b[6], b[7]) >> 2) / _C12_SCALE  # arithmetic shift keeps the sign of the 14-bit value
    return Coefficients(a0=a0, b1=b1, b2=b2, c12=c12)


def _word(value: float, scale: float, name: str, shift: int = 0) -> int:
    q = int(round(value * scale))
    lo, hi = -(1 << (15 - shift)), (1 << (15 - shift)) - 1
    if not lo <= q <= hi:
        raise CodecError(f"coefficient {name}={value!r} does not fit its fixed-point register")
    return (q << shift) & 0xFFFF


def encode_coefficients(c: Coefficients) -> bytes:
    """Inverse of :func:`decode_coefficients` for one cell (values are rounded to the register's fixed point)."""
    words = (
        _word(float(c.a0), _A0_SCALE, "a0"),
        _word(float(c.b1), _B1_SCALE, "b1"),
        _word(float(c.b2), _B2_SCALE, "b2"),
        _word(float(c.c12), _C12_SCALE, "c12", shift=2),
    )
    return b"".join(w.to_bytes(2, "big") for w in words)


def quantize_coefficients(c: Coefficients) -> Coefficients:
    """The coefficients a real cell could hold (each rounded to its register's fixed point)."""
    return decode_coefficients(encode_coefficients(c))


def decode_data(raw4: bytes | bytearray | Sequence[int]) -> tuple[int, int]:
    """The 4 data bytes (registers 0x00..0x03) -> (Padc, Tadc), 10-bit unsigned counts."""
    b = bytes(raw4)
    if len(b) != DATA_LENGTH:
        raise CodecError(f"MPL115A2 data is {DATA_LENGTH} bytes, got {len(b)}")
    return ((b[0] << 8) | b[1]) >> 6, ((b[2] << 8) | b[3]) >> 6


def decode_data_many(raw: bytes | bytearray, n_cells: int) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
    """``n_cells`` consecutive 4-byte data blocks -> (Padc[N], Tadc[N]) as uint16 (vectorised :func:`decode_data`)."""
    if len(raw) != DATA_LENGTH * n_cells:
        raise CodecError(f"expected {DATA_LENGTH * n_cells} bytes for {n_cells} cells, got {len(raw)}")
    words = np.frombuffer(bytes(raw), dtype=">u2").reshape(n_cells, 2) >> 6
    return words[:, 0].astype(np.uint16), words[:, 1].astype(np.uint16)


def encode_data(padc: int, tadc: int) -> bytes:
    """Inverse of :func:`decode_data`: left-aligned 10-bit counts, low 6 bits zero (what the chip returns)."""
    for name, v in (("padc", padc), ("tadc", tadc)):
        if not 0 <= int(v) <= ADC_MAX:
            raise CodecError(f"{name}={v!r} is not a 10-bit count")
    return ((int(padc) << 6) & 0xFFFF).to_bytes(2, "big") + ((int(tadc) << 6) & 0xFFFF).to_bytes(2, "big")


def pcomp(padc: ArrayLike, tadc: ArrayLike, coefficients: Coefficients) -> Any:
    """Compensated pressure in the datasheet's 0..1023 scale (Pcomp)."""
    p = np.asarray(padc, dtype=np.float64)
    t = np.asarray(tadc, dtype=np.float64)
    c = coefficients
    return c.a0 + (c.b1 + c.c12 * t) * p + c.b2 * t


def pressure_kpa(padc: ArrayLike, tadc: ArrayLike, coefficients: Coefficients) -> Any:
    """Compensated absolute pressure in kPa (float for scalars, float64 array otherwise)."""
    out = pcomp(padc, tadc, coefficients) * (65.0 / 1023.0) + 50.0
    return float(out) if np.ndim(out) == 0 else out


def temperature_c(tadc: ArrayLike) -> Any:
    """Die temperature in degrees Celsius from Tadc (about -5.35 counts per degree, 498 at 25 C)."""
    out = 25.0 + (np.asarray(tadc, dtype=np.float64) - TEMPERATURE_TADC_AT_25C) / TEMPERATURE_COUNTS_PER_C
    return float(out) if np.ndim(out) == 0 else out


def tadc_for_temperature(temp_c: ArrayLike) -> Any:
    """Inverse of :func:`temperature_c`: Tadc counts (rounded, clipped to 0..1023; uint16, or int for scalars)."""
    t = TEMPERATURE_TADC_AT_25C + (np.asarray(temp_c, dtype=np.float64) - 25.0) * TEMPERATURE_COUNTS_PER_C
    out = np.clip(np.rint(t), 0, ADC_MAX).astype(np.uint16)
    return int(out) if out.ndim == 0 else out


def padc_for_pressure(kpa: ArrayLike, tadc: ArrayLike, coefficients: Coefficients) -> Any:
    """Inverse of :func:`pressure_kpa`: the Padc count a cell reports at ``kpa`` (rounded, clipped to 0..1023).

    Returns uint16 counts (an int for scalar inputs). Pressures beyond what the converter can represent clip at the rails,
    as a real cell does.
    """
    t = np.asarray(tadc, dtype=np.float64)
    c = coefficients
    target_pcomp = (np.asarray(kpa, dtype=np.float64) - 50.0) * (1023.0 / 65.0)
    slope = c.b1 + c.c12 * t
    p = (target_pcomp - c.a0 - c.b2 * t) / slope
    out = np.clip(np.rint(p), 0, ADC_MAX).astype(np.uint16)
    return int(out) if out.ndim == 0 else out


def stack_coefficients(cells: Sequence[Coefficients]) -> Coefficients:
    """Per-cell coefficient sets -> one :class:`Coefficients` of float64 arrays (for the vectorised functions)."""
    return Coefficients(
        a0=np.array([float(c.a0) for c in cells], dtype=np.float64),
        b1=np.array([float(c.b1) for c in cells], dtype=np.float64),
        b2=np.array([float(c.b2) for c in cells], dtype=np.float64),
        c12=np.array([float(c.c12) for c in cells], dtype=np.float64),
    )


# Datasheet example (exact register words 0x3ECE, 0xB3F9, 0xC517, 0x33C8): 2009.75, -2.37585, -0.92047, 0.000790.
DATASHEET_COEFFICIENT_BYTES = bytes.fromhex("3ECEB3F9C51733C8")
DATASHEET_COEFFICIENTS = decode_coefficients(DATASHEET_COEFFICIENT_BYTES)
DATASHEET_DATA_BYTES = bytes.fromhex("66807EC0")  # Padc 410, Tadc 507 -> Pcomp 733.19, 96.59 kPa


def make_cell_coefficients(n_cells: int, *, seed: int = 0) -> list[Coefficients]:
    """``n_cells`` realistic, register-exact coefficient sets drawn around the datasheet example.

    Each set is checked to map the whole rated range (50..115 kPa) over 10..45 C inside the converter's 0..1023 counts,
    as a working cell's factory calibration does. The same seed gives the same sets (sim, emulators and tests agree).
    """
    rng = np.random.default_rng(seed)
    d = DATASHEET_COEFFICIENTS
    out: list[Coefficients] = []
    tadc = np.array([tadc_for_temperature(10.0), tadc_for_temperature(45.0)], dtype=np.float64)
    while len(out) < n_cells:
        cand = quantize_coefficients(
            Coefficients(
                a0=d.a0 * (1.0 + rng.normal(0.0, 0.01)),
                b1=d.b1 * (1.0 + rng.normal(0.0, 0.02)),
                b2=d.b2 * (1.0 + rng.normal(0.0, 0.03)),
                c12=d.c12 * (1.0 + rng.normal(0.0, 0.05)),
            )
        )
        slope = cand.b1 + cand.c12 * tadc
        ok = True
        for kpa in (PRESSURE_MIN_KPA, PRESSURE_MAX_KPA):
            target = (kpa - 50.0) * 1023.0 / 65.0
            p = (target - cand.a0 - cand.b2 * tadc) / slope
            ok = ok and bool(np.all((p > 8) & (p < ADC_MAX - 8)))
        if ok:
            out.append(cand)
    return out
