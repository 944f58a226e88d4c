"""Writes the test objects of this folder (run once; the files are committed, nothing is generated or downloaded at test time).

    .venv/bin/python tests/data/objects/make_objects.py

- ``mug.obj``: a revolved, hollow cup (not convex: CoACD decomposes it) and a three-bar handle; per-face labels
  (``mug.labels.json``): rim faces incompatible with pour, handle faces with handover.
- ``bottle.obj``: sub-meshes ``body``, ``neck`` and ``cap``; per-part labels (``bottle.labels.json``).
- ``can.urdf``: two visual meshes in millimetres (``meshes/can_body.obj``, ``meshes/can_top.obj``, URDF scale 0.001), a
  low-poly collision mesh (``meshes/can_collision.stl``), an origin offset and an <inertial>; per-part labels.
- ``box_mm.stl``: a box in millimetres (``objects.json`` gives it scale 0.001); no labels file: carry only.
- ``crate.obj``: a 25 cm cube, too large for the pinch (rejected with that reason).
- ``bead.glb``: an 8 mm ball, too small for the pinch (rejected).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from hal.sim.mesh_objects import _concat, _load_pieces  # noqa: E402  (label faces in the loader's own order)
from hal.tasks import TASKS  # noqa: E402


def write_obj(path: Path, pieces: list[tuple[str, trimesh.Trimesh]]) -> None:
    lines = ["# vtgrasp test object (tests/data/objects/make_objects.py)"]
    off = 1
    for name, m in pieces:
        lines.append(f"o {name}")
        lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in m.vertices]
        lines += [f"f {i + off} {j + off} {k + off}" for i, j, k in m.faces]
        off += len(m.vertices)
    path.write_text("\n".join(lines) + "\n")


def box(extents: list[float], centre: list[float]) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def cylinder(r: float, z0: float, z1: float, sections: int = 24) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=r, height=z1 - z0, sections=sections)
    m.apply_translation([0, 0, (z0 + z1) / 2])
    return m


def labels(row: dict[str, bool]) -> dict[str, bool]:
    return {t: bool(row.get(t, t != "open")) for t in TASKS}


def mug() -> None:
    R, H, t = 0.04, 0.095, 0.005
    rim = 0.015  # the walls get a vertex ring this far below the top: the rim's faces are faces of their own
    profile = np.array([[0.0, 0.0], [R, 0.0], [R, H - rim], [R, H], [R - t, H], [R - t, H - rim], [R - t, t], [0.0, t]])
    cup = trimesh.creation.revolve(profile, sections=28)
    assert cup.is_watertight and cup.volume > 0, "the cup must be a closed solid"
    hw, reach, zl, zh = 0.006, 0.03, 0.025, 0.075
    handle = [box([reach + 2 * hw, 2 * hw, 2 * hw], [R + reach / 2 - 0.002, 0, z]) for z in (zl, zh)]
    handle.append(box([2 * hw, 2 * hw, zh - zl + 2 * hw], [R + reach, 0, (zl + zh) / 2]))
    path = HERE / "mug.obj"
    write_obj(path, [("cup", cup), *[("handle", h) for h in handle]])
    pieces = _load_pieces(path, np.eye(4), np.ones(3))
    v, f, owner = _concat(pieces)
    c = v[f].mean(axis=1)
    is_handle = np.array([pieces[k].name == "handle" for k in owner])
    is_rim = ~is_handle & (c[:, 2] > H - rim)
    faces = {"carry": [1] * len(f), "pour": [int(not r) for r in is_rim], "handover": [int(not h) for h in is_handle],
             "open": [0] * len(f)}
    (HERE / "mug.labels.json").write_text(json.dumps({"faces": faces}, separators=(",", ":")) + "\n")


def bottle() -> None:
    body = cylinder(0.033, 0.0, 0.15)
    neck = cylinder(0.013, 0.15, 0.19)
    cap = cylinder(0.015, 0.19, 0.21)
    write_obj(HERE / "bottle.obj", [("body", body), ("neck", neck), ("cap", cap)])
    doc = {"parts": {"body": labels({}), "neck": labels({"pour": False}), "cap": labels({"pour": False, "open": True})}}
    (HERE / "bottle.labels.json").write_text(json.dumps(doc, indent=1) + "\n")


def can() -> None:
    mm = 1000.0
    body = cylinder(0.033 * mm, 0.0, 0.110 * mm, sections=32)
    top = cylinder(0.032 * mm, 0.110 * mm, 0.118 * mm, sections=32)
    write_obj(HERE / "meshes" / "can_body.obj", [("body", body)])
    write_obj(HERE / "meshes" / "can_top.obj", [("top", top)])
    cylinder(0.033 * mm, 0.0, 0.118 * mm, sections=12).export(HERE / "meshes" / "can_collision.stl")
    # the meshes' origin is the can's base centre; the URDF's link frame sits 2 cm above it (origin offsets are honoured)
    urdf = """<?xml version="1.0"?>
<robot name="can">
  <link name="can">
    <inertial>
      <origin xyz="0 0 0.039" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00045" ixy="0" ixz="0" iyy="0.00045" iyz="0" izz="0.00019"/>
    </inertial>
    <visual name="body">
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/can_body.obj" scale="0.001 0.001 0.001"/></geometry>
    </visual>
    <visual name="top">
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/can_top.obj" scale="0.001 0.001 0.001"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/can_collision.stl" scale="0.001 0.001 0.001"/></geometry>
    </collision>
  </link>
</robot>
"""
    (HERE / "can.urdf").write_text(urdf)
    doc = {"parts": {"body": labels({}), "top": labels({"pour": False, "open": True})}}
    (HERE / "can.labels.json").write_text(json.dumps(doc, indent=1) + "\n")


def main() -> None:
    (HERE / "meshes").mkdir(exist_ok=True)
    mug()
    bottle()
    can()
    box([60.0, 40.0, 100.0], [0, 0, 50.0]).export(HERE / "box_mm.stl")
    write_obj(HERE / "crate.obj", [("crate", box([0.25, 0.25, 0.25], [0, 0, 0.125]))])
    bead = trimesh.creation.icosphere(subdivisions=1, radius=0.004)
    bead.apply_translation([0, 0, 0.004])
    bead.export(HERE / "bead.glb")
    objects = {"default": {"density_kg_m3": 400}, "files": {"box_mm.stl": {"scale": 0.001, "mass_kg": 0.12, "friction": 0.9}},
               "test": ["bottle.obj"]}
    (HERE / "objects.json").write_text(json.dumps(objects, indent=1) + "\n")


if __name__ == "__main__":
    main()
