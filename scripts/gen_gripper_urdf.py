"""Write hal/description/robotiq_3f.urdf: the Robotiq 3-Finger Adaptive Gripper with TakkTile taxel frames.

Dimensions follow ../shared/reference/hardware-facts.md (open Robotiq URDF and the vendor's joint-state publisher):
palm finger bases, joint_1 at 0.020 m from the finger base, proximal phalanx to joint_2 at (0.050, -0.028) with yaw -0.52,
medial phalanx 0.039 m. Choices of ours (the facts give no number): distal phalanx 0.040 m long (room for a 5-cell TakkStrip at
8 mm pitch), phalanx cross-section 14 mm x 22 mm, palm box 130 x 60 x 110 mm, masses from a 0.6 kg palm and 40-60 g phalanges.
Collision geometry is boxes (good enough for grasp physics; the visual geometry is the same boxes).

Joint limits: joint_1 and joint_3 include 0 (the published free-motion mapping gives 0 at count 0, below the URDF's 0.0495 rad
lower limit of joint_1 and above joint_3's -0.0523 upper limit); the scissor joints cover the mapping's +-11 degrees.

Finger lettering: A is the middle finger (the manual's "thumb", opposite B and C); B is the open URDF's finger_1 (palm z = +0.036),
C its finger_2 (z = -0.036). Both scissor joints turn about the palm's -y axis, so that the published pinch values
(finger 1: -0.1919 rad, finger 2: +0.1919 rad) turn B and C toward each other.

Taxel frames come from a layout file (hal/layout.py): each strip's cells at ``cell_pitch_m`` along its phalanx, centred on
the phalanx's length unless the strip gives ``first_cell_m``, on the pad's centreline unless it gives ``across_m`` (the
offset across the pad width, link +z). Every layout file in hal/description gets the URDF its ``urdf`` field names
(layouts differ only in their taxel frames; the links, joints and collision boxes are the same in every one). A cell that
would not lie on its phalanx's pad is refused.

Run: python scripts/gen_gripper_urdf.py [LAYOUT.json ...]  (default: every layout in hal/description; ``--check`` exits 1
when a committed URDF differs from the generated one, as the tests check)
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DESCRIPTION = ROOT / "hal" / "description"

PALM_HALF = (0.065, 0.030, 0.055)
PALM_CENTER = (0.0, -0.010, 0.0)
PALM_MASS = 0.6
TOOL_OFFSET_Y = 0.0875

FINGER_BASES = {  # (xyz, rpy) of each finger base frame in the palm: local x = approach (palm +y), local y = inward
    "a": ((0.0455, 0.0214, 0.0), (0.0, 0.0, math.pi / 2)),
    "b": ((-0.0455, 0.0214, 0.036), (0.0, math.pi, -math.pi / 2)),
    "c": ((-0.0455, 0.0214, -0.036), (0.0, math.pi, -math.pi / 2)),
}
SCISSOR_LIMIT = 0.2  # rad; the mapping spans +-11 deg = +-0.19199 rad
JOINT1_XYZ = (0.020, 0.0, 0.0)
JOINT2_XYZ = (0.050, -0.028, 0.0)
JOINT2_YAW = -0.52
JOINT3_XYZ = (0.039, 0.0, 0.0)
LIMITS = {1: (0.0, 1.2218), 2: (0.0, 1.5708), 3: (-1.2217, 0.0)}
THICK = 0.014  # phalanx thickness (local y); the pad surface is at +THICK/2
WIDTH = 0.022  # phalanx width (local z)
PHALANX = {  # link index -> (length along its axis, axis angle in the link frame, mass)
    1: (math.hypot(*JOINT2_XYZ[:2]), math.atan2(JOINT2_XYZ[1], JOINT2_XYZ[0]), 0.06),
    2: (JOINT3_XYZ[0], 0.0, 0.04),
    3: (0.040, 0.0, 0.04),
}
EFFORT = {1: 20.0, 2: 10.0, 3: 10.0}


def f(v: float) -> str:
    return f"{v:.6g}"


def vec(v: tuple[float, ...] | list[float] | np.ndarray) -> str:
    return " ".join(f(float(x)) for x in v)


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(-max(-1.0, min(1.0, R[2, 0])))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock
        roll = math.atan2(-R[1, 2], R[1, 1])
        yaw = 0.0
    return roll, pitch, yaw


def box_inertia(mass: float, size: tuple[float, float, float]) -> str:
    x, y, z = size
    ixx, iyy, izz = (mass / 12 * (y * y + z * z), mass / 12 * (x * x + z * z), mass / 12 * (x * x + y * y))
    return f'<inertia ixx="{f(ixx)}" ixy="0" ixz="0" iyy="{f(iyy)}" iyz="0" izz="{f(izz)}"/>'


def box_link(name: str, size: tuple[float, float, float], xyz: tuple[float, ...], rpy: tuple[float, ...], mass: float) -> str:
    geo = f'<geometry><box size="{vec(size)}"/></geometry>'
    origin = f'<origin xyz="{vec(xyz)}" rpy="{vec(rpy)}"/>'
    return (
        f'  <link name="{name}">\n'
        f"    <inertial>{origin}<mass value=\"{f(mass)}\"/>{box_inertia(mass, size)}</inertial>\n"
        f"    <visual>{origin}{geo}</visual>\n"
        f"    <collision>{origin}{geo}</collision>\n"
        f"  </link>\n"
    )


def frame_link(name: str) -> str:
    # massless frame links carry a tiny inertia so every loader accepts them
    return (
        f'  <link name="{name}"><inertial><mass value="1e-4"/>'
        f'<inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial></link>\n'
    )


def joint(name: str, kind: str, parent: str, child: str, xyz: tuple[float, ...], rpy: tuple[float, ...] = (0, 0, 0),
          axis: tuple[float, ...] | None = None, limit: tuple[float, float] | None = None, effort: float = 10.0) -> str:
    s = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/><child link="{child}"/>\n'
    s += f'    <origin xyz="{vec(xyz)}" rpy="{vec(rpy)}"/>\n'
    if axis is not None:
        s += f'    <axis xyz="{vec(axis)}"/>\n'
    if limit is not None:
        s += f'    <limit lower="{f(limit[0])}" upper="{f(limit[1])}" effort="{f(effort)}" velocity="2.0"/>\n'
    return s + "  </joint>\n"


def taxel_placement(link_index: int, s: float, across: float = 0.0) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Pose of a taxel at arc length ``s`` along the phalanx and ``across`` from the centreline across the pad width
    (link +z), on the pad surface; z = pad normal (local +y side)."""
    _, angle, _ = PHALANX[link_index]
    d = np.array([math.cos(angle), math.sin(angle), 0.0])
    n = np.array([-math.sin(angle), math.cos(angle), 0.0])
    p = s * d + (THICK / 2) * n + np.array([0.0, 0.0, across])
    R = np.stack([d, np.cross(n, d), n], axis=1)  # x along the phalanx, z the normal, y = z x x
    return (float(p[0]), float(p[1]), float(p[2])), matrix_to_rpy(R)


