"""The taxel layout: which TakkStrip sits on which phalanx, in which order, on which reader channel.

Sim and real both read this file, so the simulated taxels have the same count, order and places as the real ones.
Frame arrays (:class:`hal.types.TactileFrame`) are indexed in ``TaxelLayout.taxels`` order, which is strip by strip in the
file's order and, within a strip, cell 0 (phalanx base) to the last cell (tip). A taxel's ``name`` is its frame (link) in the
gripper URDF; ``bus_index`` and ``cell`` are what the reader uses (I2C select address ``(bus_index << 3) + cell``, CAN channel).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from hal.errors import ConfigError

DEFAULT_LAYOUT = "takktile_3f_default.json"
MAX_CELLS_PER_STRIP = 6  # the TakkStrip ATtiny addresses cells 0..5; index 6 is the all-call
PHALANGES = ("proximal", "medial", "distal")


@dataclass(frozen=True, kw_only=True)
class Strip:
    name: str
    finger: str  # "A", "B" or "C"
    phalanx: str  # "proximal", "medial" or "distal"
    link: str  # URDF link the strip is glued to
    bus_index: int  # strip number on the bus (I2C select address high bits, CAN bridge strip id)
    cells: int


@dataclass(frozen=True, kw_only=True)
class Taxel:
    index: int  # position in frame arrays
    name: str  # URDF frame of the taxel: origin on the pad surface, z axis = sensor normal
    strip: str
    finger: str
    phalanx: str
    link: str
    bus_index: int
    cell: int

    @property
    def i2c_select_address(self) -> int:
        """7-bit smbus address whose quick-write enables this cell on a TakkStrip."""
        return (self.bus_index << 3) + self.cell


def taxel_frame_name(strip: str, cell: int) -> str:
    return f"taxel_{strip}_{cell}"


@dataclass(frozen=True, kw_only=True)
class TaxelLayout:
    layout_id: str
    description: str
    urdf: str
    cell_pitch_m: float
    strips: tuple[Strip, ...]
    taxels: tuple[Taxel, ...]

    @property
    def n_taxels(self) -> int:
        return len(self.taxels)

    def names(self) -> list[str]:
        return [t.name for t in self.taxels]

    def index_of(self, bus_index: int, cell: int) -> int:
        for t in self.taxels:
            if t.bus_index == bus_index and t.cell == cell:
                return t.index
        raise KeyError(f"layout {self.layout_id} has no cell {cell} on strip {bus_index}")

    @classmethod
    def from_dict(cls, d: dict[str, object], *, source: str = "layout") -> TaxelLayout:
        try:
            strips_raw = d["strips"]
            assert isinstance(strips_raw, list)
            strips = tuple(Strip(**s) for s in strips_raw)
            pitch = float(d["cell_pitch_m"])  # type: ignore[arg-type]
            layout_id = str(d["layout_id"])
        except (KeyError, TypeError, AssertionError, ValueError) as exc:
            raise ConfigError(source, f"malformed taxel layout: {exc}") from exc
        seen: set[int] = set()
        taxels: list[Taxel] = []
        for s in strips:
            if s.finger not in ("A", "B", "C"):
                raise ConfigError(f"{source}.strips.{s.name}.finger", f"must be A, B or C, got {s.finger!r}")
            if s.phalanx not in PHALANGES:
                raise ConfigError(f"{source}.strips.{s.name}.phalanx", f"must be one of {PHALANGES}")
            if not 1 <= s.cells <= MAX_CELLS_PER_STRIP:
                raise ConfigError(f"{source}.strips.{s.name}.cells", f"must be 1..{MAX_CELLS_PER_STRIP}")
            if s.bus_index in seen or not 0 <= s.bus_index <= 15:
                raise ConfigError(f"{source}.strips.{s.name}.bus_index", "must be unique and in 0..15")
            seen.add(s.bus_index)
            for c in range(s.cells):
                taxels.append(
                    Taxel(
                        index=len(taxels), name=taxel_frame_name(s.name, c), strip=s.name, finger=s.finger,
                        phalanx=s.phalanx, link=s.link, bus_index=s.bus_index, cell=c,
                    )
                )
        return cls(
            layout_id=layout_id, description=str(d.get("description", "")), urdf=str(d.get("urdf", "robotiq_3f.urdf")),
            cell_pitch_m=pitch, strips=strips, taxels=tuple(taxels),
        )


def description_path(name: str) -> Path:
    """Path of a file shipped in ``hal/description`` (URDF, layouts)."""
    return Path(str(resources.files("hal.description").joinpath(name)))


def load_layout(path: str | Path | None = None) -> TaxelLayout:
    """Load a layout file; ``None`` loads the shipped default (30 taxels, see the JSON's description)."""
    p = description_path(DEFAULT_LAYOUT) if path is None else Path(path)
    if not p.is_file():
        raise ConfigError("layout", f"taxel layout file not found: {p}", hint="pass the path of a layout JSON")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError("layout", f"{p} is not valid JSON: {exc}") from exc
    return TaxelLayout.from_dict(data, source=str(p.name))
