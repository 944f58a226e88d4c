from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.geometry import invert
from perception.encoder import EncoderConfig, VisuotactileEncoder
from perception.kinematics import GripperKinematics, counts_to_joint_angles
from policy.dataset import DatasetReader
from policy.inputs import SkipAttempt, attempt_group, encode_attempt, kinematics_for, load_training_data, target_object
from policy.selection import ModelScorer
from tests.policy.conftest import SMALL_ENCODER


@pytest.fixture(scope="module")
def kin() -> GripperKinematics:
    return GripperKinematics()


def test_encode_attempt_follows_the_executor_path(pred_dataset, kin) -> None:
    path, _ = pred_dataset
    enc = VisuotactileEncoder(EncoderConfig.from_dict(SMALL_ENCODER))
    with DatasetReader(path) as r:
        a = next(r.attempts())
        obs = r.observation(a.observation_id)
    x = encode_attempt(enc, kin, a, obs)
    # the same steps written out: counts -> joint angles -> taxel poses in the camera frame -> encoder
    q = counts_to_joint_angles(a.status_after.counts(), a.status_after.mode)
    T_cw = invert(obs.frame.T_world_camera) @ a.T_world_wrist_actual
    # the kinematics of the layout the attempt was recorded with (the synthetic data keep the 30-taxel layout; the
    # default kinematics is the wide layout's): an old dataset still encodes after the default changed
    k = kinematics_for(a, kin)
    assert k.layout.layout_id == a.tactile.layout_id != kin.layout.layout_id and k.n_taxels == len(a.tactile.contact)
    pos, nrm = k.taxel_poses(q, T_cw)
    ref = enc.encode(obs.frame, pos[0], nrm[0], a.tactile.contact, T_camera_wrist=T_cw)
    np.testing.assert_array_equal(x, ref)
    assert x.shape == enc.input_shape and x[1].max() > 0.5  # contacts landed in the image


def test_skips_with_reasons(pred_dataset, kin) -> None:
    path, _ = pred_dataset
    with DatasetReader(path) as r:
        a = next(r.attempts())
        obs = r.observation(a.observation_id)
    task_enc = VisuotactileEncoder(EncoderConfig.from_dict({**SMALL_ENCODER, "task_channel": True}))
    x = encode_attempt(task_enc, kin, a, obs)
    np.testing.assert_allclose(x[-1].max(), obs.heatmaps[a.labels.task].max(), atol=0.2)
    with pytest.raises(SkipAttempt, match="no task heat map"):
        encode_attempt(task_enc, kin, a, dataclasses.replace(obs, heatmaps={}))
    no_task = dataclasses.replace(a, labels=dataclasses.replace(a.labels, task=None, task_success=None))
    with pytest.raises(SkipAttempt, match="no task"):
        encode_attempt(task_enc, kin, no_task, obs)
    other_layout = dataclasses.replace(a, tactile=dataclasses.replace(a.tactile, layout_id="another-layout"))
    with pytest.raises(SkipAttempt, match="layout"):
        encode_attempt(VisuotactileEncoder(EncoderConfig.from_dict(SMALL_ENCODER)), kin, other_layout, obs)


def test_groups(pred_dataset) -> None:
    path, _ = pred_dataset
    with DatasetReader(path) as r:
        a = next(r.attempts())
        obs = r.observation(a.observation_id)
    assert target_object(a, obs) == ("mug-0", "mug")
    assert attempt_group(a, obs, "object") == ("object:mug-0", False)
    assert attempt_group(a, obs, "family") == ("family:mug", False)
    assert attempt_group(a, obs, "scene") == ("scene:scene000", False)
    crowded = dataclasses.replace(obs, objects=(*obs.objects, dataclasses.replace(obs.objects[0], object_id="box-9", family="box")))
    assert attempt_group(a, crowded, "object") == ("scene:scene000", True)  # which object? unknown: the scene
    aimed = dataclasses.replace(a, meta={"object_id": "box-9"})
    assert attempt_group(aimed, crowded, "family") == ("family:box", False)
    with pytest.raises(ConfigError):
        attempt_group(a, obs, "colour")


def test_load_training_data(pred_dataset) -> None:
    path, truth = pred_dataset
    td = load_training_data(path, SMALL_ENCODER)
    assert td.X.shape == (96, 2, 24, 32) and td.channel_names == ("depth", "tactile_constant")
    np.testing.assert_array_equal(td.y, np.asarray(truth["success"], dtype=int))
    assert sorted(set(td.groups)) == sorted({f"object:{o}" for o in truth["objects"]})
    assert td.encoder_config == EncoderConfig.from_dict(SMALL_ENCODER).to_dict()
    assert td.source["used"] == 96 and td.source["skipped"] == {} and td.source["group_fallbacks"] == 0
    assert np.isfinite(td.task_y).all() and set(td.tasks) <= {"carry", "pour", "handover", "open"}
    pour = load_training_data(path, SMALL_ENCODER, task="pour", group_by="family")
    assert set(pour.tasks) == {"pour"} and set(pour.groups) <= {"family:mug", "family:box", "family:bottle"}
    assert len(load_training_data(path, SMALL_ENCODER, max_attempts=10)) == 10


