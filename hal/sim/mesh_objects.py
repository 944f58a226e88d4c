"""Objects from files: a lab's own meshes (URDF with mesh geometry, bare OBJ / STL / GLB / PLY) with task labels, in the simulator.

A folder of objects (``--objects-dir DIR``, docs/objects.md) holds, at its top level, one object per ``*.urdf`` file and one
per bare mesh file (``*.obj``, ``*.stl``, ``*.glb``, ``*.ply``; a mesh a URDF of the folder refers to is not an object of its
own). Beside each object file an optional ``<stem>.labels.json`` gives its task labels, and an optional ``DIR/objects.json``
gives per-file scale, mass, density and friction and the test split. :class:`FileObjectLibrary` loads a folder, keeps what
loads and reports what does not (with the reason), and draws objects for scenes as :class:`~hal.sim.objects.ObjectLibrary`
does.

Every loaded object is a :class:`MeshObjectSpec`, an :class:`~hal.sim.objects.ObjectSpec` whose parts are groups of mesh
faces instead of primitive unions, so that the world, the camera's task maps and the oracle treat it as any library object:

- **visual**: the file's triangles (URDF: its ``<visual>`` meshes), one render shape per part, for depth and RGB;
- **collision**: the URDF's ``<collision>`` meshes when given (each connected piece used as it is when convex, else
  decomposed), otherwise an approximate convex decomposition of the visual mesh (CoACD, per connected piece; a piece that
  is already convex is its own hull). Decompositions are cached on disk by the digest of the file's bytes and the
  decomposition parameters, so a second run (and every other worker) reads them instead of recomputing;
- **mass**: URDF ``<inertial>`` (mass, centre of mass and inertia, combined over the links) when given, else
  ``objects.json``'s ``mass_kg``, else density times the closed volume;
- **rest poses**: the authored orientation when it is stable, then the most probable other stable poses of the hull
  (trimesh's quasi-static estimate), for the world's settle-and-check sampling;
- **labels**: per named sub-mesh or per face, one boolean per task (the paper labels its CAD models per vertex); without a
  labels file the whole object is one part on which only ``carry`` is possible, so the other tasks are impossible on it
  (``supports(task)`` is False: the collector never asks them and the benchmarks report them as impossible, not failed).

Files that are degenerate (open, zero volume, huge, empty) raise :class:`MeshObjectError` naming the file when loaded one by
one; objects that load but are too large or too small for the 3-Finger pinch are rejected with that reason. A folder keeps
both in its report (``objects_rejected``), never silently.

Split by file: a file is a test object when ``objects.json`` lists it under ``"test"`` or, without that list, when the CRC32
of its name is divisible by ``held_out_every`` (the library's rule for shape ids), so training and test never share a mesh.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.config import check_int, check_positive
from hal.errors import ConfigError, VtgraspError
from hal.geometry import make_pose, rpy_to_matrix
from hal.sim.config import SPLITS
from hal.sim.objects import ObjectSpec, Part, Primitive
from hal.tasks import TASKS

log = logging.getLogger(__name__)

FILE_FAMILY = "file"  # ObjectSpec.family of every file object (datasets group and filter by family)
MESH_SUFFIXES = (".obj", ".stl", ".glb", ".ply")
URDF_SUFFIX = ".urdf"
LABELS_SUFFIX = ".labels.json"  # <stem>.labels.json beside the object file
OBJECTS_FILE = "objects.json"  # optional, at the folder's top: {"default": {...}, "files": {name: {...}}, "test": [names]}
OBJECT_KEYS = ("scale", "mass_kg", "density_kg_m3", "friction")
CARRY_ONLY = {t: t == "carry" for t in TASKS}  # an unlabelled object: lifting it anywhere carries it; nothing else is known
DECOMPOSITION_VERSION = 1  # bump when the cached hulls' meaning changes (invalidates every cache entry)


class MeshObjectError(VtgraspError, ValueError):
    """An object file that cannot be used: names the file, the problem and the fix."""

    def __init__(self, path: str | Path, problem: str, *, hint: str | None = None) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"object file {path}: {problem}", hint=hint)


@dataclass(frozen=True, kw_only=True)
class MeshLoadConfig:
    """How files become objects: units, mass, the pinch's size limits, the convex decomposition and its cache."""

    default_scale: float = 1.0  # bare files are in metres (YCB and glTF are); objects.json "scale" per file (0.001 for mm)
    default_density_kg_m3: float = 400.0  # mass of a file without mass_kg: density x closed volume (a solid ~ packed goods)
    default_friction: float = 0.8  # the library's range is 0.5..1.0: its middle
    max_extent_m: float = 1.0  # a file larger than this after scaling is an error: a unit mistake (mm read as m), not an object
    min_volume_m3: float = 1e-8  # 10 mm^3: below it the mesh is flat or empty (zero volume), an error
    # the 3-Finger pinch (perception.gripper_model.pinch_geometry) opens its pads 0.19 m apart; 2 cm of it are kept for the
    # approach, so an object wider than this in every rest pose (its footprint's narrowest width) cannot be pinched
    pinch_max_width_m: float = 0.17
    pinch_min_extent_m: float = 0.02  # an object whose largest side is shorter slips between the 2 cm wide pads
    pinch_min_height_m: float = 0.008  # flatter than this in every rest pose: the fingertips cannot reach under its sides
    convex_tolerance: float = 0.02  # a piece whose volume is within this fraction of its hull's is taken as convex
    # CoACD (approximate convex decomposition). Its defaults took 12 s on a 256-face thin-walled cup on a quiet core here;
    # these took ~2.5 s (14 hulls whose volume is 1.3x the cup's); capping the hulls lower made it slower (the merge step)
    coacd_threshold: float = 0.1  # concavity allowed per hull (CoACD's default 0.05 makes more, smaller hulls)
    coacd_max_hulls: int = 32
    coacd_preprocess_resolution: int = 30  # remeshing of non-manifold input only (CoACD's "auto" preprocessing)
    coacd_resolution: int = 500  # samples of its concavity measure (default 2000)
    coacd_mcts_iterations: int = 20  # tree search for the cuts (default 150)
    coacd_mcts_depth: int = 2  # (default 3)
    coacd_mcts_nodes: int = 10  # (default 20)
    coacd_seed: int = 0
    max_rest_poses: int = 4  # rest orientations kept per object (the library's families have 1 to 4)
    min_rest_probability: float = 0.05  # stable poses less likely than this (trimesh's estimate) are not dropped onto the table
    cache_dir: str | None = None  # convex decompositions; None: $XDG_CACHE_HOME/vtgrasp/convex (default ~/.cache/vtgrasp/convex)

    def __post_init__(self) -> None:
        for name in ("default_scale", "default_density_kg_m3", "max_extent_m", "min_volume_m3", "pinch_max_width_m",
                     "pinch_min_extent_m", "pinch_min_height_m", "convex_tolerance", "coacd_threshold", "min_rest_probability"):
            check_positive(name, getattr(self, name))
        check_positive("default_friction", self.default_friction)
        for name in ("coacd_max_hulls", "coacd_preprocess_resolution", "coacd_resolution", "coacd_mcts_iterations", "coacd_mcts_depth",
                     "coacd_mcts_nodes", "max_rest_poses"):
            v = getattr(self, name)
            check_int(name, v, low=1)
        if self.cache_dir is not None and (not isinstance(self.cache_dir, str) or not self.cache_dir):
            raise ConfigError("cache_dir", f"must be a directory path or None, got {self.cache_dir!r}")

    def cache_path(self) -> Path:
        if self.cache_dir is not None:
            return Path(self.cache_dir)
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        return Path(base) / "vtgrasp" / "convex"

    def coacd_params(self) -> dict[str, Any]:
        return {"threshold": self.coacd_threshold, "max_convex_hull": self.coacd_max_hulls,
                "preprocess_resolution": self.coacd_preprocess_resolution, "resolution": self.coacd_resolution,
                "mcts_iterations": self.coacd_mcts_iterations, "mcts_max_depth": self.coacd_mcts_depth,
                "mcts_nodes": self.coacd_mcts_nodes, "seed": self.coacd_seed}


