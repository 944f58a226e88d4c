"""Procedural object library with per-part task labels (no downloads, no mesh files).

Every object is a set of named parts, each a union of convex primitives (boxes, cylinders, spheres, capsules, convex hulls)
in the object frame (origin at the centre of the object's base, z up in its upright pose). Each part carries a binary label
per task, as the paper labels the vertices of each CAD model per task; :meth:`ObjectSpec.label_points` gives that labelled
vertex view, :meth:`ObjectSpec.part_of` assigns any point (a contact, a rendered pixel) to the nearest part.

Task rules (the paper's examples, made explicit):

========  ==============================================================================================
carry     anywhere on the object ("for carry the gripper is free to lift at the opening")
pour      avoid the opening: rims, necks, caps and lids are incompatible; objects that cannot pour
          (tools, random shapes) are incompatible everywhere
handover  leave the handle free for the receiver: handles are incompatible, everything else is compatible
open      take the cap or lid: only caps and lids are compatible; objects without one never succeed
========  ==============================================================================================

Families: mug (hollow, handle), bottle (body, neck, cap), bowl (hollow, rim), box (body and lid), can (body and pull-tab top),
tool (handle and head), composite (random unions of primitives) and convex (random convex hulls). Sizes, masses and
friction are drawn from the shape's own seed, so a (family, shape_id) pair is always the same object.

Held-out evaluation: :class:`ObjectLibrary` keeps whole families and every ``held_out_shape_every``-th shape id of the other
families out of the "train" split; the "test" split draws only those, so evaluation sees shapes training never saw.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.geometry import make_pose, rot_x, rot_y, rot_z
from hal.sim.config import FAMILIES, SPLITS
from hal.tasks import TASKS

PRIMITIVE_KINDS = ("box", "cylinder", "sphere", "capsule", "convex")


@dataclass(frozen=True, eq=False)
class Primitive:
    """One convex piece in the object frame. Cylinders and capsules have their axis along the primitive's z.

    ``size``: box (hx, hy, hz) half sizes; cylinder and capsule (radius, half_length); sphere (radius,);
    convex: unused, ``vertices`` (M, 3) in the primitive frame.
    """

    kind: str
    pose: NDArray[np.float64]  # T_object_primitive
    size: tuple[float, ...]
    vertices: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.kind not in PRIMITIVE_KINDS:
            raise ConfigError("primitive.kind", f"must be one of {PRIMITIVE_KINDS}, got {self.kind!r}")
        if self.kind == "convex":
            if self.vertices is None or len(self.vertices) < 4:
                raise ConfigError("primitive.vertices", "a convex primitive needs at least 4 vertices")
            from scipy.spatial import ConvexHull  # scipy is a dependency of the sim stack (sapien, filterpy)

            hull = ConvexHull(self.vertices)
            object.__setattr__(self, "_planes", hull.equations.copy())  # (F, 4): n . x + d <= 0 inside
            object.__setattr__(self, "_hull_vertices", self.vertices[hull.vertices].copy())
            tris = hull.simplices.copy()
            centre = self.vertices[hull.vertices].mean(axis=0)
            v0, v1, v2 = (self.vertices[tris[:, k]] for k in range(3))
            inward = np.einsum("ij,ij->i", np.cross(v1 - v0, v2 - v0), v0 - centre) < 0
            tris[inward] = tris[inward][:, ::-1]  # counter-clockwise seen from outside (renderers cull back faces)
            object.__setattr__(self, "_triangles", tris)
        elif any(s <= 0 for s in self.size):
            raise ConfigError("primitive.size", f"sizes must be positive, got {self.size}")

    def volume(self) -> float:
        if self.kind == "box":
            hx, hy, hz = self.size
            return 8.0 * hx * hy * hz
        if self.kind == "cylinder":
            r, h = self.size
            return math.pi * r * r * 2.0 * h
        if self.kind == "sphere":
            return 4.0 / 3.0 * math.pi * self.size[0] ** 3
        if self.kind == "capsule":
            r, h = self.size
            return math.pi * r * r * 2.0 * h + 4.0 / 3.0 * math.pi * r**3
        from scipy.spatial import ConvexHull

        return float(ConvexHull(self.vertices).volume)

    def signed_distance(self, points_obj: NDArray[np.float64]) -> NDArray[np.float64]:
        """Signed distance (negative inside) of (N, 3) object-frame points; exact for boxes, spheres and capsules,
        a close bound for cylinder edges and convex hulls (plane distance outside)."""
        R = self.pose[:3, :3]
        p = (np.asarray(points_obj, dtype=np.float64) - self.pose[:3, 3]) @ R
        if self.kind == "box":
            q = np.abs(p) - np.asarray(self.size)
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
            return np.asarray(outside + np.minimum(q.max(axis=1), 0.0))
        if self.kind == "sphere":
            return np.asarray(np.linalg.norm(p, axis=1) - self.size[0])
        if self.kind == "cylinder":
            r, h = self.size
            d = np.stack([np.linalg.norm(p[:, :2], axis=1) - r, np.abs(p[:, 2]) - h], axis=1)
            return np.asarray(np.minimum(d.max(axis=1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=1))
        if self.kind == "capsule":
            r, h = self.size
            z = np.clip(p[:, 2], -h, h)
            return np.asarray(np.linalg.norm(p - np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1), axis=1) - r)
        planes: NDArray[np.float64] = self._planes  # type: ignore[attr-defined]
        return np.asarray((p @ planes[:, :3].T + planes[:, 3]).max(axis=1))

    def sample_surface(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """``n`` points on the primitive's surface (roughly area-uniform), in the object frame."""
        if self.kind == "box":
            hb = np.asarray(self.size)
            areas = np.array([hb[1] * hb[2], hb[0] * hb[2], hb[0] * hb[1]]).repeat(2)
            face = rng.choice(6, size=n, p=areas / areas.sum())
            p = rng.uniform(-1.0, 1.0, size=(n, 3)) * hb
            axis = face // 2
            p[np.arange(n), axis] = np.where(face % 2 == 0, -1.0, 1.0) * hb[axis]
        elif self.kind == "sphere":
            v = rng.normal(size=(n, 3))
            p = v / np.linalg.norm(v, axis=1, keepdims=True) * self.size[0]
        elif self.kind in ("cylinder", "capsule"):
            r, h = self.size
            a = rng.uniform(0.0, 2.0 * math.pi, n)
            side = 2.0 * math.pi * r * 2.0 * h
            cap = math.pi * r * r if self.kind == "cylinder" else 2.0 * math.pi * r * r
            on_side = rng.uniform(0.0, side + 2.0 * cap, n) < side
            z = rng.uniform(-h, h, n)
            p = np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)
            top = rng.uniform(size=n) < 0.5
            if self.kind == "cylinder":
                rr = r * np.sqrt(rng.uniform(size=n))
                capp = np.stack([rr * np.cos(a), rr * np.sin(a), np.where(top, h, -h)], axis=1)
            else:
                v = rng.normal(size=(n, 3))
                v /= np.linalg.norm(v, axis=1, keepdims=True)
                v[:, 2] = np.abs(v[:, 2]) * np.where(top, 1.0, -1.0)
                capp = v * r + np.stack([np.zeros(n), np.zeros(n), np.where(top, h, -h)], axis=1)
            p = np.where(on_side[:, None], p, capp)
        else:
            verts: NDArray[np.float64] = self._hull_vertices  # type: ignore[attr-defined]
            tris = self.vertices[self._triangles]  # type: ignore[attr-defined,index]
            areas = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
            k = rng.choice(len(tris), size=n, p=areas / areas.sum())
            u, v = rng.uniform(size=(2, n))
            flip = u + v > 1.0
            u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
            t = tris[k]
            p = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
            del verts
        return np.asarray(p @ self.pose[:3, :3].T + self.pose[:3, 3])

    def mesh(self) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
        """Triangle mesh (vertices, triangles) of a convex primitive in its own frame (for rendering)."""
        if self.kind != "convex":
            raise ValueError("only convex primitives carry a mesh")
        return self.vertices.astype(np.float32), self._triangles.astype(np.uint32)  # type: ignore[union-attr,attr-defined]


