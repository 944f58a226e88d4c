"""Grasp physics: centred pinches lift a box and a can 50 cm and hold them, a grasp beside the object fails, the taxels
that touch the object report contact and the others do not, and a seed gives the same outcome every time."""

from __future__ import annotations

import numpy as np
import pytest

from hal.sim.trial import LIFT_M, SimRig, run_scripted_trial, scripted_grasp_pose
from hal.types import ObjectDetection
from tests.hal.sim.conftest import at, box_spec, can_spec

pytestmark = pytest.mark.sim


def test_centred_pinch_lifts_a_box_50cm_and_holds_it(rig: SimRig) -> None:
    r = run_scripted_trial(rig, 0, objects=[(box_spec(), at(yaw_rad=0.3))], render=False)
    assert r.valid and r.success, r.to_dict()
    obj = rig.world.objects[0]
    assert obj.pose()[2, 3] - obj.rest_pose[2, 3] == pytest.approx(LIFT_M, abs=0.03)  # type: ignore[index]
    assert r.gripper["object_detected"] and all(c < 177 for c in r.gripper["counts"][:3])  # stopped on the box
    assert r.taxels_in_contact >= 3
    assert {c["link"].split("_")[1] for c in r.contacts} == {"a", "b", "c"}  # all three fingers on it


def test_centred_pinch_lifts_a_can_50cm_and_holds_it(rig: SimRig) -> None:
    r = run_scripted_trial(rig, 0, objects=[(can_spec(), at())], render=False, task="open")
    assert r.valid and r.success, r.to_dict()
    assert rig.world.objects[0].pose()[2, 3] > LIFT_M - 0.03
    assert r.taxels_in_contact >= 3
    assert r.task_success is False  # the fingers hold the body, and only the top is for "open"
    assert all(c["part"] == "body" for c in r.contacts)


def test_a_grasp_beside_the_object_fails(rig: SimRig) -> None:
    for offset in ((0.09, 0.0, 0.0), (0.0, 0.09, 0.0)):
        r = run_scripted_trial(rig, 0, objects=[(box_spec(), at())], render=False, offset_m=offset)
        assert r.valid and not r.success, offset
        assert r.taxels_in_contact == 0 and not r.contacts
        assert r.gripper["motion"] == "at_target" and not r.gripper["object_detected"]
        obj = rig.world.objects[0]
        assert abs(obj.pose()[2, 3] - obj.rest_pose[2, 3]) < 0.01  # type: ignore[index]


def test_touching_taxels_report_contact_and_the_others_do_not(rig: SimRig) -> None:
    w, g, arm, tac = rig.world, rig.gripper, rig.arm, rig.tactile
    for spec, seed in ((box_spec((0.025, 0.04, 0.03)), 1), (can_spec(), 2)):
        w.reset(seed, objects=[(spec, at())])
        g.activate(timeout_s=5.0)
        g.set_mode(g.mode.PINCH, timeout_s=5.0)
        goal = scripted_grasp_pose(w, 0)
        pre = goal.copy()
        pre[2, 3] += 0.1
        arm.teleport(pre)
        arm.move_to(goal, speed_m_s=0.1, timeout_s=5.0)
        st = g.grasp(force=60, timeout_s=4.0)
        assert any(st.fingers[f].object == ObjectDetection.CONTACT_CLOSING for f in "ABC")
        for _ in range(3):
            frame = tac.read(timeout_s=0.1)
        forces = tac.last_forces_n
        on_object = np.array([0 in b for b in tac.last_contact_bodies])
        per_n = tac.config.transmission / (tac.config.patch_length_m * tac.config.patch_width_m) / 1000.0
        clear = forces * per_n > 2.0 * tac.config.processing.contact_on_kpa  # unambiguous presses
        assert clear.sum() >= 3
        assert np.all(frame.contact[clear & on_object])
        assert not np.any(frame.contact[forces == 0.0])  # untouched taxels never report contact
        assert np.all(on_object[frame.contact])  # what reports contact touches the object


def test_the_same_seed_gives_the_same_outcome_twice(rig: SimRig) -> None:
    a = run_scripted_trial(rig, 7, task="pour", render=False).to_dict()
    pose_a = rig.world.objects[a["object"]["index"]].pose()
    run_scripted_trial(rig, 8, render=False, lift_m=0.05)  # something else in between
    b = run_scripted_trial(rig, 7, task="pour", render=False).to_dict()
    pose_b = rig.world.objects[b["object"]["index"]].pose()
    for key in ("success", "task_success", "valid", "taxels", "taxels_in_contact", "contacts", "gripper", "object", "physics_steps"):
        assert a[key] == b[key], key
    assert np.array_equal(pose_a, pose_b)
