"""The ground-truth pinch oracle on real SAPIEN scenes: pairs on the true shapes, the gripper collision model, a physics
trial that holds, and a scene where no pinch of this gripper fits at all."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.geometry import make_pose
from hal.sim.config import SimWorldConfig
from hal.sim.grasp_oracle import GraspOracle, GraspOracleConfig, contact_labels, object_sdf
from hal.sim.objects import ObjectSpec, Part, Primitive, make_object
from hal.sim.trial import SimRig
from hal.tasks import TASKS
from perception.gripper_model import oracle_geometry


@pytest.fixture(scope="module")
def rig():
    r = SimRig(SimWorldConfig(render=False), camera=False).connect()
    yield r
    r.close()
    r.world.close()


def _only(rig: SimRig, spec: ObjectSpec, seed: int = 3) -> list:
    objects = [(spec, make_pose(None, (0.5, 0.0, 0.003)))]
    rig.world.reset(seed, objects=objects)
    return objects


def test_pairs_lie_on_the_true_surface_and_a_trial_holds(rig):
    spec = make_object("box", 7)
    objects = _only(rig, spec)
    oracle = GraspOracle(rig, oracle_geometry(), GraspOracleConfig(max_trials=2))
    grasps = oracle.sample(seed=3)
    assert len(grasps) >= 10
    T = rig.world.object_poses()[0]
    for g in grasps[:20]:
        for p in (g.contact_a_world, g.contact_bc_world):
            assert abs(float(object_sdf(spec, T, p[None])[0])) < 0.002
        assert g.width_m == pytest.approx(float(np.linalg.norm(g.contact_a_world - g.contact_bc_world)), abs=1e-6)
        assert g.width_m <= oracle.max_width_m
        assert g.T_world_wrist[2, 1] < -0.5  # approach from above
        assert set(g.task_compatible) == set(TASKS)
    assert [g.score for g in grasps] == sorted((g.score for g in grasps), reverse=True)
    v = oracle.evaluate(3, objects=objects)
    assert v.holdable and v.pairs == len(grasps) and 1 <= len(v.trials) <= 2 and v.invalid is None
    assert v.trials[-1].held and v.task_holdable["carry"]


def test_nothing_to_pinch_when_every_width_exceeds_the_opening(rig):
    slab = Part("body", (Primitive("box", make_pose(None, (0.0, 0.0, 0.02)), (0.12, 0.12, 0.02)),),
                {"carry": True, "pour": True, "handover": True, "open": False}, (0.5, 0.5, 0.5))
    spec = ObjectSpec(family="box", shape_id=1, parts=(slab,), mass_kg=0.2, friction=0.8, rest_rotations=(np.eye(3),))
    v = GraspOracle(rig, oracle_geometry()).evaluate(3, objects=_only(rig, spec))
    assert v.pairs == 0 and not v.holdable and v.trials == []


def test_contact_labels_name_the_true_part(rig):
    spec = make_object("mug", 11)
    _only(rig, spec)
    T = rig.world.object_poses()[0]
    handle = next(p for p in spec.parts if p.name == "handle").primitives[2]  # the vertical bar, furthest out
    outer = handle.pose[:3, 3] + np.array([handle.size[0], 0.0, 0.0])  # its outer face, object frame
    pts = np.stack([T[:3, :3] @ outer + T[:3, 3], np.array([5.0, 5.0, 5.0])])
    labels = contact_labels(rig.world, pts)
    assert labels[0] is not None and labels[0][1] == "handle" and labels[0][2]["handover"] is False
    assert labels[1] is None


def test_config_is_validated():
    with pytest.raises(ConfigError, match="max_trials"):
        GraspOracleConfig(max_trials=0)
    with pytest.raises(ConfigError, match="friction_margin"):
        GraspOracleConfig(friction_margin=0.0)


def test_a_task_verdict_tries_only_the_pinches_on_compatible_parts_and_stops_when_one_does_the_task(rig):
    spec = make_object("box", 7)  # body and lid: "open" is compatible only on the lid
    objects = _only(rig, spec)
    oracle = GraspOracle(rig, oracle_geometry(), GraspOracleConfig(max_trials=4))
    on_lid = [g for g in oracle.sample(seed=3) if g.task_compatible["open"]]
    assert on_lid and all(g.parts == ("lid", "lid") for g in on_lid)
    v = oracle.evaluate(3, objects=objects, task="open")
    assert v.pairs == len(on_lid) and 1 <= len(v.trials) <= 4 and v.invalid is None
    assert all(t.grasp.task_compatible["open"] for t in v.trials)
    done = [t.task_success["open"] for t in v.trials]
    assert v.task_holdable["open"] == any(done)
    assert not any(done[:-1])  # the trials stop at the first that does the task
    if len(v.trials) < 4:
        assert done[-1]


def test_a_task_no_part_suits_has_no_pinch_to_try_and_a_bad_task_is_refused(rig):
    spec = make_object("box", 7)
    lidless = ObjectSpec(family="box", shape_id=7, parts=tuple(p for p in spec.parts if p.name != "lid"),
                         mass_kg=spec.mass_kg, friction=spec.friction, rest_rotations=spec.rest_rotations)
    objects = _only(rig, lidless)
    oracle = GraspOracle(rig, oracle_geometry())
    v = oracle.evaluate(3, objects=objects, task="open")
    assert v.pairs == 0 and v.trials == [] and v.task_holdable == {"open": False}
    with pytest.raises(ConfigError, match="task"):
        oracle.evaluate(3, objects=objects, task="fly")


def test_the_oracle_hand_can_share_a_world_another_rig_owns(rig):
    with pytest.raises(ValueError, match="not both"):
        SimRig(SimWorldConfig(render=False), camera=False, world=rig.world)
    objects = _only(rig, make_object("box", 7))
    guest = SimRig(world=rig.world, camera=False).connect()
    try:
        assert guest.world is rig.world
        v = GraspOracle(guest, oracle_geometry(), GraspOracleConfig(max_trials=1)).evaluate(3, objects=objects)
        assert len(v.trials) == 1
    finally:
        guest.close()
    assert rig.world.objects  # closing the guest's devices leaves the owner's world as it was
    rig.world.reset(3, objects=objects)
