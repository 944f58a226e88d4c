"""The procedural object library: shapes, masses, part labels per task, nearest-part lookup, held-out splits (no SAPIEN)."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.geometry import make_pose
from hal.sim.config import FAMILIES
from hal.sim.objects import ObjectLibrary, Primitive, make_object
from hal.tasks import TASKS


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_builds_with_labels_mass_and_rests(family: str) -> None:
    for sid in (1, 2, 3):
        spec = make_object(family, sid)
        assert spec.parts and all(set(p.labels) == set(TASKS) for p in spec.parts)
        assert 0.05 <= spec.mass_kg <= 0.5 and 0.5 <= spec.friction <= 1.0
        assert spec.volume_m3 > 1e-6
        z_low, _, radius, height = spec.rested_extent(spec.rest_rotations[0])
        assert 0.01 < height < 0.3 and 0.01 < radius < 0.2 and z_low > -0.2
        assert spec.supports("carry")  # carry: anywhere


def test_same_family_and_id_is_the_same_object_other_ids_differ() -> None:
    a, b, c = make_object("mug", 42), make_object("mug", 42), make_object("mug", 43)
    assert np.array_equal(a.surface_points(), b.surface_points()) and a.mass_kg == b.mass_kg
    assert not np.array_equal(a.surface_points(), c.surface_points())


def test_points_on_a_part_map_to_that_part() -> None:
    rng = np.random.default_rng(0)
    for family in FAMILIES:
        spec = make_object(family, 7)
        for k, part in enumerate(spec.parts):
            pts = np.concatenate([p.sample_surface(rng, 50) for p in part.primitives])
            others = [p for j, p in spec.primitives if j != k]
            if others:  # keep the points on the object's outer surface (not buried in, or on a seam with, a neighbour)
                pts = pts[np.min([p.signed_distance(pts) for p in others], axis=0) > 1e-3]
            assert len(pts) > 10
            assert np.mean(spec.part_of(pts) == k) > 0.97, (family, part.name)


def test_task_rules_of_the_paper() -> None:
    mug = make_object("mug", 5)
    labels = {p.name: p.labels for p in mug.parts}
    assert labels["handle"]["handover"] is False and labels["body"]["handover"] is True  # handover leaves the handle free
    assert labels["rim"]["pour"] is False and labels["body"]["pour"] is True  # pour avoids the opening
    assert labels["rim"]["carry"] is True  # carry may take the opening
    assert not mug.supports("open")  # nothing to open
    bottle = {p.name: p.labels for p in make_object("bottle", 5).parts}
    assert bottle["cap"]["open"] and not bottle["body"]["open"] and not bottle["cap"]["pour"]
    box = {p.name: p.labels for p in make_object("box", 5).parts}
    assert box["lid"]["open"] and not box["body"]["open"]
    tool = make_object("tool", 5)
    assert not tool.supports("pour") and {p.name: p.labels["handover"] for p in tool.parts} == {"handle": False, "head": True}


def test_label_points_are_the_per_vertex_labels() -> None:
    spec = make_object("bottle", 9)
    pts, labels = spec.label_points(500, seed=1)
    assert pts.shape == (500, 3) and set(labels) == set(TASKS)
    for task in TASKS:
        assert labels[task].shape == (500,) and np.array_equal(labels[task], spec.compatible(task, pts))
    assert labels["open"].any() and not labels["open"].all()  # the cap is a part of the vertices, not all of them
    with pytest.raises(ConfigError, match="task"):
        spec.compatible("throw", pts)


@pytest.mark.parametrize("kind,size", [("box", (0.02, 0.03, 0.04)), ("cylinder", (0.03, 0.05)), ("sphere", (0.03,)),
                                       ("capsule", (0.02, 0.04))])
def test_signed_distance_of_primitives(kind: str, size: tuple[float, ...]) -> None:
    prim = Primitive(kind, make_pose(None, (0.1, 0.0, 0.0)), size)
    rng = np.random.default_rng(2)
    surf = prim.sample_surface(rng, 200)
    assert np.allclose(prim.signed_distance(surf), 0.0, atol=1e-9 if kind != "cylinder" else 1e-6)
    assert prim.signed_distance(np.array([[0.1, 0.0, 0.0]]))[0] < 0  # the centre is inside
    assert prim.signed_distance(np.array([[0.5, 0.0, 0.0]]))[0] == pytest.approx(0.4 - (size[0] if kind != "box" else 0.02))


def test_convex_hull_primitive() -> None:
    spec = make_object("convex", 11)
    prim = spec.parts[0].primitives[0]
    verts, tris = prim.mesh()
    assert verts.dtype == np.float32 and tris.dtype == np.uint32 and tris.max() < len(verts)
    centre = verts.mean(axis=0)
    n = np.cross(verts[tris[:, 1]] - verts[tris[:, 0]], verts[tris[:, 2]] - verts[tris[:, 0]])
    assert np.all(np.einsum("ij,ij->i", n, verts[tris[:, 0]] - centre) > 0)  # every face wound outwards
    assert prim.signed_distance(centre[None].astype(np.float64))[0] < 0


def test_held_out_families_and_shapes_never_reach_training() -> None:
    rng = np.random.default_rng(3)
    train = ObjectLibrary(held_out_families=("tool", "convex"), held_out_shape_every=4, split="train")
    test = ObjectLibrary(held_out_families=("tool", "convex"), held_out_shape_every=4, split="test")
    drawn_train = [train.sample(rng) for _ in range(200)]
    drawn_test = [test.sample(rng) for _ in range(200)]
    assert all(s.family not in ("tool", "convex") and s.shape_id % 4 != 0 and not s.held_out for s in drawn_train)
    assert all(s.held_out for s in drawn_test)
    assert {"tool", "convex"} <= {s.family for s in drawn_test}  # whole families only evaluation sees
    assert any(s.family not in ("tool", "convex") for s in drawn_test)  # and unseen shapes of the training families
    with pytest.raises(ConfigError, match="held out"):
        train.sample(rng, family="tool")
    with pytest.raises(ConfigError, match="family"):
        ObjectLibrary(families=("spoon",))