@dataclass(frozen=True)
class Inertial:
    """Mass properties given by the file (URDF <inertial>), in the object frame: principal moments along R's columns."""

    mass_kg: float
    com_m: NDArray[np.float64]  # (3,)
    R_object_principal: NDArray[np.float64]  # (3, 3)
    principal_kg_m2: NDArray[np.float64]  # (3,)


@dataclass(frozen=True, eq=False, kw_only=True)
class MeshObjectSpec(ObjectSpec):
    """An object loaded from a file: a triangle mesh whose faces are grouped into labelled parts, and convex hulls.

    ``parts`` carry no primitives: the geometry is ``vertices`` / ``faces`` (``face_part`` gives each face's part) and the
    collision ``hulls``, all in the object frame (the file's frame, scaled: a URDF's root link). :attr:`primitives` gives the
    hulls as convex primitives (the world builds them from ``hulls`` itself, with the visual mesh)."""

    source: str  # the object file, as given
    digest: str  # sha256 of the file's bytes
    vertices: NDArray[np.float64]  # (V, 3) visual mesh
    faces: NDArray[np.int64]  # (F, 3)
    face_part: NDArray[np.int64]  # (F,) index into parts
    hulls: tuple[NDArray[np.float64], ...]  # collision: convex pieces' vertices
    closed_volume_m3: float  # of the closed mesh the mass comes from (the hulls' union when the visual mesh is open)
    collision_source: str  # "urdf" (given collision meshes), "convex" (the mesh is convex), "computed" or "cache" (CoACD)
    labelled: bool  # a labels file was given (False: carry only)
    inertial: Inertial | None = None
    _tree: Any = field(init=False, repr=False, default=None)
    _sample_part: NDArray[np.int64] = field(init=False, repr=False, default_factory=lambda: np.zeros(0, dtype=np.int64))
    _samples: NDArray[np.float64] = field(init=False, repr=False, default_factory=lambda: np.zeros((0, 3)))
    _hull_prims: list[tuple[int, Primitive]] = field(init=False, repr=False, default_factory=list)

    def __post_init__(self) -> None:
        from scipy.spatial import cKDTree

        t = self.vertices[self.faces]
        area = 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())
        n = int(np.clip(area / 0.0015**2, 2000, 50000))  # ~1.5 mm apart: a part boundary is found to about that
        pts, face = _sample_faces(self.vertices, self.faces, n, seed=self.shape_id)
        # face centroids too: every face (however small) owns at least one sample, so its part is found near it
        cent = self.vertices[self.faces].mean(axis=1)
        pts = np.concatenate([pts, cent])
        face = np.concatenate([face, np.arange(len(self.faces))])
        object.__setattr__(self, "_samples", pts)
        object.__setattr__(self, "_sample_part", self.face_part[face])
        object.__setattr__(self, "_tree", cKDTree(pts))
        # rested_extent reads _surface: the hulls' vertices (they rest on the table) and a sample of the visual surface
        rng = np.random.default_rng(self.shape_id)
        pick = rng.choice(len(pts), size=min(2000, len(pts)), replace=False)
        object.__setattr__(self, "_surface", np.concatenate([*self.hulls, pts[pick]]))
        # the hulls as convex primitives: what code written for the library reads (signed distances, surface samples, the
        # grasp oracle) sees the shape the physics collides with; each hull is filed under the part nearest its centre
        prims = [Primitive("convex", np.eye(4), (), vertices=np.asarray(h, dtype=np.float64)) for h in self.hulls]
        owners = self.part_of(np.array([h.mean(axis=0) for h in self.hulls])) if self.hulls else np.zeros(0, dtype=np.int64)
        object.__setattr__(self, "_hull_prims", [(int(k), p) for k, p in zip(owners, prims, strict=True)])

    @property
    def primitives(self) -> list[tuple[int, Primitive]]:
        """The collision hulls as convex primitives, each with the index of the part nearest its centre."""
        return list(self._hull_prims)

    @property
    def name(self) -> str:
        return f"{FILE_FAMILY}:{Path(self.source).name}"

    @property
    def volume_m3(self) -> float:
        return float(self.closed_volume_m3)

    def part_of(self, points_obj: NDArray[np.float64]) -> NDArray[np.int64]:
        """Index of the part of the surface sample nearest to each (N, 3) object-frame point (a contact, a pixel)."""
        pts = np.atleast_2d(np.asarray(points_obj, dtype=np.float64))
        if len(pts) == 0:
            return np.zeros(0, dtype=np.int64)
        _, idx = self._tree.query(pts)
        return np.asarray(self._sample_part[np.asarray(idx)], dtype=np.int64)

    def label_points(self, n: int = 2000, *, seed: int = 0) -> tuple[NDArray[np.float64], dict[str, NDArray[np.bool_]]]:
        pts, face = _sample_faces(self.vertices, self.faces, n, seed=seed)
        table = {t: np.array([p.labels[t] for p in self.parts], dtype=bool) for t in TASKS}
        return pts, {t: np.asarray(table[t][self.face_part[face]], dtype=bool) for t in TASKS}

    def part_mesh(self, part_index: int) -> tuple[NDArray[np.float32], NDArray[np.uint32], NDArray[np.float32]]:
        """(vertices, triangles, vertex normals) of one part, for a render shape (flat-shaded: three vertices per face)."""
        tris = self.faces[self.face_part == part_index]
        v = self.vertices[tris].reshape(-1, 3)
        n = np.cross(v[1::3] - v[0::3], v[2::3] - v[0::3])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return (v.astype(np.float32), np.arange(len(v), dtype=np.uint32).reshape(-1, 3),
                np.repeat(n, 3, axis=0).astype(np.float32))

    def to_dict(self) -> dict[str, object]:
        d = super().to_dict()
        d.update({"source": self.source, "digest": self.digest[:16], "labelled": self.labelled,
                  "collision": self.collision_source, "hulls": len(self.hulls), "volume_m3": round(self.closed_volume_m3, 8)})
        return d


