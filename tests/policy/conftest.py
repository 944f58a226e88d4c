"""Shared fixtures of the predictor tests: synthetic data whose label depends on the input, and one small trained model.

Fixture names start with ``pred_`` so they cannot collide with fixtures of tests/policy/dataset/.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]

# A network small enough that training it in a test takes about a second.
TINY_MODEL = {"widths": [8, 16], "hidden": 16, "dropout": 0.0}
ENCODER_CONFIG = {"version": 1, "representation": "constant", "view": "crop", "task_channel": False, "size_px": [32, 32]}


def synthetic(n: int = 600, *, seed: int = 0, hw: int = 32, n_groups: int = 30, tasks: bool = False) -> dict[str, Any]:
    """Depth (channel 0) and one tactile channel; success iff a contact blob sits on both sides of the image centre (two-sided
    pinch), which only the tactile channel shows. With ``tasks``, a third channel (task map) and a task label that is 1 iff
    the blob pair sits on the top half, where the task map is high."""
    rng = np.random.default_rng(seed)
    c = 3 if tasks else 2
    X = np.zeros((n, c, hw, hw), dtype=np.float32)
    X[:, 0] = 0.6 + 0.01 * rng.standard_normal((n, hw, hw))
    y = rng.integers(0, 2, n)
    task_y = np.full(n, np.nan)
    names = np.array([""] * n, dtype=object)
    r = hw // 2
    for i in range(n):
        row = int(rng.integers(4, hw - 4))
        X[i, 0, row - 3 : row + 3, r - 6 : r + 6] -= 0.05  # the object, always present
        cols = (r - 8, r + 7) if y[i] else ((r - 8, r - 6) if rng.random() < 0.5 else (r + 5, r + 7))
        for col in cols:
            X[i, 1, row - 1 : row + 2, col - 1 : col + 2] = 1.0
        if tasks:
            X[i, 2, : hw // 2] = 1.0
            task_y[i] = float(row < hw // 2)
            names[i] = "carry" if i % 2 else "pour"
    groups = np.array([f"obj{g:03d}" for g in rng.integers(0, n_groups, n)])
    out: dict[str, Any] = {"X": X, "y": y, "groups": groups}
    if tasks:
        out.update(task_y=task_y, tasks=names)
    return out


@dataclass
class Trained:
    run_dir: Path
    onnx_path: Path
    model: Any
    metadata: dict[str, Any]
    data: dict[str, Any]


def _train_and_export(tmp: Path, *, tasks: bool) -> Trained:
    from policy.training.export import export_checkpoint
    from policy.training.train import TrainConfig, TrainingData, load_checkpoint, train_model

    data = synthetic(400, seed=3, tasks=tasks)
    names = ("depth", "tactile_constant", "task") if tasks else ("depth", "tactile_constant")
    enc = {**ENCODER_CONFIG, "task_channel": tasks}
    td = TrainingData(**data, channel_names=names, encoder_config=enc, source={"kind": "synthetic", "seed": 3})
    run = tmp / ("run_task" if tasks else "run")
    train_model(td, config=TrainConfig(max_epochs=6, seed=0, learning_rate=3e-3, model=TINY_MODEL), out_dir=run)
    onnx_path = tmp / ("task.onnx" if tasks else "model.onnx")
    export_checkpoint(run, onnx_path)
    model, meta = load_checkpoint(run)
    return Trained(run, onnx_path, model, meta, data)


@pytest.fixture(scope="session")
def pred_trained(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    return _train_and_export(tmp_path_factory.mktemp("pred"), tasks=False)


@pytest.fixture(scope="session")
def pred_trained_task(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    return _train_and_export(tmp_path_factory.mktemp("pred_task"), tasks=True)


# ------------------------------------------------------------------------------------------------------------------------------
# A small grasp dataset in the project's format (policy.dataset), built from the dataset's synthetic records with wrist poses
# above the table so the taxels project into the camera image.

OBJECTS = [("mug", i) for i in range(4)] + [("box", i) for i in range(4)] + [("bottle", i) for i in range(4)]


def write_grasp_dataset(path: Path, *, scenes: int = 24, attempts_per_scene: int = 4, seed: int = 0,
                        objects: list[tuple[str, int]] | None = None) -> dict[str, Any]:
    """Each scene: one observation with one object (a (family, shape_id) from ``objects``, default OBJECTS, reused across
    scenes); each attempt: a top-down pinch at a random point over the table. Success iff at least 6 taxels are in contact
    (so the tactile channels carry the label); every attempt has a task and its heat map."""
    import dataclasses

    from hal.geometry import make_pose
    from policy.dataset import DatasetWriter, Labels, LabelSource, ObjectInfo
    from policy.dataset import synthetic as syn

    rng = np.random.default_rng(seed)
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # wrist +y (approach) = world -z
    truth: dict[str, Any] = {"objects": [], "success": []}
    with DatasetWriter(path) as w:
        for s in range(scenes):
            library = OBJECTS if objects is None else objects
            family, shape = library[s % len(library)]
            name = f"{family}-{shape}"
            obs = syn.observation(rng, scene_id=f"scene{s:03d}", height=48, width=64)
            obj = ObjectInfo(object_id=name, family=family, T_world_object=np.eye(4))
            obs = dataclasses.replace(obs, objects=(obj,))
            with w.scene(obs.scene_id, seed=s):
                oid = w.add_observation(obs)
                for _ in range(attempts_per_scene):
                    a = syn.attempt(rng, oid, with_prediction=False)
                    T = make_pose(R, [rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), 0.2])
                    ok = int(a.tactile.contact.sum()) >= 6
                    task = str(rng.choice(syn.TASKS))
                    labels = Labels(grasp_success=ok, source=LabelSource.SIM_ORACLE, task=task,
                                    task_success=bool(ok and rng.random() < 0.7))
                    a = dataclasses.replace(a, T_world_wrist=T, T_world_wrist_actual=T, labels=labels, meta={})
                    w.add_attempt(a)
                    truth["objects"].append(name)
                    truth["success"].append(ok)
    return truth


@pytest.fixture(scope="session")
def pred_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("grasps") / "ds"
    return path, write_grasp_dataset(path)


SMALL_ENCODER = {"representation": "constant", "view": "full", "output_height_px": 24, "output_width_px": 32}
