"""Touch-guided retry: the correction read from a rejected grasp's contacts (real kinematics, real taxel layout)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.geometry import invert, make_pose, rot_z
from hal.types import GripperMode
from perception.kinematics import GripperKinematics, counts_to_joint_angles
from perception.planner import GraspCandidate
from policy.dataset import synthetic as syn
from policy.executor import GraspObservation
from policy.touch_retry import TouchRetryConfig, corrected_candidate, touch_correction

R_WORLD_WRIST = rot_z(0.7) @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # approach (wrist +y) = world -z, turned


def _observation(kin: GripperKinematics, contact: np.ndarray) -> GraspObservation:
    rng = np.random.default_rng(0)
    frame = syn.observation(rng, scene_id="s").frame
    T_world_wrist = make_pose(R_WORLD_WRIST, (0.1, -0.2, 0.3))
    T_camera_wrist = invert(frame.T_world_camera) @ T_world_wrist
    q = counts_to_joint_angles(np.array([120, 120, 120, 137]), GripperMode.PINCH)[0]
    pos, nrm = kin.taxel_poses(q, T_camera_wrist)
    tactile = dataclasses.replace(syn.tactile(rng, n=kin.n_taxels), contact=contact,
                                  valid=np.ones(kin.n_taxels, bool))
    status = syn.attempt(rng, 0).status_after
    return GraspObservation(frame=frame, T_world_wrist_goal=T_world_wrist, T_world_wrist=T_world_wrist,
                            command=syn.attempt(rng, 0).command, gripper_before=status, gripper_after=status, tactile=tactile,
                            joint_angles=q, taxel_positions_cam=pos[0], taxel_normals_cam=nrm[0], T_camera_wrist=T_camera_wrist)


def _world(obs: GraspObservation, i: int) -> np.ndarray:
    p = obs.taxel_positions_cam[i]
    T = obs.frame.T_world_camera
    return T[:3, :3] @ p + T[:3, 3]


def _candidate(obs: GraspObservation, centre_world: np.ndarray) -> GraspCandidate:
    R = obs.T_world_wrist[:3, :3]
    return GraspCandidate(T_world_wrist=obs.T_world_wrist, score=0.5, width_m=0.05, contact_a_world=centre_world + R[:, 0] * 0.025,
                          contact_bc_world=centre_world - R[:, 0] * 0.025, approach_world=R[:, 1], closing_axis_world=R[:, 0],
                          grasp_center_world=centre_world, planner="pinch")


@pytest.fixture(scope="module")
def kin() -> GripperKinematics:
    return GripperKinematics()


def _pair(kin: GripperKinematics) -> tuple[int, int]:
    fingers = [t.finger for t in kin.layout.taxels]
    strips = [t.strip for t in kin.layout.taxels]
    a = next(i for i, (f, s) in enumerate(zip(fingers, strips, strict=True)) if f == "A" and "distal" in s)
    b = next(i for i, (f, s) in enumerate(zip(fingers, strips, strict=True)) if f == "B" and "distal" in s)
    return a, b


def test_an_object_off_the_pinch_centre_moves_the_next_grasp_onto_it(kin: GripperKinematics) -> None:
    a, b = _pair(kin)
    contact = np.zeros(kin.n_taxels, bool)
    contact[[a, b]] = True
    obs = _observation(kin, contact)
    R = obs.T_world_wrist[:3, :3]
    felt = 0.5 * (_world(obs, a) + _world(obs, b))  # where the two sides met the object
    planned = felt - 0.008 * R[:, 0]  # the camera put the object 8 mm toward fingers B/C
    # the planned centre at the contacts' depth and pad position: only the closing-axis offset is left
    corr = touch_correction(obs, _candidate(obs, planned), tuple(t.finger for t in kin.layout.taxels), TouchRetryConfig())
    assert corr is not None and corr.n_contacts == 2 and corr.sides == (1, 1)
    lateral = float((felt - planned) @ R[:, 2])
    assert corr.shift_wrist_m[0] == pytest.approx(0.008, abs=1e-6)
    assert corr.shift_wrist_m[2] == pytest.approx(lateral, abs=1e-6)
    assert corr.shift_wrist_m[1] == pytest.approx(0.0, abs=1e-6)  # the contacts are not beyond the planned depth
    np.testing.assert_allclose(corr.shift_world_m, R @ corr.shift_wrist_m, atol=1e-9)
    moved = corrected_candidate(_candidate(obs, planned), corr)
    np.testing.assert_allclose(moved.grasp_center_world, felt, atol=1e-6)  # the corrected pinch centre is on the contacts
    np.testing.assert_allclose(moved.T_world_wrist[:3, :3], R)
    assert moved.planner == "pinch+touch"


def test_fingertip_contacts_beyond_the_planned_depth_go_deeper_and_a_large_shift_is_clipped(kin: GripperKinematics) -> None:
    a, b = _pair(kin)
    contact = np.zeros(kin.n_taxels, bool)
    contact[[a, b]] = True
    obs = _observation(kin, contact)
    R = obs.T_world_wrist[:3, :3]
    felt = 0.5 * (_world(obs, a) + _world(obs, b))
    shallow = felt - 0.006 * R[:, 1]  # planned 6 mm nearer the palm than the fingertips touched
    corr = touch_correction(obs, _candidate(obs, shallow), tuple(t.finger for t in kin.layout.taxels), TouchRetryConfig())
    assert corr is not None and corr.shift_wrist_m[1] > 0.005  # deeper along the approach
    far = felt - 0.05 * R[:, 0]
    big = touch_correction(obs, _candidate(obs, far), tuple(t.finger for t in kin.layout.taxels), TouchRetryConfig(max_shift_m=0.02))
    assert big is not None and big.norm_m == pytest.approx(0.02, abs=1e-9) and big.shift_wrist_m[0] > 0.04


def test_no_contact_says_nothing_and_bad_settings_are_named(kin: GripperKinematics) -> None:
    obs = _observation(kin, np.zeros(kin.n_taxels, bool))
    fingers = tuple(t.finger for t in kin.layout.taxels)
    assert touch_correction(obs, _candidate(obs, np.zeros(3)), fingers, TouchRetryConfig()) is None
    with pytest.raises(ConfigError, match="one finger per taxel"):
        touch_correction(obs, _candidate(obs, np.zeros(3)), fingers[:-1], TouchRetryConfig())
    with pytest.raises(ConfigError) as info:
        TouchRetryConfig(min_shift_m=0.05, max_shift_m=0.02)
    assert info.value.field == "min_shift_m"
    with pytest.raises(ConfigError):
        TouchRetryConfig(depth_gain=-1.0)