@dataclass(frozen=True)
class Rejection:
    """A file of an objects folder that is not used, and why."""

    file: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return {"file": self.file, "reason": self.reason}


# --- loading one file --------------------------------------------------------------------------------------------------

@dataclass
class _Piece:
    """A named sub-mesh in the object frame, as loaded (before labels)."""

    name: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    color: tuple[float, float, float] | None


def _trimesh() -> Any:
    try:
        import trimesh
    except ImportError as exc:  # trimesh comes with the sim extra
        raise ConfigError("objects_dir", "loading object files needs trimesh", hint="pip install -e '.[sim]'") from exc
    return trimesh


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _load_pieces(path: Path, T: NDArray[np.float64], scale: NDArray[np.float64], name: str | None = None) -> list[_Piece]:
    """The sub-meshes of a mesh file, scaled then moved by T (object frame <- file frame)."""
    tm = _trimesh()
    try:
        scene = tm.load(str(path), force="scene", process=False, maintain_order=True, split_objects=True, split_groups=True,
                        group_material=False)
    except Exception as exc:  # noqa: BLE001 - any parser failure of a lab's file is reported as that file's problem
        raise MeshObjectError(path, f"cannot be read as a mesh ({type(exc).__name__}: {exc})",
                              hint="export it as OBJ, STL, GLB or PLY") from exc
    nodes = list(scene.graph.nodes_geometry)
    geom_names = [scene.graph[n][1] for n in nodes]
    out = []
    S = np.diag(np.append(np.asarray(scale, dtype=np.float64), 1.0))
    for node, gname in zip(nodes, geom_names, strict=True):
        T_node, _ = scene.graph[node]
        g = scene.geometry[gname]
        if not hasattr(g, "faces") or len(g.faces) == 0:
            continue  # points or lines: nothing to render or collide with
        v = np.asarray(g.vertices, dtype=np.float64)
        v = v @ (T @ S @ np.asarray(T_node))[:3, :3].T + (T @ S @ np.asarray(T_node))[:3, 3]
        color = None
        if getattr(getattr(g, "visual", None), "kind", None) is not None:  # None: the file gives no colour (trimesh's grey)
            try:
                c = np.asarray(g.visual.main_color, dtype=np.float64)[:3] / 255.0
                color = (float(c[0]), float(c[1]), float(c[2]))
            except (AttributeError, ValueError, IndexError):
                color = None
        label = gname if geom_names.count(gname) == 1 else str(node)
        if name is not None:
            label = name if len(nodes) == 1 else f"{name}/{label}"
        out.append(_Piece(label, v, np.asarray(g.faces, dtype=np.int64), color))
    if not out:
        raise MeshObjectError(path, "holds no triangles", hint="export the object's surface as a triangle mesh")
    if path.suffix.lower() == ".obj" and len(out) > 1:
        out = _file_order(path, out)
    return out


def _file_order(path: Path, pieces: list[_Piece]) -> list[_Piece]:
    """OBJ sub-meshes in the order their ``o`` / ``g`` names first appear in the file (trimesh lists them otherwise), so
    that per-face labels count faces in the file's order."""
    first: dict[str, int] = {}
    with path.open(encoding="utf-8", errors="replace") as f:
        for k, line in enumerate(f):
            if line.startswith(("o ", "g ")):
                first.setdefault(line[2:].strip(), k)
    return sorted(pieces, key=lambda p: first.get(p.name.rsplit("/", 1)[-1], len(first) + 1 << 40))


def _concat(pieces: Sequence[_Piece]) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    verts, faces, owner, off = [], [], [], 0
    for i, p in enumerate(pieces):
        verts.append(p.vertices)
        faces.append(p.faces + off)
        owner.append(np.full(len(p.faces), i))
        off += len(p.vertices)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(owner)


def _check_geometry(path: Path, vertices: NDArray[np.float64], faces: NDArray[np.int64], cfg: MeshLoadConfig,
                    *, need_closed: bool) -> Any:
    """The trimesh of the object's surface after the degenerate-mesh checks (open, zero volume, huge)."""
    tm = _trimesh()
    if not np.all(np.isfinite(vertices)):
        raise MeshObjectError(path, "has vertices that are NaN or infinite", hint="re-export the mesh")
    mesh = tm.Trimesh(vertices=vertices, faces=faces, process=True)
    extent = float(np.max(mesh.extents)) if len(mesh.vertices) else 0.0
    if extent > cfg.max_extent_m:
        raise MeshObjectError(path, f"is huge: {extent:.3g} m across after scaling (limit {cfg.max_extent_m} m)",
                              hint=f"is it in millimetres? give it \"scale\": 0.001 in {OBJECTS_FILE} (or the URDF's mesh scale)")
    hull_volume = _points_hull_volume(np.asarray(mesh.vertices))
    if hull_volume < cfg.min_volume_m3:  # flat (all in a plane) or empty: no solid, whether closed or not
        raise MeshObjectError(path, f"has zero volume ({hull_volume:.3g} m^3 inside its convex hull; flat or empty)",
                              hint="give the object a closed surface with thickness")
    if need_closed and not mesh.is_watertight:
        edges = len(tm.grouping.group_rows(mesh.edges_sorted, require_count=1))
        why = (f"{edges} edges border a hole" if edges else "its faces do not close consistently: edges shared by more than "
               "two faces, or neighbours wound opposite ways")
        raise MeshObjectError(path, f"is open ({why}): its volume, mass and convex decomposition are undefined",
                              hint="close the holes (trimesh's fill_holes, Blender's 3D-Print toolbox) or give the URDF collision "
                              "meshes and a mass")
    volume = abs(float(mesh.volume)) if mesh.is_watertight else hull_volume
    if volume < cfg.min_volume_m3:
        raise MeshObjectError(path, f"has zero volume ({volume:.3g} m^3 enclosed; flat or empty)",
                              hint="give the object a closed surface with thickness")
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()  # inside-out faces (a common export mistake): the volume and mass need outward normals
    return mesh


