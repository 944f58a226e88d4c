"""Objects from files (hal.sim.mesh_objects): URDF and bare meshes load, settle and render; the convex decomposition is cached;
labels files drive the task maps and the oracle's parts; degenerate files and unpinchable objects are reported by name."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from hal.errors import ConfigError
from hal.geometry import invert, transform_points
from hal.registry import create
from hal.sim.camera import SimDepthCamera
from hal.sim.config import SimWorldConfig
from hal.sim.grasp_oracle import object_sdf
from hal.sim.mesh_objects import (
    FileObjectLibrary,
    MeshLoadConfig,
    MeshObjectError,
    MeshObjectSpec,
    load_mesh_object,
)
from hal.sim.world import SimWorld
from hal.tasks import TASKS
from tests.hal.sim.conftest import at

DATA = Path(__file__).resolve().parents[2] / "data" / "objects"

pytestmark = [pytest.mark.sim]


@pytest.fixture(scope="module")
def cache_home(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache-home")  # stands for $XDG_CACHE_HOME: the mug is decomposed once per module


@pytest.fixture(scope="module")
def cache_dir(cache_home: Path) -> Path:
    return cache_home / "vtgrasp" / "convex"  # MeshLoadConfig's default place under $XDG_CACHE_HOME


@pytest.fixture(scope="module")
def library(cache_dir: Path) -> FileObjectLibrary:
    return FileObjectLibrary(DATA, split="all", config=MeshLoadConfig(cache_dir=str(cache_dir)))


def _spec(library: FileObjectLibrary, name: str) -> MeshObjectSpec:
    return next(o for o in library.objects if Path(o.source).name == name)


@pytest.fixture()
def world(render_world: SimWorld) -> SimWorld:
    return render_world  # the session's rendering world (shaders compile once per process); reset() takes given objects


def _camera(world: SimWorld) -> SimDepthCamera:
    cam = create("camera", {"type": "sim", "noise": "none"}, world=world)
    assert isinstance(cam, SimDepthCamera)
    cam.connect()
    return cam


# --- loading -------------------------------------------------------------------------------------------------------------

def test_folder_report_lists_loaded_and_rejected_files_with_reasons(library: FileObjectLibrary) -> None:
    rep = library.report()
    assert sorted(rep["objects_loaded"]) == ["bottle.obj", "box_mm.stl", "can.urdf", "mug.obj"]
    reasons = {r["file"]: r["reason"] for r in rep["objects_rejected"]}
    assert set(reasons) == {"bead.glb", "crate.obj"}  # meshes/*.obj are the URDF's, not objects of their own
    assert "too small for the 3-Finger pinch" in reasons["bead.glb"]
    assert "too large for the 3-Finger pinch" in reasons["crate.obj"] and "25.0 cm" in reasons["crate.obj"]


def test_splits_are_by_file(cache_dir: Path) -> None:
    cfg = MeshLoadConfig(cache_dir=str(cache_dir))
    test = FileObjectLibrary(DATA, split="test", config=cfg).report()["objects_loaded"]
    train = FileObjectLibrary(DATA, split="train", config=cfg).report()["objects_loaded"]
    assert test == ["bottle.obj"]  # objects.json's "test" list
    assert sorted(train) == ["box_mm.stl", "can.urdf", "mug.obj"] and not set(train) & set(test)
    rng = np.random.default_rng(0)
    lib = FileObjectLibrary(DATA, split="train", config=cfg)
    assert {Path(lib.sample(rng).source).name for _ in range(40)} == set(train)


def test_urdf_honours_scale_origin_mass_and_inertia(library: FileObjectLibrary) -> None:
    can = _spec(library, "can.urdf")
    lo, hi = can.vertices.min(axis=0), can.vertices.max(axis=0)
    # meshes in millimetres with URDF scale 0.001: a 66 mm x 118 mm can; its visual origin 2 cm below the link frame
    assert np.allclose(hi - lo, [0.066, 0.066, 0.118], atol=1e-3)
    assert lo[2] == pytest.approx(-0.02, abs=1e-6)
    assert can.mass_kg == pytest.approx(0.35) and can.inertial is not None
    assert np.allclose(sorted(can.inertial.principal_kg_m2), [0.00019, 0.00045, 0.00045])
    assert np.allclose(can.inertial.com_m, [0, 0, 0.039])
    assert can.collision_source == "urdf" and len(can.hulls) == 1  # its own (convex) collision mesh, not a decomposition
    assert [p.name for p in can.parts] == ["body", "top"] and can.supports("open")
    box = _spec(library, "box_mm.stl")  # objects.json: scale 0.001, mass 0.12 kg, friction 0.9
    assert np.allclose(np.ptp(box.vertices, axis=0), [0.06, 0.04, 0.1]) and box.mass_kg == pytest.approx(0.12)
    assert box.friction == pytest.approx(0.9)
    mug = _spec(library, "mug.obj")  # no mass given: the default density times the closed volume
    assert mug.mass_kg == pytest.approx(400.0 * mug.volume_m3) and mug.collision_source in ("computed", "cache")
    assert len(mug.hulls) > 3  # the hollow cup is not convex: it was decomposed


def test_urdf_and_bare_obj_load_settle_and_render(world: SimWorld, library: FileObjectLibrary) -> None:
    can, mug = _spec(library, "can.urdf"), _spec(library, "mug.obj")
    world.reset(5, objects=[(can, at(0.45, -0.08)), (mug, at(0.55, 0.08, 0.5))])
    assert [o.spec.name for o in world.objects] == ["file:can.urdf", "file:mug.obj"]
    for o in world.objects:  # settled upright on the table top, at rest, where they were put
        T = o.pose()
        assert T[2, 2] > 0.99 and np.linalg.norm(o.body.linear_velocity) < 0.02
        lowest = transform_points(T, o.spec.vertices)[:, 2].min()
        assert abs(lowest) < 0.004
    assert world.objects[0].body.mass == pytest.approx(0.35, rel=1e-3)  # the URDF's inertial reached PhysX
    assert [len(o.body.collision_shapes) for o in world.objects] == [len(can.hulls), len(mug.hulls)]  # the hulls, once
    assert sorted(world.objects[0].body.inertia) == pytest.approx([0.00019, 0.00045, 0.00045], rel=1e-3)
    cam = _camera(world)
    try:
        f = cam.capture()
        obj = cam.object_mask()
        for k, o in enumerate(world.objects):
            m = (obj == k) & f.valid
            assert m.sum() > 500
            v, u = np.nonzero(m)
            K = f.intrinsics.K
            z = f.depth_m[v, u].astype(np.float64)
            pts = transform_points(f.T_world_camera, np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1))
            local = transform_points(invert(o.pose()), pts)
            surface = trimesh.Trimesh(o.spec.vertices, o.spec.faces, process=False)
            _, d, _ = trimesh.proximity.closest_point_naive(surface, local[:: max(1, len(local) // 300)])  # on the file's surface
            assert np.percentile(d, 95) < 0.002
        assert f.rgb is not None and f.rgb[obj == 1].std() > 1.0
    finally:
        cam.close()


def test_world_config_objects_dir_draws_file_objects(cache_home: Path, library: FileObjectLibrary,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import coacd

    monkeypatch.setenv("XDG_CACHE_HOME", str(cache_home))
    monkeypatch.setattr(coacd, "run_coacd", None)  # the world's own loading finds the module's decompositions in the cache
    w = SimWorld(SimWorldConfig(render=False, objects_dir=str(DATA), objects_split="all", n_objects=(2, 3)))
    try:
        names = {o["name"] for s in (1, 2, 3) for o in w.reset(s).objects}
        assert names and all(n.startswith("file:") for n in names)
        mixed = SimWorld(SimWorldConfig(render=False, objects_dir=str(DATA), objects_split="all", mix_library=True,
                                        n_objects=(4, 4)))
        families = {o["family"] for s in range(6) for o in mixed.reset(s).objects}
        assert "file" in families and len(families) > 1
        mixed.close()
    finally:
        w.close()
    with pytest.raises(ConfigError, match="objects_dir"):
        SimWorldConfig(mix_library=True)


# --- the decomposition cache -------------------------------------------------------------------------------------------

def test_decomposition_is_cached_by_file_digest(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import coacd

    profile = np.array([[0.0, 0.0], [0.03, 0.0], [0.03, 0.02], [0.012, 0.02], [0.012, 0.06], [0.0, 0.06]])
    peg = _write(tmp_path / "peg.stl", trimesh.creation.revolve(profile, sections=8))  # a stepped peg: not convex
    cfg = MeshLoadConfig(cache_dir=str(tmp_path / "cache"))
    first = load_mesh_object(peg, config=cfg)
    assert first.collision_source == "computed" and len(first.hulls) >= 2
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1

    def no_coacd(*args: object, **kwargs: object) -> None:
        raise AssertionError("CoACD ran although the decomposition was cached")

    monkeypatch.setattr(coacd, "run_coacd", no_coacd)
    second = load_mesh_object(peg, config=cfg)
    assert second.collision_source == "cache"
    assert len(second.hulls) == len(first.hulls) and all(np.array_equal(a, b) for a, b in zip(first.hulls, second.hulls, strict=True))
    moved = tmp_path / "renamed.stl"  # the digest is of the bytes: another name, the same cache entry
    shutil.copy(peg, moved)
    assert load_mesh_object(moved, config=cfg).collision_source == "cache"
    with pytest.raises(AssertionError, match="CoACD ran"):  # another scale is another decomposition (hulls are in metres)
        load_mesh_object(moved, config=cfg, options={"scale": 0.5})
    wider = trimesh.creation.revolve(profile * [1.2, 1.0], sections=8)  # changed bytes: a new object, decomposed again
    with pytest.raises(AssertionError, match="CoACD ran"):
        load_mesh_object(_write(peg, wider), config=cfg)


# --- labels ----------------------------------------------------------------------------------------------------------------

def test_labels_file_changes_the_task_map(world: SimWorld, library: FileObjectLibrary, tmp_path: Path, cache_dir: Path) -> None:
    labelled = _spec(library, "bottle.obj")
    shutil.copy(DATA / "bottle.obj", tmp_path / "bottle.obj")  # the same mesh without its labels file
    bare = load_mesh_object(tmp_path / "bottle.obj", config=MeshLoadConfig(cache_dir=str(cache_dir)))
    assert [p.name for p in bare.parts] == ["object"] and not bare.labelled
    assert [t for t in TASKS if bare.supports(t)] == ["carry"]  # the other tasks are impossible on it, not failed
    maps = {}
    for name, spec in (("bare", bare), ("labelled", labelled)):
        world.reset(2, objects=[(spec, at(0.5, 0.0))])
        cam = _camera(world)
        try:
            cam.capture()
            on = cam.object_mask() == 0
            maps[name] = {t: cam.task_map(t)[on] for t in TASKS}
            parts = cam.part_mask()[on]
        finally:
            cam.close()
    assert np.all(maps["bare"]["carry"] == 1.0) and not any(maps["bare"][t].any() for t in ("pour", "handover", "open"))
    lab = maps["labelled"]
    cap = [p.name for p in labelled.parts].index("cap")
    assert np.all(lab["open"] == (parts == cap))  # open: the cap only
    assert 0 < lab["pour"].mean() < 1 and np.all(lab["handover"] == 1.0)  # pour: not the neck or the cap


def test_oracle_parts_follow_the_labels(library: FileObjectLibrary) -> None:
    bottle = _spec(library, "bottle.obj")
    names = [p.name for p in bottle.parts]
    pts = np.array([[0.033, 0.0, 0.07], [0.013, 0.0, 0.17], [0.0, 0.0, 0.21], [0.0, 0.015, 0.2]])  # body, neck, cap top, cap side
    assert [names[i] for i in bottle.part_of(pts)] == ["body", "neck", "cap", "cap"]
    mug = _spec(library, "mug.obj")  # per-face labels: the rim (top 1.5 cm) is not for pour, the handle not for handover
    comp = {t: mug.compatible(t, np.array([[0.04, 0.0, 0.09], [0.04, 0.0, 0.04], [0.076, 0.0, 0.05]])) for t in TASKS}
    assert comp["pour"].tolist() == [False, True, True] and comp["handover"].tolist() == [True, True, False]
    pts, lab = mug.label_points(500)
    # code written for the library's primitives (the grasp oracle's signed distance) reads the hulls: the shape physics sees
    assert np.all(np.abs(object_sdf(bottle, np.eye(4), bottle.vertices)) < 1e-3)
    assert object_sdf(bottle, np.eye(4), np.array([[0.0, 0.0, 0.05], [0.1, 0.0, 0.05]])).tolist() == pytest.approx([-0.033, 0.067],
                                                                                                                abs=1e-3)
    assert pts.shape == (500, 3) and lab["carry"].all() and not lab["open"].any() and 0 < lab["pour"].mean() < 1


def test_bad_labels_files_name_the_problem(tmp_path: Path, cache_dir: Path) -> None:
    shutil.copy(DATA / "bottle.obj", tmp_path / "bottle.obj")
    cfg = MeshLoadConfig(cache_dir=str(cache_dir))
    lab = tmp_path / "bottle.labels.json"
    row = {t: True for t in TASKS}
    lab.write_text(json.dumps({"parts": {"body": row, "neck": row, "lid": row}}))
    with pytest.raises(MeshObjectError, match=r"bottle.labels.json.*lacks \['lid'\].*unlabelled \['cap'\]"):
        load_mesh_object(tmp_path / "bottle.obj", config=cfg)
    lab.write_text(json.dumps({"parts": {"body": row, "neck": row, "cap": {"carry": True}}}))
    with pytest.raises(MeshObjectError, match="parts.cap: missing tasks"):
        load_mesh_object(tmp_path / "bottle.obj", config=cfg)
    lab.write_text(json.dumps({"faces": {t: [1, 0] for t in TASKS}}))
    with pytest.raises(MeshObjectError, match=r"faces.carry must list \d+ booleans"):
        load_mesh_object(tmp_path / "bottle.obj", config=cfg)


# --- degenerate files ------------------------------------------------------------------------------------------------------

def _write(path: Path, mesh: trimesh.Trimesh) -> Path:
    mesh.export(path)
    return path


def test_degenerate_meshes_get_a_clear_error_naming_the_file(tmp_path: Path) -> None:
    cfg = MeshLoadConfig(cache_dir=str(tmp_path / "cache"))
    box = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)  # one side missing
    flat = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], [[0, 1, 2], [1, 3, 2], [0, 2, 1], [1, 2, 3]])
    huge = trimesh.creation.box(extents=[50.0, 40.0, 100.0])  # millimetres read as metres
    cases = {"open_box.stl": (open_box, r"is open \(\d+ edges"), "flat.obj": (flat, "zero volume"),
             "huge.stl": (huge, r"is huge: 100 m across.*scale\": 0.001")}
    for name, (mesh, pattern) in cases.items():
        path = _write(tmp_path / name, mesh)
        with pytest.raises(MeshObjectError, match=pattern) as err:
            load_mesh_object(path, config=cfg)
        assert str(path) in str(err.value)
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(MeshObjectError, match="empty.obj"):
        load_mesh_object(tmp_path / "empty.obj", config=cfg)
    # in a folder they are rejected with their reasons; the good object still loads
    _write(tmp_path / "good.stl", trimesh.creation.box(extents=[0.05, 0.05, 0.08]))
    lib = FileObjectLibrary(tmp_path, config=cfg)
    rep = lib.report()
    assert rep["objects_loaded"] == ["good.stl"]
    reasons = {r["file"]: r["reason"] for r in rep["objects_rejected"]}
    assert set(reasons) == {"empty.obj", "flat.obj", "huge.stl", "open_box.stl"} and "is open" in reasons["open_box.stl"]
    only_bad = tmp_path / "bad"
    only_bad.mkdir()
    shutil.copy(tmp_path / "huge.stl", only_bad / "huge.stl")
    with pytest.raises(ConfigError, match="no usable object.*huge.stl: is huge"):
        FileObjectLibrary(only_bad, config=cfg)