def build(layout: dict) -> str:
    pitch = float(layout["cell_pitch_m"])
    phalanx_index = {"proximal": 1, "medial": 2, "distal": 3}
    out = ['<?xml version="1.0"?>\n', "<!-- GENERATED by scripts/gen_gripper_urdf.py from the taxel layout; do not edit. -->\n"]
    out.append(f"<robot name={quoteattr('robotiq_3f_takktile')}>\n")
    out.append(box_link("palm", tuple(2 * h for h in PALM_HALF), PALM_CENTER, (0, 0, 0), PALM_MASS))
    out.append(frame_link("tool"))
    out.append(joint("tool_joint", "fixed", "palm", "tool", (0.0, TOOL_OFFSET_Y, 0.0)))
    for fing, (xyz, rpy) in FINGER_BASES.items():
        base = f"finger_{fing}_link_0"
        out.append(box_link(base, (0.02, THICK, WIDTH), (0.01, 0, 0), (0, 0, 0), 0.03))
        if fing == "a":
            out.append(joint(f"finger_{fing}_joint_base", "fixed", "palm", base, xyz, rpy))
        else:
            out.append(joint(f"finger_{fing}_joint_scissor", "revolute", "palm", base, xyz, rpy, axis=(-1, 0, 0),
                             limit=(-SCISSOR_LIMIT, SCISSOR_LIMIT), effort=20.0))
        parent = base
        origins = {1: (JOINT1_XYZ, (0, 0, 0)), 2: (JOINT2_XYZ, (0, 0, JOINT2_YAW)), 3: (JOINT3_XYZ, (0, 0, 0))}
        for i in (1, 2, 3):
            length, angle, mass = PHALANX[i]
            link = f"finger_{fing}_link_{i}"
            center = (length / 2 * math.cos(angle), length / 2 * math.sin(angle), 0.0)
            out.append(box_link(link, (length, THICK, WIDTH), center, (0, 0, angle), mass))
            o_xyz, o_rpy = origins[i]
            out.append(joint(f"finger_{fing}_joint_{i}", "revolute", parent, link, o_xyz, o_rpy, axis=(0, 0, 1),
                             limit=LIMITS[i], effort=EFFORT[i]))
            parent = link
    for strip in layout["strips"]:
        i = phalanx_index[strip["phalanx"]]
        length = PHALANX[i][0]
        first = strip.get("first_cell_m")
        if first is None:
            first = (length - pitch * (strip["cells"] - 1)) / 2
        across = float(strip.get("across_m", 0.0))
        last = first + pitch * (strip["cells"] - 1)
        if first < -1e-9 or last > length + 1e-9 or abs(across) > WIDTH / 2 + 1e-9:
            raise ValueError(f"strip {strip['name']}: cells from {first * 1e3:.1f} to {last * 1e3:.1f} mm, {across * 1e3:.1f} mm "
                             f"across, do not lie on the {length * 1e3:.1f} x {WIDTH * 1e3:.0f} mm {strip['phalanx']} pad")
        for c in range(strip["cells"]):
            name = f"taxel_{strip['name']}_{c}"
            xyz, rpy = taxel_placement(i, first + c * pitch, across)
            out.append(frame_link(name))
            out.append(joint(f"{name}_joint", "fixed", strip["link"], name, xyz, rpy))
    out.append("</robot>\n")
    return "".join(out)


def layout_paths(argv: list[str]) -> list[Path]:
    """The layout files named on the command line, else every layout file in hal/description."""
    named = [Path(a) for a in argv if not a.startswith("--")]
    if named:
        return named
    return [p for p in sorted(DESCRIPTION.glob("*.json")) if "layout_id" in json.loads(p.read_text())]


def main() -> int:
    check = "--check" in sys.argv
    stale = []
    urdfs: dict[str, str] = {}
    for path in layout_paths(sys.argv[1:]):
        layout = json.loads(path.read_text())
        text = build(layout)
        target = DESCRIPTION / layout.get("urdf", "robotiq_3f.urdf")
        if urdfs.setdefault(target.name, path.name) != path.name:
            print(f"{path.name} and {urdfs[target.name]} both name {target.name}: give each layout its own urdf", file=sys.stderr)
            return 2
        if check:
            if not target.is_file() or target.read_text() != text:
                stale.append(target.name)
            continue
        target.write_text(text)
        print(f"wrote {target} ({path.name})")
    if stale:
        print(f"stale: {stale}: run python scripts/gen_gripper_urdf.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