def _decompose(path: Path, digest: str, mesh: Any, cfg: MeshLoadConfig) -> tuple[list[NDArray[np.float64]], str]:
    """Convex hulls of ``mesh`` (object frame): convex pieces as they are, the others through CoACD, cached by ``digest`` (the
    file's bytes and its scale: the hulls are stored in the object frame)."""
    params = {**cfg.coacd_params(), "convex_tolerance": cfg.convex_tolerance, "version": DECOMPOSITION_VERSION}
    key = hashlib.sha256(json.dumps({"file": digest, "params": params}, sort_keys=True).encode()).hexdigest()[:40]
    cache = cfg.cache_path() / f"{key}.npz"
    if cache.is_file():
        try:
            with np.load(cache) as z:
                return [np.asarray(z[k], dtype=np.float64) for k in sorted(z.files, key=lambda s: int(s.split("_")[1]))], "cache"
        except (OSError, ValueError, KeyError) as exc:
            log.warning("%s: unreadable decomposition cache %s (%s): recomputing", path, cache, exc)
    hulls: list[NDArray[np.float64]] = []
    used_coacd = False
    for piece in mesh.split(only_watertight=False):
        hull = piece.convex_hull
        vol = abs(float(piece.volume)) if piece.is_watertight else 0.0
        if hull.volume > 0 and vol >= (1.0 - cfg.convex_tolerance) * hull.volume:
            hulls.append(np.asarray(hull.vertices, dtype=np.float64))
            continue
        used_coacd = True
        hulls += _coacd(path, piece, cfg)
    if used_coacd:  # convex-only files are cheap to redo; only CoACD's work is worth a file
        cache.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache.parent, suffix=".tmp")
        os.close(fd)
        try:
            with open(tmp, "wb") as f:
                np.savez(f, **{f"hull_{i}": h for i, h in enumerate(hulls)})  # type: ignore[arg-type]
            os.replace(tmp, cache)  # atomic: workers decomposing the same file at once never read half a file
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return hulls, "computed" if used_coacd else "convex"


def _coacd(path: Path, piece: Any, cfg: MeshLoadConfig) -> list[NDArray[np.float64]]:
    try:
        import coacd
    except ImportError as exc:
        raise MeshObjectError(path, "is not convex and CoACD (the convex decomposition) is not installed",
                              hint="pip install -e '.[sim]' (coacd), or give a URDF with convex collision meshes") from exc
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(piece.vertices), np.asarray(piece.faces)), **cfg.coacd_params())
    hulls = [np.asarray(v, dtype=np.float64) for v, _ in parts if len(v) >= 4]
    if not hulls:
        raise MeshObjectError(path, "CoACD returned no convex piece", hint="check that the mesh is a closed solid")
    return hulls


def _points_hull_volume(points: NDArray[np.float64]) -> float:
    """Volume of the convex hull of the points; 0 when they lie in a plane (or there are fewer than 4)."""
    from scipy.spatial import ConvexHull, QhullError

    if len(points) < 4:
        return 0.0
    try:
        return float(ConvexHull(points).volume)
    except QhullError:  # coplanar or collinear: no hull with volume
        return 0.0


def _hull_volume(hulls: Sequence[NDArray[np.float64]]) -> float:
    from scipy.spatial import ConvexHull

    return float(sum(ConvexHull(h).volume for h in hulls))


# --- URDF ---------------------------------------------------------------------------------------------------------------

def _origin(el: ET.Element | None) -> NDArray[np.float64]:
    if el is None:
        return np.eye(4)
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    return make_pose(rpy_to_matrix(*rpy), xyz)


def _resolve_mesh(urdf: Path, filename: str) -> Path:
    """A URDF mesh reference: relative to the URDF, absolute, file://, or package://<pkg>/<rest> looked up beside the URDF."""
    name = filename[len("file://"):] if filename.startswith("file://") else filename
    tries = [Path(name) if os.path.isabs(name) else urdf.parent / name]
    if filename.startswith("package://"):
        rest = filename[len("package://"):].split("/", 1)
        rel = rest[1] if len(rest) == 2 else rest[0]
        tries = [d / rel for d in (urdf.parent, urdf.parent.parent, urdf.parent.parent.parent)] + [urdf.parent / filename[10:]]
    for p in tries:
        if p.is_file():
            return p
    raise MeshObjectError(urdf, f"refers to the mesh {filename!r}, which is not there (looked for {[str(t) for t in tries]})",
                          hint="give mesh filenames relative to the URDF")


def _geometry_pieces(urdf: Path, geom: ET.Element, T: NDArray[np.float64], name: str,
                     scale: float) -> tuple[list[_Piece], list[Path]]:
    tm = _trimesh()
    mesh_el = geom.find("mesh")
    if mesh_el is not None:
        path = _resolve_mesh(urdf, mesh_el.get("filename", ""))
        s = np.array([float(v) for v in mesh_el.get("scale", "1 1 1").split()]) * scale
        if s.shape != (3,):
            raise MeshObjectError(urdf, f"mesh scale {mesh_el.get('scale')!r} is not three numbers")
        return _load_pieces(path, T, s, name), [path]
    if (box := geom.find("box")) is not None:
        m = tm.creation.box(extents=[float(v) * scale for v in box.get("size", "0 0 0").split()])
    elif (cyl := geom.find("cylinder")) is not None:
        m = tm.creation.cylinder(radius=float(cyl.get("radius", 0)) * scale, height=float(cyl.get("length", 0)) * scale)
    elif (sph := geom.find("sphere")) is not None:
        m = tm.creation.icosphere(subdivisions=3, radius=float(sph.get("radius", 0)) * scale)
    else:
        raise MeshObjectError(urdf, f"link geometry {name!r} is none of mesh, box, cylinder, sphere")
    v = np.asarray(m.vertices) @ T[:3, :3].T + T[:3, 3]
    return [_Piece(name, v, np.asarray(m.faces, dtype=np.int64), None)], []


