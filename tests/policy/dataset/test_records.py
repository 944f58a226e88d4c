from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hal.geometry import make_pose
from hal.types import FingerCommand, GripperCommand, GripperMode
from policy.dataset import InvalidRecordError, Labels, LabelSource, ObjectInfo, Observation, Prediction, rows, synthetic
from policy.dataset.schema import ATTEMPTS, OBSERVATIONS

from .helpers import assert_attempt_equal, assert_observation_equal


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_gripper_values_round_trip_through_their_dicts(rng: np.random.Generator) -> None:
    a = synthetic.attempt(rng, 1)
    for status in (a.status_before, a.status_after):
        assert rows.status_from_dict(status.to_dict()) == status
    individual = GripperCommand(
        fingers=FingerCommand(position=10),
        finger_b=FingerCommand(position=20, speed=3),
        finger_c=FingerCommand(position=30, force=4),
        scissor=FingerCommand(position=40),
        mode=GripperMode.SCISSOR,
        auto_release=True,
    )
    for cmd in (a.command, individual):
        assert rows.command_from_dict(cmd.to_dict()) == cmd


def test_rows_round_trip_every_field(rng: np.random.Generator) -> None:
    obs = synthetic.observation(rng, scene_id="s1", seed=3)
    row = rows.observation_row(obs, uid="s1/o0", software_version="test", level=1)
    got = rows.observation_from_row(5, dict(zip(OBSERVATIONS.names, row[:-1], strict=True)))
    assert got.id == 5 and got.uid == "s1/o0" and got.software_version == "test"
    assert_observation_equal(got, obs)

    att = synthetic.attempt(rng, 5)
    h, _ = rows.encoder_config_row(att.encoder_config or {})
    row = rows.attempt_row(att, uid="s1/a0", observation_uid="s1/o0", scene_id="s1", software_version="test", encoder_config_hash=h)
    got_a = rows.attempt_from_row(9, dict(zip(ATTEMPTS.names, row[:-1], strict=True)), att.labels, att.encoder_config)
    assert (got_a.id, got_a.uid, got_a.scene_id, got_a.observation_uid, got_a.encoder_config_hash) == (9, "s1/a0", "s1", "s1/o0", h)
    assert_attempt_equal(got_a, att)


def test_row_checksum_is_over_normalised_values(rng: np.random.Generator) -> None:
    att = dataclasses.replace(synthetic.attempt(rng, 1), wall_time_s=5)  # an int in a REAL column comes back as a float
    row = rows.attempt_row(att, uid="u", observation_uid="o", scene_id="s", software_version="v", encoder_config_hash=None)
    cols = zip(row[:-1], ATTEMPTS.columns, strict=True)
    back = tuple(float(v) if c.type == "REAL" and isinstance(v, (int, float)) else v for v, c in cols)
    assert rows.row_checksum(ATTEMPTS, back) == row[-1]
    other = rows.attempt_row(att, uid="u2", observation_uid="o", scene_id="s", software_version="v", encoder_config_hash=None)
    assert other[-1] != row[-1]
    # the local observation id is not covered (merging renumbers it); its uid is
    moved = rows.attempt_row(
        dataclasses.replace(att, observation_id=77), uid="u", observation_uid="o", scene_id="s", software_version="v",
        encoder_config_hash=None,
    )
    assert moved[-1] == row[-1]


def test_labels_validation() -> None:
    assert Labels(grasp_success=True, source="human").source is LabelSource.HUMAN  # type: ignore[arg-type]
    assert Labels.unlabelled(task="pour").task == "pour"
    with pytest.raises(InvalidRecordError, match="labels.source"):
        Labels(grasp_success=True, source="oracle")  # type: ignore[arg-type]
    with pytest.raises(InvalidRecordError, match="unlabelled"):
        Labels(grasp_success=False, source=LabelSource.UNLABELLED)
    with pytest.raises(InvalidRecordError, match="task_success"):
        Labels(grasp_success=True, source=LabelSource.SIM_ORACLE, task_success=True)
    with pytest.raises(InvalidRecordError, match="grasp_success"):
        Labels(grasp_success=1, source=LabelSource.SIM_ORACLE)  # type: ignore[arg-type]
    with pytest.raises(InvalidRecordError, match="task_success_all"):
        Labels(grasp_success=True, source=LabelSource.SIM_ORACLE, task_success_all={"pour": 1})  # type: ignore[dict-item]
    with pytest.raises(InvalidRecordError, match="probability"):
        Prediction(model_version="m", grasp_success_prob=1.5)


def test_attempt_validation(rng: np.random.Generator) -> None:
    a = synthetic.attempt(rng, 1)
    bad_pose = make_pose(np.diag([1.0, 1.0, 2.0]))
    with pytest.raises(InvalidRecordError, match="attempt.T_world_wrist"):
        dataclasses.replace(a, T_world_wrist=bad_pose)
    nan_pose = a.T_world_wrist.copy()
    nan_pose[0, 3] = np.nan
    with pytest.raises(InvalidRecordError, match="NaN"):
        dataclasses.replace(a, T_world_wrist_actual=nan_pose)
    with pytest.raises(InvalidRecordError, match="planner_score"):
        dataclasses.replace(a, planner_score=float("nan"))
    with pytest.raises(InvalidRecordError, match="joint_names"):
        dataclasses.replace(a, joint_names=("only_one",))
    with pytest.raises(InvalidRecordError, match="joint_positions_rad"):
        dataclasses.replace(a, joint_positions_rad=np.array([0.0, np.inf]))
    with pytest.raises(InvalidRecordError, match="attempt.tactile"):
        dataclasses.replace(a, tactile=None)  # type: ignore[arg-type]


def test_observation_validation(rng: np.random.Generator) -> None:
    o = synthetic.observation(rng, scene_id="s")
    with pytest.raises(InvalidRecordError, match="heatmaps.pour"):
        dataclasses.replace(o, heatmaps={"pour": np.zeros((3, 3), np.float32)})
    with pytest.raises(InvalidRecordError, match="scene_id"):
        dataclasses.replace(o, scene_id="")
    with pytest.raises(InvalidRecordError, match="source"):
        dataclasses.replace(o, source="gazebo")
    with pytest.raises(InvalidRecordError, match="object.T_world_object"):
        ObjectInfo(object_id="a", family="mug", T_world_object=np.eye(3))
    with pytest.raises(InvalidRecordError, match="observation.frame"):
        Observation(frame=None, scene_id="s")  # type: ignore[arg-type]


def test_json_fields_must_be_json_safe(rng: np.random.Generator) -> None:
    a = dataclasses.replace(synthetic.attempt(rng, 1), meta={"x": np.float32(1.0)})
    with pytest.raises(InvalidRecordError, match="attempt.meta"):
        rows.attempt_row(a, uid="u", observation_uid="o", scene_id="s", software_version="v", encoder_config_hash=None)
    o = dataclasses.replace(synthetic.observation(rng, scene_id="s"), meta={"bad": float("nan")})
    with pytest.raises(InvalidRecordError, match="observation.meta"):
        rows.observation_row(o, uid="u", software_version="v", level=1)


def test_records_pickle_for_worker_processes_and_ray(rng: np.random.Generator) -> None:
    import pickle

    obs = synthetic.observation(rng, scene_id="s")
    att = synthetic.attempt(rng, 1)
    assert_observation_equal(pickle.loads(pickle.dumps(obs)), obs)
    assert_attempt_equal(pickle.loads(pickle.dumps(att)), att)