@dataclass(frozen=True, eq=False)
class Part:
    """A named part of an object with its task labels (task -> compatible) and display colour."""

    name: str
    primitives: tuple[Primitive, ...]
    labels: Mapping[str, bool]
    color: tuple[float, float, float]

    def __post_init__(self) -> None:
        missing = [t for t in TASKS if t not in self.labels]
        if missing:
            raise ConfigError(f"part.{self.name}.labels", f"missing tasks {missing}")


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """A procedural object: parts, mass, friction and the rest orientations it may be dropped in."""

    family: str
    shape_id: int
    parts: tuple[Part, ...]
    mass_kg: float
    friction: float
    rest_rotations: tuple[NDArray[np.float64], ...]  # R_world_object candidates (upright, on a side, ...)
    held_out: bool = False
    _surface: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.shape_id)
        pts = np.concatenate([p.sample_surface(rng, 64) for part in self.parts for p in part.primitives])
        object.__setattr__(self, "_surface", pts)

    @property
    def name(self) -> str:
        return f"{self.family}-{self.shape_id}"

    @property
    def primitives(self) -> list[tuple[int, Primitive]]:
        return [(i, p) for i, part in enumerate(self.parts) for p in part.primitives]

    def surface_points(self) -> NDArray[np.float64]:
        """A fixed sample of surface points in the object frame (64 per primitive)."""
        return self._surface

    @property
    def volume_m3(self) -> float:
        return float(sum(p.volume() for _, p in self.primitives))

    def part_names(self) -> list[str]:
        return [p.name for p in self.parts]

    def supports(self, task: str) -> bool:
        """Whether any part is compatible with ``task`` (an object without a lid can never be opened)."""
        _check_task(task)
        return any(p.labels[task] for p in self.parts)

    def part_of(self, points_obj: NDArray[np.float64]) -> NDArray[np.int64]:
        """Index of the part nearest to each (N, 3) object-frame point (inside or on the surface)."""
        pts = np.atleast_2d(np.asarray(points_obj, dtype=np.float64))
        if len(pts) == 0:
            return np.zeros(0, dtype=np.int64)
        d = np.stack([p.signed_distance(pts) for _, p in self.primitives], axis=1)
        owners = np.array([i for i, _ in self.primitives])
        return np.asarray(owners[np.argmin(d, axis=1)], dtype=np.int64)

    def compatible(self, task: str, points_obj: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Task compatibility of each object-frame point (its part's label)."""
        _check_task(task)
        table = np.array([p.labels[task] for p in self.parts], dtype=bool)
        return np.asarray(table[self.part_of(points_obj)], dtype=bool)

    def label_points(self, n: int = 2000, *, seed: int = 0) -> tuple[NDArray[np.float64], dict[str, NDArray[np.bool_]]]:
        """Surface "vertices" with the paper's per-vertex, per-task binary labels: (points (n, 3), {task: labels (n,)})."""
        rng = np.random.default_rng(seed)
        prims = self.primitives
        area = np.array([max(p.volume(), 1e-9) ** (2.0 / 3.0) for _, p in prims])
        which = rng.choice(len(prims), size=n, p=area / area.sum())
        pts = np.concatenate([prims[k][1].sample_surface(rng, int(np.sum(which == k))) for k in range(len(prims))])
        return pts, {t: self.compatible(t, pts) for t in TASKS}

    def rested_extent(self, R_world_object: NDArray[np.float64]) -> tuple[float, NDArray[np.float64], float, float]:
        """The object rotated by R (origin at 0): (z of its lowest point, xy centre of its footprint, footprint radius about
        that centre, height)."""
        p = self._surface @ np.asarray(R_world_object).T
        c = 0.5 * (p[:, :2].min(axis=0) + p[:, :2].max(axis=0))
        return float(p[:, 2].min()), c, float(np.linalg.norm(p[:, :2] - c, axis=1).max()), float(np.ptp(p[:, 2]))

    def to_dict(self) -> dict[str, object]:
        return {
            "name": self.name, "family": self.family, "shape_id": self.shape_id, "held_out": self.held_out,
            "mass_kg": round(self.mass_kg, 4), "friction": round(self.friction, 3),
            "parts": {p.name: {t: bool(v) for t, v in p.labels.items()} for p in self.parts},
        }


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ConfigError("task", f"must be one of {list(TASKS)}, got {task!r}")


# --- shape generators --------------------------------------------------------------------------------------------------

def _labels(carry: bool = True, pour: bool = True, handover: bool = True, open_: bool = False) -> dict[str, bool]:
    return {"carry": carry, "pour": pour, "handover": handover, "open": open_}


def _box(center: Sequence[float], half: Sequence[float], R: NDArray[np.float64] | None = None) -> Primitive:
    return Primitive("box", make_pose(R, center), tuple(float(h) for h in half))


def _cyl(center: Sequence[float], radius: float, half_length: float, R: NDArray[np.float64] | None = None) -> Primitive:
    return Primitive("cylinder", make_pose(R, center), (float(radius), float(half_length)))


def _ring(radius: float, thickness: float, z0: float, z1: float, n: int, *, flare: float = 0.0) -> tuple[Primitive, ...]:
    """A thin-walled ring (hollow cylinder or, with ``flare`` in radians, a cone) of ``n`` wall boxes between z0 and z1."""
    seg = 2.0 * math.pi * (radius + thickness) / n * 0.55 + 0.002
    out = []
    hz = (z1 - z0) / 2.0 / math.cos(flare)
    r_mid = radius + thickness / 2.0 + math.tan(flare) * (z1 - z0) / 2.0
    for k in range(n):
        a = 2.0 * math.pi * k / n
        R = rot_z(a) @ rot_y(flare)
        out.append(_box((r_mid * math.cos(a), r_mid * math.sin(a), (z0 + z1) / 2.0), (thickness / 2.0, seg, hz), R))
    return tuple(out)


def _color(rng: np.random.Generator) -> tuple[float, float, float]:
    c = rng.uniform(0.15, 0.95, 3)
    return (float(c[0]), float(c[1]), float(c[2]))


UPRIGHT = np.eye(3)
ON_SIDE_X = rot_x(math.pi / 2.0)
ON_SIDE_Y = rot_y(math.pi / 2.0)


def _mug(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    r = rng.uniform(0.032, 0.042)
    h = rng.uniform(0.08, 0.105)
    t = 0.005
    rim = 0.015
    body_col, handle_col = _color(rng), _color(rng)
    bottom = _cyl((0, 0, t / 2), r + t, t / 2)
    body = Part("body", (bottom, *_ring(r, t, t, h - rim, 12)), _labels(), body_col)
    rim_part = Part("rim", _ring(r, t, h - rim, h, 12), _labels(pour=False), body_col)
    hw = 0.006  # handle bar half thickness
    reach = rng.uniform(0.025, 0.035)
    z_lo, z_hi = h * 0.25, h * 0.8
    x0 = r + t
    handle = Part(
        "handle",
        (
            _box((x0 + reach / 2, 0, z_hi), (reach / 2 + hw, hw, hw)),
            _box((x0 + reach / 2, 0, z_lo), (reach / 2 + hw, hw, hw)),
            _box((x0 + reach, 0, (z_lo + z_hi) / 2), (hw, hw, (z_hi - z_lo) / 2 + hw)),
        ),
        _labels(handover=False),
        handle_col,
    )
    return [body, rim_part, handle], [UPRIGHT]


def _bottle(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    r = rng.uniform(0.028, 0.042)
    h = rng.uniform(0.12, 0.2)
    rn = rng.uniform(0.011, 0.015)
    hn = rng.uniform(0.03, 0.05)
    hc = rng.uniform(0.015, 0.022)
    sh = 0.02  # shoulder height
    col = _color(rng)
    body = Part("body", (_cyl((0, 0, h / 2), r, h / 2), _cyl((0, 0, h + sh / 2), (r + rn) / 2, sh / 2)), _labels(), col)
    z_neck = h + sh
    neck = Part("neck", (_cyl((0, 0, z_neck + hn / 2), rn, hn / 2),), _labels(pour=False), col)
    cap = Part("cap", (_cyl((0, 0, z_neck + hn + hc / 2), rn + 0.002, hc / 2),), _labels(pour=False, open_=True), _color(rng))
    return [body, neck, cap], [UPRIGHT, UPRIGHT, ON_SIDE_X]


def _bowl(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    r = rng.uniform(0.045, 0.065)
    h = rng.uniform(0.045, 0.07)
    t = 0.005
    flare = rng.uniform(0.2, 0.45)
    rim = 0.015
    col = _color(rng)
    body = Part("body", (_cyl((0, 0, t / 2), r + t, t / 2), *_ring(r, t, t, h - rim, 14, flare=flare)), _labels(), col)
    r_top = r + math.tan(flare) * (h - rim - t)
    rim_part = Part("rim", _ring(r_top, t, h - rim, h, 14, flare=flare), _labels(pour=False), col)
    return [body, rim_part], [UPRIGHT]


def _box_obj(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    hx, hy = rng.uniform(0.02, 0.045, 2)
    hz = rng.uniform(0.025, 0.07)
    lid_t = rng.uniform(0.006, 0.012)
    body = Part("body", (_box((0, 0, hz), (hx, hy, hz)),), _labels(), _color(rng))
    lid = Part("lid", (_box((0, 0, 2 * hz + lid_t / 2), (hx + 0.002, hy + 0.002, lid_t / 2)),),
               _labels(pour=False, open_=True), _color(rng))
    return [body, lid], [UPRIGHT, UPRIGHT, ON_SIDE_X, ON_SIDE_Y]


def _can(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    r = rng.uniform(0.028, 0.04)
    h = rng.uniform(0.08, 0.13)
    top = 0.008
    col = _color(rng)
    body = Part("body", (_cyl((0, 0, (h - top) / 2), r, (h - top) / 2),), _labels(), col)
    lid = Part("top", (_cyl((0, 0, h - top / 2), r - 0.001, top / 2),), _labels(pour=False, open_=True), (0.75, 0.75, 0.78))
    return [body, lid], [UPRIGHT, UPRIGHT, ON_SIDE_X]


def _tool(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    length = rng.uniform(0.1, 0.16)
    rh = rng.uniform(0.011, 0.016)
    head_len = rng.uniform(0.05, 0.09)
    head_w = rng.uniform(0.014, 0.022)
    head_h = max(rng.uniform(0.018, 0.028), rh + 0.004)
    # lying flat along x: handle from x = -length to 0, head across y at x = 0 (a hammer, a mallet)
    handle = Part("handle", (_cyl((-length / 2, 0, head_h), rh, length / 2, rot_y(math.pi / 2)),),
                  _labels(pour=False, handover=False), _color(rng))
    head = Part("head", (_box((head_w / 2, 0, head_h), (head_w / 2 + 0.004, head_len / 2, head_h)),),
                _labels(pour=False), _color(rng))
    return [handle, head], [UPRIGHT]


def _composite(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    parts = []
    z = 0.0
    for k in range(int(rng.integers(2, 4))):
        kind = rng.choice(["box", "cylinder", "sphere", "capsule"])
        off = rng.uniform(-0.015, 0.015, 2)
        if kind == "box":
            half = rng.uniform(0.015, 0.04, 3)
            prim = _box((off[0], off[1], z + half[2]), half.tolist(), rot_z(rng.uniform(0, math.pi)))
            dz = 2 * half[2]
        elif kind == "sphere":
            rad = rng.uniform(0.018, 0.035)
            prim = Primitive("sphere", make_pose(None, (off[0], off[1], z + rad)), (float(rad),))
            dz = 2 * rad
        else:
            rad, hl = rng.uniform(0.015, 0.035), rng.uniform(0.01, 0.035)
            extra = rad if kind == "capsule" else 0.0
            prim = Primitive(str(kind), make_pose(None, (off[0], off[1], z + hl + extra)), (float(rad), float(hl)))
            dz = 2 * (hl + extra)
        parts.append(Part(f"part_{k}", (prim,), _labels(pour=False), _color(rng)))
        z += dz * 0.9
    return parts, [UPRIGHT, ON_SIDE_X, ON_SIDE_Y]


def _convex(rng: np.random.Generator) -> tuple[list[Part], list[NDArray[np.float64]]]:
    axes = rng.uniform(0.025, 0.06, 3)
    v = rng.normal(size=(int(rng.integers(10, 24)), 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v *= axes * rng.uniform(0.8, 1.0, (len(v), 1))
    v[:, 2] += axes[2]
    prim = Primitive("convex", np.eye(4), (), vertices=v)
    return [Part("body", (prim,), _labels(pour=False), _color(rng))], [UPRIGHT, ON_SIDE_X, ON_SIDE_Y]


_GENERATORS = {
    "mug": _mug, "bottle": _bottle, "bowl": _bowl, "box": _box_obj, "can": _can, "tool": _tool,
    "composite": _composite, "convex": _convex,
}
_DENSITY_KG_M3 = {  # nominal densities of the solid volume (hollow objects are thin-walled, so their walls are dense)
    "mug": 1800.0, "bottle": 500.0, "bowl": 1800.0, "box": 300.0, "can": 450.0, "tool": 900.0, "composite": 500.0, "convex": 500.0,
}


def make_object(family: str, shape_id: int, *, mass_range_kg: tuple[float, float] = (0.05, 0.5),
                friction_range: tuple[float, float] = (0.5, 1.0), held_out: bool = False) -> ObjectSpec:
    """The object (family, shape_id): the same pair gives the same shape, mass and friction in any process."""
    check = FAMILIES
    if family not in check:
        raise ConfigError("family", f"must be one of {list(check)}, got {family!r}")
    rng = np.random.default_rng([zlib.crc32(family.encode()), int(shape_id)])
    parts, rests = _GENERATORS[family](rng)
    volume = sum(p.volume() for part in parts for p in part.primitives)
    mass = float(np.clip(volume * _DENSITY_KG_M3[family] * rng.uniform(0.8, 1.25), *mass_range_kg))
    friction = float(rng.uniform(*friction_range))
    return ObjectSpec(family=family, shape_id=int(shape_id), parts=tuple(parts), mass_kg=mass, friction=friction,
                      rest_rotations=tuple(rests), held_out=held_out)


class ObjectLibrary:
    """Draws objects for scenes, keeping held-out families and shape ids out of the training split.

    A shape is held out when its family is in ``held_out_families`` or its ``shape_id`` is divisible by
    ``held_out_shape_every``. "train" draws only shapes that are not held out, "test" only held-out ones, "all" anything.
    """

    def __init__(self, *, families: Sequence[str] = FAMILIES, held_out_families: Sequence[str] = (), held_out_shape_every: int = 5,
                 split: str = "train", mass_range_kg: tuple[float, float] = (0.05, 0.5),
                 friction_range: tuple[float, float] = (0.5, 1.0)) -> None:
        for f in (*families, *held_out_families):
            if f not in FAMILIES:
                raise ConfigError("families", f"unknown family {f!r}; known: {list(FAMILIES)}")
        if split not in SPLITS:
            raise ConfigError("split", f"must be one of {list(SPLITS)}, got {split!r}")
        if held_out_shape_every < 1:
            raise ConfigError("held_out_shape_every", "must be >= 1")
        self.families = tuple(families)
        self.held_out_families = tuple(held_out_families)
        self.held_out_shape_every = held_out_shape_every
        self.split = split
        self.mass_range_kg = mass_range_kg
        self.friction_range = friction_range
        if not self._candidate_families():
            raise ConfigError("split", f"split {split!r} has no family to draw from {self.families}")

    def is_held_out(self, family: str, shape_id: int) -> bool:
        return family in self.held_out_families or shape_id % self.held_out_shape_every == 0

    def _candidate_families(self) -> tuple[str, ...]:
        if self.split == "train":
            return tuple(f for f in self.families if f not in self.held_out_families)
        return self.families if self.split == "all" else tuple(dict.fromkeys((*self.families, *self.held_out_families)))

    def sample(self, rng: np.random.Generator, *, family: str | None = None) -> ObjectSpec:
        """One object of the split (of ``family`` if given)."""
        fams = self._candidate_families() if family is None else (family,)
        if family is not None and self.split == "train" and family in self.held_out_families:
            raise ConfigError("family", f"{family!r} is held out of the train split")
        for _ in range(1000):
            fam = str(fams[int(rng.integers(len(fams)))])
            sid = int(rng.integers(1, 2**31 - 1))
            held = self.is_held_out(fam, sid)
            if self.split == "all" or held == (self.split == "test"):
                return make_object(fam, sid, mass_range_kg=self.mass_range_kg, friction_range=self.friction_range, held_out=held)
        raise ConfigError("split", "could not draw an object of this split (check held_out_shape_every)")

    def get(self, family: str, shape_id: int) -> ObjectSpec:
        return make_object(family, shape_id, mass_range_kg=self.mass_range_kg, friction_range=self.friction_range,
                           held_out=self.is_held_out(family, shape_id))


__all__ = ["ObjectLibrary", "ObjectSpec", "Part", "Primitive", "make_object", "TASKS", "FAMILIES"]