def _parse_urdf(path: Path, scale: float) -> tuple[list[_Piece], list[_Piece], Inertial | None, list[Path]]:
    """(visual pieces, collision pieces, combined inertial, mesh files used) of a rigid URDF, in its root link's frame."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MeshObjectError(path, f"is not valid XML ({exc})") from exc
    links = {ln.get("name", ""): ln for ln in root.findall("link")}
    if not links:
        raise MeshObjectError(path, "has no <link>", hint="one object per URDF: a robot with one rigid link (or fixed joints)")
    parent_of: dict[str, tuple[str, NDArray[np.float64]]] = {}
    for j in root.findall("joint"):
        if j.get("type") != "fixed":
            raise MeshObjectError(path, f"joint {j.get('name')!r} is {j.get('type')!r}: articulated objects are not supported",
                                  hint="make every joint fixed (one rigid object per URDF)")
        p, c = j.find("parent"), j.find("child")
        if p is None or c is None:
            raise MeshObjectError(path, f"joint {j.get('name')!r} lacks its parent or child")
        parent_of[c.get("link", "")] = (p.get("link", ""), _origin(j.find("origin")))
    roots = [n for n in links if n not in parent_of]
    if len(roots) != 1:
        raise MeshObjectError(path, f"has {len(roots)} root links {roots}: its links are not one rigid tree")

    def T_root(link: str, depth: int = 0) -> NDArray[np.float64]:
        if link not in parent_of:
            return np.eye(4)
        if depth > len(links):
            raise MeshObjectError(path, "its joints form a loop")
        parent, T = parent_of[link]
        return T_root(parent, depth + 1) @ T

    def scaled(T: NDArray[np.float64]) -> NDArray[np.float64]:
        T = T.copy()
        T[:3, 3] *= scale
        return T

    visual: list[_Piece] = []
    collision: list[_Piece] = []
    files: list[Path] = []
    masses: list[tuple[float, NDArray[np.float64], NDArray[np.float64]]] = []
    for lname, ln in links.items():
        # the object is the URDF scaled about its root frame: every offset (joint, origin) grows with it, rotations do not
        T_link = scaled(T_root(lname))
        vis = ln.findall("visual")
        for k, el in enumerate(vis):
            geom = el.find("geometry")
            if geom is None:
                continue
            nm = el.get("name") or (lname if len(vis) == 1 else f"{lname}:{k}")
            pieces, used = _geometry_pieces(path, geom, T_link @ scaled(_origin(el.find("origin"))), nm, scale)
            visual += pieces
            files += used
        for k, el in enumerate(ln.findall("collision")):
            geom = el.find("geometry")
            if geom is None:
                continue
            pieces, used = _geometry_pieces(path, geom, T_link @ scaled(_origin(el.find("origin"))), f"{lname}:collision{k}", scale)
            collision += pieces
            files += used
        inert = ln.find("inertial")
        if inert is not None and inert.find("mass") is not None:
            m = float(inert.find("mass").get("value", "0"))  # type: ignore[union-attr]
            T_c = T_link @ scaled(_origin(inert.find("origin")))
            inertia = np.zeros((3, 3))
            iel = inert.find("inertia")
            if iel is not None:
                g = {k: float(iel.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
                inertia = np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]], [g["ixz"], g["iyz"], g["izz"]]])
                inertia = inertia * scale**2  # a scaled object keeps its mass: the moments grow with the square of its size
            masses.append((m, T_c[:3, 3], T_c[:3, :3] @ inertia @ T_c[:3, :3].T))
    if not visual:
        raise MeshObjectError(path, "has no <visual> geometry", hint="give each link a <visual> mesh (it is rendered and labelled)")
    return visual, collision, _combine_inertials(path, masses), files


def _combine_inertials(path: Path, masses: list[tuple[float, NDArray[np.float64], NDArray[np.float64]]]) -> Inertial | None:
    """One rigid body's mass properties from the links' (parallel-axis theorem); None when the URDF gives no mass."""
    if not masses:
        return None
    total = sum(m for m, _, _ in masses)
    if not total > 0:
        raise MeshObjectError(path, f"its <inertial> masses sum to {total} kg", hint="give each link a positive mass")
    com = sum(m * c for m, c, _ in masses) / total
    inertia = np.zeros((3, 3))
    for m, c, Ic in masses:
        d = c - com
        inertia += Ic + m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    if not np.any(inertia):
        return Inertial(mass_kg=float(total), com_m=np.asarray(com), R_object_principal=np.eye(3), principal_kg_m2=np.zeros(3))
    w, R = np.linalg.eigh(inertia)
    if np.linalg.det(R) < 0:
        R[:, 0] = -R[:, 0]
    if np.any(w <= 0):
        raise MeshObjectError(path, f"its inertia tensor is not positive definite (principal moments {w})",
                              hint="fix the <inertia> values or leave them out (they are then computed from the collision shape)")
    return Inertial(mass_kg=float(total), com_m=np.asarray(com), R_object_principal=R, principal_kg_m2=w)


# --- labels ---------------------------------------------------------------------------------------------------------------

def labels_path(object_file: str | Path) -> Path:
    p = Path(object_file)
    return p.with_name(p.stem + LABELS_SUFFIX)


def _task_row(path: Path, where: str, row: Any) -> dict[str, bool]:
    if not isinstance(row, Mapping):
        raise MeshObjectError(path, f"{where} must map each task to true or false, got {row!r}")
    missing = [t for t in TASKS if t not in row]
    unknown = [k for k in row if k not in TASKS]
    if missing or unknown:
        raise MeshObjectError(path, f"{where}: {'missing tasks ' + str(missing) if missing else ''}"
                              f"{' unknown tasks ' + str(unknown) if unknown else ''}", hint=f"give one boolean per task {list(TASKS)}")
    for t in TASKS:
        if not isinstance(row[t], bool):
            raise MeshObjectError(path, f"{where}.{t} must be true or false, got {row[t]!r}")
    return {t: bool(row[t]) for t in TASKS}


def _apply_labels(path: Path | None, pieces: Sequence[_Piece], owner: NDArray[np.int64],
                  ) -> tuple[list[tuple[str, dict[str, bool], tuple[float, float, float] | None]], NDArray[np.int64]]:
    """Parts (name, labels, colour) and each face's part, from a labels file (or carry-only without one)."""
    n_faces = len(owner)
    if path is None:
        return [("object", dict(CARRY_ONLY), pieces[0].color)], np.zeros(n_faces, dtype=np.int64)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise MeshObjectError(path, f"is not readable JSON ({exc})") from exc
    if not isinstance(doc, Mapping) or (("parts" in doc) == ("faces" in doc)):
        raise MeshObjectError(path, "must hold exactly one of \"parts\" (per named sub-mesh) or \"faces\" (per face)",
                              hint="see docs/objects.md")
    if "parts" in doc:
        given = doc["parts"]
        names = list(dict.fromkeys(p.name for p in pieces))  # sub-meshes of one name are one part
        piece_part = np.array([names.index(p.name) for p in pieces], dtype=np.int64)
        colors = [next(p.color for p in pieces if p.name == n) for n in names]
        if not isinstance(given, Mapping):
            raise MeshObjectError(path, "\"parts\" must map sub-mesh names to task labels")
        unknown = [k for k in given if k not in names]
        unlabelled = [n for n in names if n not in given]
        if unknown or unlabelled:
            raise MeshObjectError(path, (f"names sub-meshes the object lacks {unknown}; " if unknown else "")
                                  + (f"leaves sub-meshes unlabelled {unlabelled}; " if unlabelled else "")
                                  + f"the object's sub-meshes are {names}", hint="label every sub-mesh by its name")
        parts = [(n, _task_row(path, f"parts.{n}", given[n]), colors[i]) for i, n in enumerate(names)]
        return parts, piece_part[np.asarray(owner, dtype=np.int64)]
    faces = doc["faces"]
    if not isinstance(faces, Mapping) or set(faces) != set(TASKS):
        raise MeshObjectError(path, f"\"faces\" must map every task {list(TASKS)} to a list of one boolean (or 0/1) per face")
    cols = []
    for t in TASKS:
        col = faces[t]
        if not isinstance(col, list) or len(col) != n_faces or not all(isinstance(x, (bool, int)) and x in (0, 1) for x in col):
            raise MeshObjectError(path, f"faces.{t} must list {n_faces} booleans (one per face, in the file's order), got "
                                  f"{len(col) if isinstance(col, list) else type(col).__name__}")
        cols.append(np.asarray(col, dtype=bool))
    table = np.stack(cols, axis=1)
    combos, face_part = np.unique(table, axis=0, return_inverse=True)
    parts = [("faces:" + ("+".join(t for t, on in zip(TASKS, c, strict=True) if on) or "none"), dict(zip(TASKS, map(bool, c), strict=True)),
              None) for c in combos]
    return parts, np.asarray(face_part, dtype=np.int64).ravel()