def test_model_scorer_scores_a_logged_grasp_as_the_training_encoder_does(pred_dataset, kin, tmp_path) -> None:
    from policy.executor import GraspObservation
    from policy.predictor import GraspPredictor, ModelMismatchError
    from policy.training.export import build_metadata, export_onnx
    from policy.training.model import GraspCNN, ModelConfig

    path, _ = pred_dataset
    cfg = EncoderConfig.from_dict(SMALL_ENCODER)
    enc = VisuotactileEncoder(cfg)
    model = GraspCNN(ModelConfig(in_channels=2, height_px=24, width_px=32))
    export_onnx(model, tmp_path / "m.onnx", build_metadata(model, encoder_config=cfg.to_dict()))
    pred = GraspPredictor(tmp_path / "m.onnx", encoder_config=cfg)
    with DatasetReader(path) as r:
        a = next(r.attempts())
        o = r.observation(a.observation_id)
    q = counts_to_joint_angles(a.status_after.counts(), a.status_after.mode)[0]
    T_cw = invert(o.frame.T_world_camera) @ a.T_world_wrist
    pos, nrm = kinematics_for(a, kin).taxel_poses(q, T_cw)  # the robot that logged it had the attempt's layout
    gobs = GraspObservation(
        frame=o.frame, T_world_wrist_goal=a.T_world_wrist, T_world_wrist=a.T_world_wrist, command=a.command,
        gripper_before=a.status_before, gripper_after=a.status_after, tactile=a.tactile, joint_angles=q,
        taxel_positions_cam=pos[0], taxel_normals_cam=nrm[0], T_camera_wrist=T_cw,
    )
    expected = float(pred.score(encode_attempt(enc, kin, a, o))[0])
    p, t = ModelScorer(pred, enc).score(gobs, None)
    assert p == pytest.approx(expected, abs=1e-6) and t is None
    other = VisuotactileEncoder(cfg.replace(representation="z"))
    with pytest.raises(ModelMismatchError):
        ModelScorer(pred, other)


@pytest.fixture(scope="module")
def task_map_model(tmp_path_factory: pytest.TempPathFactory):
    from tests.policy.training.helpers import export_small_model

    return export_small_model(tmp_path_factory.mktemp("taskmap") / "taskmap.onnx", epochs=1)


def test_the_task_channel_from_a_task_map_model_is_its_map_on_the_stored_frame(pred_dataset, kin, task_map_model) -> None:
    from policy.taskmap import OnnxTaskMapSource

    path, _ = pred_dataset
    source = OnnxTaskMapSource(task_map_model)
    task_enc = VisuotactileEncoder(EncoderConfig.from_dict({**SMALL_ENCODER, "task_channel": True}))
    with DatasetReader(path) as r:
        a = next(r.attempts())
        obs = r.observation(a.observation_id)
    predicted = encode_attempt(task_enc, kin, a, obs, task_maps=source)
    truth = encode_attempt(task_enc, kin, a, obs)
    # the same depth and touch, the task channel from the model: exactly the encoding of the model's map
    np.testing.assert_array_equal(predicted[:-1], truth[:-1])
    heat = source.task_map(obs.frame, a.labels.task)
    assert heat.shape == obs.frame.depth_m.shape and not np.array_equal(heat, obs.heatmaps[a.labels.task])
    k = kinematics_for(a, kin)
    T_cw = invert(obs.frame.T_world_camera) @ a.T_world_wrist_actual
    pos, nrm = k.taxel_poses(counts_to_joint_angles(a.status_after.counts(), a.status_after.mode), T_cw)
    ref = task_enc.encode(obs.frame, pos[0], nrm[0], a.tactile.contact, task_map=heat, T_camera_wrist=T_cw)
    np.testing.assert_array_equal(predicted, ref)
    assert not np.array_equal(predicted[-1], truth[-1])
    # with no stored ground truth at all the model still fills the channel (a robot's log has none)
    np.testing.assert_array_equal(encode_attempt(task_enc, kin, a, dataclasses.replace(obs, heatmaps={}), task_maps=source),
                                  predicted)


def test_load_training_data_records_which_maps_filled_the_task_channel(pred_dataset, task_map_model) -> None:
    from policy.taskmap import OnnxTaskMapSource

    path, _ = pred_dataset
    source = OnnxTaskMapSource(task_map_model)
    enc = {**SMALL_ENCODER, "task_channel": True}
    gt = load_training_data(path, enc, max_attempts=12)
    pred = load_training_data(path, enc, max_attempts=12, task_maps=source)
    assert gt.source["task_maps"] == "ground_truth"
    assert pred.source["task_maps"] == f"model:taskmap.onnx:{source.metadata['graph_sha256']}"
    assert load_training_data(path, SMALL_ENCODER, max_attempts=4).source["task_maps"] is None  # no task channel
    np.testing.assert_array_equal(pred.X[:, :-1], gt.X[:, :-1])
    assert not np.array_equal(pred.X[:, -1], gt.X[:, -1])
    np.testing.assert_array_equal(pred.y, gt.y)
