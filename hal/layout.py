"""The taxel layout: which TakkStrip sits on which phalanx, in which order, on which reader channel.

Sim and real both read this file, so the simulated taxels have the same count, order and places as the real ones.
Each layout file names the gripper URDF that carries its taxel frames (``urdf``; ``scripts/gen_gripper_urdf.py`` writes one per
layout file in ``hal/description``). Several layouts ship (:func:`layout_files`); a dataset or a model keeps the ``layout_id``
it was recorded with, and :func:`find_layout` loads that layout again by its id.
Frame arrays (:class:`hal.types.TactileFrame`) are indexed in ``TaxelLayout.taxels`` order, which is strip by strip in the
file's order and, within a strip, cell 0 (phalanx base) to the last cell (tip). A taxel's ``name`` is its frame (link) in the
gripper URDF; ``bus_index`` and ``cell`` are what the reader uses (I2C select address ``(bus_index << 3) + cell``, CAN channel).
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.geometry import make_pose, rpy_to_matrix

DEFAULT_LAYOUT = "takktile_3f_wide.json"
MAX_CELLS_PER_STRIP = 6  # the TakkStrip ATtiny addresses cells 0..5; index 6 is the all-call
PHALANGES = ("proximal", "medial", "distal")
# strips whose select addresses (strip << 3) + cell cannot be used on an I2C bus: 12 spans 0x60-0x67, which holds the
# MPL115A2 cells' own address 0x60; 15 spans 0x78-0x7F, reserved by the I2C specification (10-bit addressing)
UNUSABLE_STRIPS = {12: "its select addresses 0x60-0x67 include the cells' own I2C address 0x60",
                   15: "its select addresses 0x78-0x7F are reserved by the I2C specification"}


@dataclass(frozen=True, kw_only=True)
class Strip:
    name: str
    finger: str  # "A", "B" or "C"
    phalanx: str  # "proximal", "medial" or "distal"
    link: str  # URDF link the strip is glued to
    bus_index: int  # strip number on the bus (I2C select address high bits, CAN bridge strip id)
    cells: int
    # where the strip lies on its pad (the URDF generator places the cells; older layout files omit both): the cells' line
    # this far from the pad's centreline across the pad width (link +z), so strips side by side cover the full width...
    across_m: float = 0.0
    # ...and cell 0 this far along the phalanx from its base (None: the cells centred on the phalanx's length)
    first_cell_m: float | None = None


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
            if isinstance(s.across_m, bool) or not isinstance(s.across_m, (int, float)) or abs(s.across_m) > 0.05:
                raise ConfigError(f"{source}.strips.{s.name}.across_m", f"must be a number of metres within 0.05, got {s.across_m!r}")
            if s.first_cell_m is not None and (isinstance(s.first_cell_m, bool) or not isinstance(s.first_cell_m, (int, float))
                                               or not 0.0 <= s.first_cell_m <= 0.2):
                raise ConfigError(f"{source}.strips.{s.name}.first_cell_m", f"must be null or metres in [0, 0.2], got {s.first_cell_m!r}")
            if s.bus_index in seen or not 0 <= s.bus_index <= 15:
                raise ConfigError(f"{source}.strips.{s.name}.bus_index", "must be unique and in 0..15")
            if s.bus_index in UNUSABLE_STRIPS:
                raise ConfigError(f"{source}.strips.{s.name}.bus_index", f"strip {s.bus_index} cannot be used: "
                                  f"{UNUSABLE_STRIPS[s.bus_index]}", hint="use 0..11, 13 or 14 (14 strips on one bus)")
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


def taxel_frames(layout: TaxelLayout) -> tuple[tuple[str, ...], NDArray[np.float64]]:
    """(link of each taxel, (N, 4, 4) T_link_taxel) in layout order, read from the layout's own URDF (its fixed taxel joints).

    Lets a reader place the taxels of any shipped layout on a hand built from another layout's URDF: the links, joints and
    collision boxes are the same in every generated URDF, only the massless taxel frames differ."""
    path = description_path(layout.urdf)
    if not path.is_file():
        raise ConfigError("layout.urdf", f"layout {layout.layout_id} names {layout.urdf}, which is not in hal/description",
                          hint="run scripts/gen_gripper_urdf.py")
    joints: dict[str, tuple[str, NDArray[np.float64]]] = {}
    for j in ET.parse(path).getroot().iter("joint"):
        parent, child, origin = j.find("parent"), j.find("child"), j.find("origin")
        if parent is None or child is None:
            continue
        xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
        rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
        joints[str(child.get("link"))] = (str(parent.get("link")), make_pose(rpy_to_matrix(*rpy), xyz))
    links, poses = [], []
    for t in layout.taxels:
        if t.name not in joints or joints[t.name][0] != t.link:
            raise ConfigError("layout.urdf", f"{path.name} has no frame {t.name} on {t.link} (layout {layout.layout_id})",
                              hint="run scripts/gen_gripper_urdf.py")
        links.append(t.link)
        poses.append(joints[t.name][1])
    return tuple(links), np.stack(poses)


def layout_files() -> list[Path]:
    """Every taxel layout shipped in ``hal/description`` (the JSON files that carry a ``layout_id``)."""
    folder = description_path(DEFAULT_LAYOUT).parent
    out = []
    for p in sorted(folder.glob("*.json")):
        try:
            if "layout_id" in json.loads(p.read_text()):
                out.append(p)
        except json.JSONDecodeError:
            continue
    return out


def find_layout(layout_id: str) -> TaxelLayout:
    """The shipped layout with this id (a dataset's or a model's ``layout_id``: old recordings keep their layout)."""
    for p in layout_files():
        layout = load_layout(p)
        if layout.layout_id == layout_id:
            return layout
    known = [load_layout(p).layout_id for p in layout_files()]
    raise ConfigError("layout_id", f"no shipped taxel layout has the id {layout_id!r}", hint=f"shipped layouts: {known}")


def load_layout(path: str | Path | None = None) -> TaxelLayout:
    """Load a layout file; ``None`` loads the shipped default (``DEFAULT_LAYOUT``: 60 taxels across the pads, see the
    JSON's description). A bare file name
    that is not a file here names a layout shipped in ``hal/description`` (``"takktile_3f_medial.json"``)."""
    p = description_path(DEFAULT_LAYOUT) if path is None else Path(path)
    if path is not None and not p.is_file() and p.name == str(path) and description_path(p.name).is_file():
        p = description_path(p.name)
    if not p.is_file():
        raise ConfigError("layout", f"taxel layout file not found: {p}", hint="pass the path of a layout JSON")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError("layout", f"{p} is not valid JSON: {exc}") from exc
    return TaxelLayout.from_dict(data, source=str(p.name))