# --- rest poses and the pinch ---------------------------------------------------------------------------------------------

def _rest_rotations(mesh: Any, cfg: MeshLoadConfig) -> list[NDArray[np.float64]]:
    """The authored orientation when it is stable, then the likeliest distinct other stable poses (R_world_object)."""
    tm = _trimesh()
    hull = mesh.convex_hull
    transforms, probs = tm.poses.compute_stable_poses(hull, n_samples=1)
    groups: list[tuple[NDArray[np.float64], NDArray[np.float64], float]] = []  # (up in the object frame, R, probability)
    for T, p in zip(transforms, probs, strict=True):
        R = np.asarray(T)[:3, :3]
        up = R.T @ np.array([0.0, 0.0, 1.0])
        for k, (u, R0, p0) in enumerate(groups):
            if float(u @ up) > math.cos(math.radians(20.0)):  # the same face down (a rounded side's facets merge)
                groups[k] = (u, R0, p0 + float(p))
                break
        else:
            groups.append((up, R, float(p)))
    groups.sort(key=lambda g: -g[2])
    out: list[NDArray[np.float64]] = []
    if any(float(u[2]) > math.cos(math.radians(20.0)) and p >= cfg.min_rest_probability for u, _, p in groups):
        out.append(np.eye(3))  # labs author their meshes upright: keep that pose exact (not a yawed copy)
    for u, R, p in groups:
        if len(out) >= cfg.max_rest_poses or p < cfg.min_rest_probability:
            break
        if float(u[2]) > math.cos(math.radians(20.0)) and out and np.allclose(out[0], np.eye(3)):
            continue
        out.append(R)
    return out or [np.eye(3)]


def _min_width(xy: NDArray[np.float64]) -> float:
    """Narrowest width of a 2-D point set over directions (1 degree steps)."""
    a = np.deg2rad(np.arange(0.0, 180.0, 1.0))
    proj = xy @ np.stack([np.cos(a), np.sin(a)])
    return float(np.min(np.ptp(proj, axis=0)))


def pinch_problem(points: NDArray[np.float64], rests: Sequence[NDArray[np.float64]], cfg: MeshLoadConfig) -> str | None:
    """Why the 3-Finger pinch cannot take this object (None when it can, in some rest pose)."""
    extent = float(np.max(np.ptp(points, axis=0)))
    if extent < cfg.pinch_min_extent_m:
        return f"too small for the 3-Finger pinch: {100 * extent:.1f} cm across (the pads need {100 * cfg.pinch_min_extent_m:.0f} cm)"
    widths, heights = [], []
    for R in rests:
        p = points @ np.asarray(R).T
        widths.append(_min_width(p[:, :2]))
        heights.append(float(np.ptp(p[:, 2])))
    ok = [w <= cfg.pinch_max_width_m and h >= cfg.pinch_min_height_m for w, h in zip(widths, heights, strict=True)]
    if any(ok):
        return None
    if min(widths) > cfg.pinch_max_width_m:
        return (f"too large for the 3-Finger pinch: {100 * min(widths):.1f} cm wide in its narrowest rest pose "
                f"(the pinch takes up to {100 * cfg.pinch_max_width_m:.0f} cm)")
    return (f"too flat for the 3-Finger pinch: {1000 * max(heights):.1f} mm high at most at rest "
            f"(the fingertips need {1000 * cfg.pinch_min_height_m:.0f} mm)")


# --- the loader -----------------------------------------------------------------------------------------------------------

def _object_options(path: Path, options: Mapping[str, Any] | None, cfg: MeshLoadConfig) -> dict[str, float | None]:
    opts = dict(options or {})
    unknown = [k for k in opts if k not in OBJECT_KEYS]
    if unknown:
        raise MeshObjectError(path, f"{OBJECTS_FILE} gives unknown keys {unknown}", hint=f"known: {list(OBJECT_KEYS)}")
    out: dict[str, float | None] = {"scale": cfg.default_scale, "mass_kg": None, "density_kg_m3": cfg.default_density_kg_m3,
                                    "friction": cfg.default_friction}
    for k, v in opts.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise MeshObjectError(path, f"{OBJECTS_FILE}: {k} must be a positive number, got {v!r}")
        out[k] = float(v)
    return out


