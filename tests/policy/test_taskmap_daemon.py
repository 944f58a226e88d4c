"""The task-map model inside the daemon: the sim camera and the replay camera (a robot's frames) both get predicted maps,
task-channel grasp models are accepted where a map source exists, and a bad task-map model stops the start before any
device, thread or log is opened."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hal.errors import ConfigError
from policy.dataset import DatasetWriter
from policy.dataset import synthetic as syn
from policy.taskmap import OnnxTaskMapSource, TaskMapModelFileError, TaskMapModelMismatchError
from runtime.daemon.config import sim_config
from runtime.daemon.service import DaemonService
from tests.policy.training.helpers import export_small_model
from tests.runtime.daemon.conftest import sim_overrides
from tests.runtime.daemon.helpers import export_untrained_model

pytestmark = pytest.mark.sim

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("taskmap_daemon")
    return {
        "taskmap": export_small_model(d / "taskmap.onnx", epochs=1),
        "commit": export_untrained_model(d / "commit.onnx", seed=1, threshold=0.0),
        "task": export_untrained_model(d / "task.onnx", encoder={"task_channel": True}, task_head=True, threshold=0.0),
        "dir": d,
    }


def _grasp(service: DaemonService, task: str, seed: int) -> Any:
    service.start()
    assert service.wait_ready(240)
    job = service.submit_grasp(task, seed=seed)
    assert job.done.wait(240), "the grasp did not finish"
    return job


def test_sim_daemon_ranks_with_the_predicted_map(models: dict[str, Path], tmp_path: Path) -> None:
    cfg = sim_config(sim_overrides(models["task"], tmp_path / "grasps", task_map={"source": "model", "model_path": str(models["taskmap"])}))
    assert sim_config().task_map.source == "model"  # the default: predicted maps, as on the robot
    service = DaemonService(cfg)
    try:
        assert isinstance(service.task_map_model, OnnxTaskMapSource)
        job = _grasp(service, "pour", 103)
        assert job.outcome in ("success", "failure"), job.reason
        assert "task_map_s" in job.result["timings_s"]  # a map was made for the frame
        closed = [a for a in job.attempts if a["skipped"] is None]
        assert all(a["candidate"]["task_score"] is not None for a in job.attempts)
        assert all(a["task_probability"] is not None for a in closed)  # the task-channel model ran on the predicted map
    finally:
        service.shutdown()


def _replay_dataset(path: Path) -> Path:
    rng = np.random.default_rng(0)
    with DatasetWriter(path) as w, w.scene("real-0", seed=1):
        for _ in range(2):
            w.add_observation(syn.observation(rng, scene_id="real-0", source="real", height=480, width=640))
    return path


def test_replay_camera_gets_predicted_maps_and_task_channel_models(models: dict[str, Path], tmp_path: Path) -> None:
    data = _replay_dataset(tmp_path / "recorded")
    camera = {"camera": {"type": "replay", "dataset_path": str(data)}}
    over = sim_overrides(models["task"], tmp_path / "grasps", task_map={"source": "model", "model_path": str(models["taskmap"])})
    cfg = sim_config({**over, **camera})
    assert cfg.device_type("camera") == "replay" and cfg.task_maps_available
    # without a map source a camera that is not simulated cannot feed a task-channel model: refused, as before
    with pytest.raises(ConfigError, match="task"):
        DaemonService(sim_config({**over, **camera, "task_map": {"source": "none"}}))
    with pytest.raises(ConfigError, match="only with a simulated camera"):
        sim_config({**over, **camera, "task_map": {"source": "ground_truth"}})
    service = DaemonService(cfg)
    try:
        job = _grasp(service, "handover", 5)
        assert job.outcome != "error", job.reason
        assert "task_map_s" in job.result["timings_s"]
    finally:
        service.shutdown()


@pytest.mark.parametrize("kind", ["truncated", "grasp_model"])
def test_a_bad_task_map_model_is_refused_at_start_nothing_opened(models: dict[str, Path], tmp_path: Path, kind: str) -> None:
    if kind == "truncated":
        bad = tmp_path / "taskmap-truncated.onnx"
        bad.write_bytes(models["taskmap"].read_bytes()[:2000])
        error: type[Exception] = TaskMapModelFileError
    else:
        bad, error = models["commit"], TaskMapModelMismatchError
    log_dir = tmp_path / "grasps"
    cfg = sim_config(sim_overrides(models["commit"], log_dir, task_map={"source": "model", "model_path": str(bad)}))
    threads = {t.name for t in threading.enumerate()}
    with pytest.raises(error) as info:
        DaemonService(cfg)
    assert bad.name in str(info.value) and "fix:" in str(info.value) and info.value.field == "task_map.model_path"
    assert not log_dir.exists()  # no attempt log
    assert {t.name for t in threading.enumerate()} <= threads  # no worker, no watchdog