def load_mesh_object(path: str | Path, *, options: Mapping[str, Any] | None = None, config: MeshLoadConfig | None = None,
                     labels: str | Path | None = None, held_out: bool = False) -> MeshObjectSpec:
    """One object from a URDF or a bare mesh file; ``options``: its objects.json entry (scale, mass_kg, density_kg_m3,
    friction); ``labels``: its labels file (default: ``<stem>.labels.json`` beside it, when there). Degenerate files raise
    :class:`MeshObjectError` naming the file."""
    cfg = config if config is not None else MeshLoadConfig()
    p = Path(path)
    if not p.is_file():
        raise MeshObjectError(p, "does not exist", hint="check the path")
    suffix = p.suffix.lower()
    if suffix not in (*MESH_SUFFIXES, URDF_SUFFIX):
        raise MeshObjectError(p, f"has an unknown type {suffix!r}", hint=f"use a URDF or one of {list(MESH_SUFFIXES)}")
    opts = _object_options(p, options, cfg)
    scale = float(opts["scale"])  # type: ignore[arg-type]
    h = hashlib.sha256(_digest(p).encode())
    inertial = None
    if suffix == URDF_SUFFIX:
        visual, collision, inertial, files = _parse_urdf(p, scale)
        for f in files:  # the object changes when its meshes do: they are part of its digest
            h.update(_digest(f).encode())
    else:
        visual = _load_pieces(p, np.eye(4), np.full(3, scale))
        collision = []
    digest = h.hexdigest()
    vertices, faces, owner = _concat(visual)
    if collision:
        cv, cf, _ = _concat(collision)
        _check_geometry(p, vertices, faces, cfg, need_closed=False)
        col_mesh = _check_geometry(p, cv, cf, cfg, need_closed=False)
        hulls, source = _decompose(p, f"{digest}:{scale!r}:collision", col_mesh, cfg)
        source = "urdf" if source == "convex" else source
        mesh = col_mesh
    else:
        mesh = _check_geometry(p, vertices, faces, cfg, need_closed=True)
        hulls, source = _decompose(p, f"{digest}:{scale!r}", mesh, cfg)
    closed = abs(float(mesh.volume)) if mesh.is_watertight else _hull_volume(hulls)
    rests = _rest_rotations(mesh, cfg)
    lp = Path(labels) if labels is not None else labels_path(p)
    if labels is not None and not lp.is_file():
        raise MeshObjectError(lp, "does not exist")
    part_rows, face_part = _apply_labels(lp if lp.is_file() else None, visual, owner)
    sid = zlib.crc32(digest.encode()) & 0x7FFFFFFF
    rng = np.random.default_rng(sid)
    parts = tuple(Part(name, (), labels_, color if color is not None else _color(rng)) for name, labels_, color in part_rows)
    mass = inertial.mass_kg if inertial is not None else opts["mass_kg"]
    if mass is None:
        mass = float(opts["density_kg_m3"]) * closed  # type: ignore[arg-type]
    return MeshObjectSpec(family=FILE_FAMILY, shape_id=sid, parts=parts, mass_kg=float(mass), friction=float(opts["friction"]),  # type: ignore[arg-type]
                          rest_rotations=tuple(rests), held_out=held_out, source=str(p), digest=digest, vertices=vertices,
                          faces=faces, face_part=face_part, hulls=tuple(hulls), closed_volume_m3=closed, collision_source=source,
                          labelled=lp.is_file(), inertial=inertial)


def _color(rng: np.random.Generator) -> tuple[float, float, float]:
    c = rng.uniform(0.2, 0.9, 3)
    return (float(c[0]), float(c[1]), float(c[2]))


def _sample_faces(vertices: NDArray[np.float64], faces: NDArray[np.int64], n: int, *, seed: int
                  ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """``n`` area-uniform surface points and the face each lies on."""
    rng = np.random.default_rng(seed)
    t = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    prob = area / area.sum() if area.sum() > 0 else np.full(len(faces), 1.0 / len(faces))
    k = rng.choice(len(faces), size=n, p=prob)
    u, v = rng.uniform(size=(2, n))
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    tk = t[k]
    return tk[:, 0] + u[:, None] * (tk[:, 1] - tk[:, 0]) + v[:, None] * (tk[:, 2] - tk[:, 0]), np.asarray(k, dtype=np.int64)


# --- a folder of objects --------------------------------------------------------------------------------------------------

def _read_objects_file(root: Path) -> dict[str, Any]:
    path = root / OBJECTS_FILE
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise MeshObjectError(path, f"is not readable JSON ({exc})") from exc
    if not isinstance(doc, Mapping) or any(k not in ("default", "files", "test") for k in doc):
        raise MeshObjectError(path, "must be a mapping with the keys \"default\", \"files\" and \"test\" (each optional)",
                              hint="see docs/objects.md")
    return dict(doc)


def object_files(objects_dir: str | Path) -> list[Path]:
    """The object files at the top of a folder: URDFs and the bare meshes no URDF of the folder refers to, sorted."""
    root = Path(objects_dir)
    if not root.is_dir():
        raise ConfigError("objects_dir", f"{root} is not a directory", hint="give a folder of URDF / OBJ / STL / GLB files")
    urdfs = sorted(p for p in root.iterdir() if p.is_file() and p.suffix.lower() == URDF_SUFFIX)
    referenced: set[Path] = set()
    for u in urdfs:
        try:
            for m in ET.parse(u).getroot().iter("mesh"):
                try:
                    referenced.add(_resolve_mesh(u, m.get("filename", "")).resolve())
                except MeshObjectError:
                    pass  # reported when the URDF itself is loaded
        except ET.ParseError:
            pass  # likewise
    meshes = sorted(p for p in root.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES and p.resolve() not in referenced)
    return sorted([*urdfs, *meshes])


_MEMO: dict[tuple[Any, ...], MeshObjectSpec] = {}  # folder loads of this process (a benchmark builds several worlds)


def _load_memo(path: Path, options: Mapping[str, Any], cfg: MeshLoadConfig, held_out: bool) -> MeshObjectSpec:
    """load_mesh_object, remembered per process while the file and its labels file are unchanged (size and mtime)."""
    def stamp(p: Path) -> tuple[int, int] | None:
        return (p.stat().st_mtime_ns, p.stat().st_size) if p.is_file() else None

    key = (str(path.resolve()), stamp(path), stamp(labels_path(path)), json.dumps(dict(options), sort_keys=True), cfg, held_out)
    if key not in _MEMO:
        if len(_MEMO) > 256:
            _MEMO.clear()
        _MEMO[key] = load_mesh_object(path, options=options, config=cfg, held_out=held_out)
    return _MEMO[key]


class FileObjectLibrary:
    """The objects of a folder: loads every file once, keeps the rejected ones with their reasons, draws from a split.

    ``split``: "train" draws only files that are not test files, "test" only test files, "all" any (see the module doc)."""

    def __init__(self, objects_dir: str | Path, *, split: str = "all", held_out_every: int = 5,
                 config: MeshLoadConfig | None = None) -> None:
        if split not in SPLITS:
            raise ConfigError("split", f"must be one of {list(SPLITS)}, got {split!r}")
        check_int("held_out_every", held_out_every, low=1)
        self.root = Path(objects_dir)
        self.split = split
        self.config = config if config is not None else MeshLoadConfig()
        meta = _read_objects_file(self.root) if self.root.is_dir() else {}
        files = object_files(self.root)
        if not files:
            raise ConfigError("objects_dir", f"{self.root} holds no URDF, OBJ, STL, GLB or PLY file at its top level",
                              hint="put one file per object in the folder (docs/objects.md)")
        test_names = meta.get("test")
        if test_names is not None and (not isinstance(test_names, list) or not all(isinstance(n, str) for n in test_names)):
            raise MeshObjectError(self.root / OBJECTS_FILE, "\"test\" must list file names")
        names = {f.name for f in files}
        if test_names is not None and (missing := [n for n in test_names if n not in names]):
            raise MeshObjectError(self.root / OBJECTS_FILE, f"\"test\" names files the folder lacks: {missing}")
        defaults = meta.get("default", {})
        per_file = meta.get("files", {})
        if not isinstance(defaults, Mapping) or not isinstance(per_file, Mapping):
            raise MeshObjectError(self.root / OBJECTS_FILE, "\"default\" and \"files\" must be mappings")
        if missing := [n for n in per_file if n not in names]:
            raise MeshObjectError(self.root / OBJECTS_FILE, f"\"files\" names files the folder lacks: {missing}")
        self.objects: list[MeshObjectSpec] = []  # loaded and pinchable, every split
        self.rejected: list[Rejection] = []
        for f in files:
            held = f.name in test_names if test_names is not None else zlib.crc32(f.name.encode()) % held_out_every == 0
            try:
                spec = _load_memo(f, {**defaults, **per_file.get(f.name, {})}, self.config, held)
            except MeshObjectError as exc:
                self.rejected.append(Rejection(f.name, exc.problem + (f" (fix: {exc.hint})" if exc.hint else "")))
                log.warning("%s", exc)
                continue
            problem = pinch_problem(spec.surface_points(), spec.rest_rotations, self.config)
            if problem is not None:
                self.rejected.append(Rejection(f.name, problem))
                log.warning("object file %s: %s", f, problem)
                continue
            self.objects.append(spec)
        self.drawable = [o for o in self.objects if split == "all" or o.held_out == (split == "test")]
        if not self.drawable:
            why = "; ".join(f"{r.file}: {r.reason}" for r in self.rejected) or "none was rejected"
            raise ConfigError("objects_dir", f"{self.root} has no usable object in the {split!r} split "
                              f"({len(self.objects)} loaded in all splits; rejected: {why})",
                              hint="add objects, fix the rejected ones, or choose the split in objects.json's \"test\" list")

    def __str__(self) -> str:
        return f"FileObjectLibrary({self.root}, split={self.split}, {len(self.drawable)} objects)"

    def sample(self, rng: np.random.Generator, *, family: str | None = None) -> MeshObjectSpec:
        if family is not None and family != FILE_FAMILY:
            raise ConfigError("family", f"file objects are of the family {FILE_FAMILY!r}, not {family!r}")
        return self.drawable[int(rng.integers(len(self.drawable)))]

    def report(self) -> dict[str, Any]:
        """What the folder gave: the objects drawn from, those of the other split, the rejected files with reasons."""
        return {"objects_dir": str(self.root), "split": self.split,
                "objects_loaded": [Path(o.source).name for o in self.drawable],
                "objects_other_split": [Path(o.source).name for o in self.objects if o not in self.drawable],
                "objects_rejected": [r.to_dict() for r in self.rejected]}


class MixedLibrary:
    """File objects and procedural library objects together: each draw picks one of the two with equal chance."""

    def __init__(self, files: FileObjectLibrary, library: Any) -> None:
        self.files = files
        self.library = library

    def sample(self, rng: np.random.Generator, *, family: str | None = None) -> ObjectSpec:
        if family == FILE_FAMILY or (family is None and rng.uniform() < 0.5):
            return self.files.sample(rng)
        spec: ObjectSpec = self.library.sample(rng, family=family)
        return spec

    def report(self) -> dict[str, Any]:
        return {**self.files.report(), "mixed_with_library": True}


def object_source(objects_dir: str, *, split: str, held_out_every: int, library: Any, mix: bool,
                  config: MeshLoadConfig | None = None) -> FileObjectLibrary | MixedLibrary:
    """What a world draws its objects from when it is given an objects folder (mixed with ``library`` when ``mix``)."""
    files = FileObjectLibrary(objects_dir, split=split, held_out_every=held_out_every, config=config)
    return MixedLibrary(files, library) if mix else files


def objects_report(library: Any) -> dict[str, Any]:
    """The folder's report of a world's object source ({} for the procedural library alone)."""
    report = getattr(library, "report", None)
    return dict(report()) if callable(report) else {}


# --- building in SAPIEN ----------------------------------------------------------------------------------------------------

def attach_mesh_shapes(sapien: Any, spec: MeshObjectSpec, body: Any, render: Any, material: Any, render_material: Any, *,
                       mass_kg: float | None = None) -> list[tuple[Any, int]]:
    """Collision hulls onto ``body``, one render shape per part onto ``render`` (when not None); ``render_material(k)``
    gives part k's material; ``mass_kg`` overrides the spec's mass (a randomizing regime). Returns [(render shape, part)]."""
    mass = spec.mass_kg if mass_kg is None else float(mass_kg)
    density = mass / max(_hull_volume(spec.hulls), 1e-12)
    ones = np.ones(3, dtype=np.float32)
    for hull in spec.hulls:
        shape = sapien.physx.PhysxCollisionShapeConvexMesh(vertices=np.asarray(hull, dtype=np.float32), scale=ones, material=material)
        shape.set_density(density)
        body.attach(shape)
    inertial = spec.inertial
    if inertial is not None and np.all(inertial.principal_kg_m2 > 0):
        from hal.geometry import matrix_to_quat_wxyz

        # the file's mass properties replace those PhysX computed from the hulls (another mass scales the moments with it)
        body.set_mass(mass)
        body.set_cmass_local_pose(sapien.Pose(np.asarray(inertial.com_m, dtype=np.float32),
                                              np.asarray(matrix_to_quat_wxyz(inertial.R_object_principal), dtype=np.float32)))
        body.set_inertia(np.asarray(inertial.principal_kg_m2 * mass / inertial.mass_kg, dtype=np.float32))
    out: list[tuple[Any, int]] = []
    if render is None:
        return out
    for k in range(len(spec.parts)):
        if not np.any(spec.face_part == k):
            continue
        v, tris, n = spec.part_mesh(k)
        vis = sapien.render.RenderShapeTriangleMesh(v, tris, n, np.zeros((len(v), 2), dtype=np.float32), render_material(k))
        render.attach(vis)
        out.append((vis, k))
    return out


__all__ = ["FILE_FAMILY", "FileObjectLibrary", "Inertial", "LABELS_SUFFIX", "MeshLoadConfig", "MeshObjectError", "MeshObjectSpec",
           "MixedLibrary", "OBJECTS_FILE", "Rejection", "attach_mesh_shapes", "labels_path", "load_mesh_object", "object_files",
           "object_source", "objects_report", "pinch_problem"]
