"""The robot side of the task-map model: frame -> input, the onnxruntime source, and every way a model file is refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.tasks import TASKS
from hal.types import CameraIntrinsics, DepthFrame
from policy.taskmap import (
    METADATA_KEY,
    OnnxTaskMapSource,
    TaskMapModelError,
    TaskMapModelFileError,
    TaskMapModelMismatchError,
    downsample_frame,
    input_intrinsics,
    normalise,
    prepare_input,
    read_taskmap_metadata,
    resize_matrix,
    table_height,
)
from tests.policy.training.helpers import INPUT_HW, export_small_model

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_small_model(tmp_path_factory.mktemp("taskmap") / "small.onnx")


def frame(h: int = 96, w: int = 128, *, rgb: bool = False, seq: int = 1) -> DepthFrame:
    rng = np.random.default_rng(seq)
    depth = np.full((h, w), 0.8, dtype=np.float32)
    depth[30:60, 40:80] = 0.72
    valid = rng.random((h, w)) > 0.05
    depth[~valid] = 0.0
    return DepthFrame(depth_m=depth, valid=valid, timestamp_s=0.5 * seq, seq=seq,
                      intrinsics=CameraIntrinsics.from_fov(w, h, np.deg2rad(58.0)), T_world_camera=np.eye(4),
                      rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8) if rgb else None)


def test_downsample_averages_valid_pixels_only() -> None:
    depth = np.array([[1.0, 3.0], [0.0, 0.0]], dtype=np.float32)
    valid = np.array([[True, True], [False, False]])
    d, vf, col = downsample_frame(depth, valid, None, 1, 1)
    assert d[0, 0] == pytest.approx(2.0) and vf[0, 0] == pytest.approx(0.5) and col is None
    with pytest.raises(ConfigError, match="below the task-map model's input"):
        downsample_frame(depth, valid, None, 4, 4)


def test_input_is_depth_relative_to_the_frame_median(model: Path) -> None:
    meta = read_taskmap_metadata(model)
    x = prepare_input(frame(), meta)
    assert x.shape == (2, *INPUT_HW) and x.dtype == np.float32
    scale = meta["normalisation"]["depth_scale_m"]
    # the table (most of the frame) is at 0; the raised box is 8 cm nearer: -0.08 / scale
    assert np.median(x[0]) == pytest.approx(0.0, abs=1e-6)
    assert x[0].min() == pytest.approx(-0.08 / scale, rel=0.05)
    assert 0.85 < x[1].mean() <= 1.0  # the valid fraction


def test_resize_matrix_is_a_partition_of_unity() -> None:
    m = resize_matrix(4, 10)
    assert m.shape == (10, 4) and np.allclose(m.sum(axis=1), 1.0)
    assert np.allclose(m @ np.arange(4.0), np.clip((np.arange(10) + 0.5) * 0.4 - 0.5, 0, 3), atol=1e-6)


def test_source_gives_frame_sized_maps_one_prediction_per_frame(model: Path) -> None:
    src = OnnxTaskMapSource(model)
    f = frame()
    maps = {t: src.task_map(f, t) for t in TASKS}
    for m in maps.values():
        assert m.shape == f.depth_m.shape and m.dtype == np.float32 and 0.0 <= m.min() <= m.max() <= 1.0
    first = src.predict(f)
    assert src.predict(f) is first  # cached: the four tasks cost one inference
    assert src.predict(frame(seq=2)) is not first
    assert src.object_mask(f).shape == f.depth_m.shape
    assert set(src.tasks) == set(TASKS) and not src.uses_rgb
    with pytest.raises(ConfigError, match="must be one of"):
        src.task_map(f, "juggle")
    with pytest.raises(ConfigError, match="intra_op_threads"):
        OnnxTaskMapSource(model, intra_op_threads=0)


def test_rgb_model_needs_colour(tmp_path: Path) -> None:
    src = OnnxTaskMapSource(export_small_model(tmp_path / "rgb.onnx", rgb=True, epochs=1))
    assert src.uses_rgb and src.metadata["input"]["channels"] == ["depth", "valid", "r", "g", "b"]
    assert src.task_map(frame(rgb=True), "pour").shape == (96, 128)
    with pytest.raises(ConfigError, match="needs colour"):
        src.task_map(frame(rgb=False, seq=3), "pour")


def _tilted_table(h: int = 120, w: int = 160, *, box_m: float = 0.05) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics]:
    """Depth of a table 0.65 m below a camera pitched 55 degrees down (as the sim's head camera), with a box top
    ``box_m`` above it in the middle of the image, and 5 % of pixels invalid."""
    k = CameraIntrinsics.from_fov(w, h, np.deg2rad(58.0))
    pitch = np.deg2rad(55.0)
    normal = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])  # the table's up, in the camera frame (y down, z forward)
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones((h, w))], axis=-1)
    # a plane n . X = -d (d: the camera's height above it) meets the ray t * r at t = -d / (n . r)
    dist = np.full((h, w), 0.65)
    dist[h // 3 : h // 2, w // 3 : 2 * w // 3] -= box_m
    depth = (-dist / (rays @ normal)).astype(np.float32)
    valid = np.random.default_rng(0).random((h, w)) > 0.05
    return np.where(valid, depth, 0.0).astype(np.float32), valid, k


def test_table_height_is_the_same_over_a_tilted_table() -> None:
    depth, valid, k = _tilted_table()
    fit = table_height(depth, valid, (k.fx, k.fy, k.cx, k.cy))
    box = np.zeros_like(valid)
    box[40:60, 53:106] = True
    assert np.abs(fit[valid & ~box]).max() < 1e-4  # the table is 0 wherever the camera sees it
    assert np.allclose(fit[valid & box], 0.05, atol=1e-4)  # the box top is 5 cm up, not "the depth minus the median"
    assert np.all(fit[~valid] == 0.0)
    rel = depth[valid & ~box]
    assert rel.max() - rel.min() > 0.3  # while depth alone spans 30 cm of table


def test_input_intrinsics_follow_the_area_downsampling() -> None:
    k = CameraIntrinsics(width=640, height=480, K=np.array([[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]]))
    assert input_intrinsics(k, 240, 320) == pytest.approx((307.5, 307.5, 159.75, 119.75))
    # the back-projection at the input resolution matches the frame's: a 2x2 block's centre is the mean of its pixels'
    depth, valid, kf = _tilted_table(240, 320)
    d, vf, _ = downsample_frame(depth, valid, None, 120, 160)
    small = table_height(d, vf > 0.5, input_intrinsics(kf, 120, 160))
    assert np.median(np.abs(small[vf == 1.0][:2000])) < 2e-3


def test_height_model_takes_the_height_channel_and_needs_intrinsics(tmp_path: Path) -> None:
    src = OnnxTaskMapSource(export_small_model(tmp_path / "height.onnx", height=True, epochs=1))
    assert src.metadata["input"]["channels"] == ["depth", "valid", "height"] and not src.uses_rgb
    x = prepare_input(frame(), src.metadata)
    scale = src.metadata["normalisation"]["depth_scale_m"]
    assert x.shape == (3, *INPUT_HW)
    assert np.median(x[2]) == pytest.approx(0.0, abs=1e-3) and x[2].max() == pytest.approx(0.08 / scale, rel=0.05)
    assert src.task_map(frame(), "open").shape == (96, 128)
    with pytest.raises(ConfigError, match="needs the camera intrinsics"):
        normalise(x[0], x[1], None, src.metadata["input"]["channels"], src.metadata["normalisation"])


def _rewrite(src: Path, dst: Path, change: object) -> Path:
    import onnx

    proto = onnx.load(str(src))
    for p in proto.metadata_props:
        if p.key == METADATA_KEY:
            meta = json.loads(p.value)
            p.value = json.dumps(change(meta)) if callable(change) else str(change)
    onnx.save(proto, str(dst))
    return dst


def test_every_bad_file_is_refused_naming_the_file_and_the_fix(model: Path, tmp_path: Path) -> None:
    data = model.read_bytes()
    cases: dict[str, tuple[type[TaskMapModelError], str]] = {}
    (tmp_path / "empty.onnx").write_bytes(b"")
    cases["empty.onnx"] = (TaskMapModelFileError, "empty")
    (tmp_path / "truncated.onnx").write_bytes(data[: len(data) // 2])
    cases["truncated.onnx"] = (TaskMapModelFileError, "not a complete ONNX file")
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF  # inside the weights
    (tmp_path / "flipped.onnx").write_bytes(bytes(flipped))
    cases["flipped.onnx"] = (TaskMapModelFileError, "checksum|cannot load")
    cases["missing.onnx"] = (TaskMapModelFileError, "no task-map model file")
    _rewrite(model, tmp_path / "tasks.onnx", lambda m: {**m, "tasks": list(reversed(m["tasks"]))})
    cases["tasks.onnx"] = (TaskMapModelMismatchError, "predicts tasks")
    _rewrite(model, tmp_path / "version.onnx", lambda m: {**m, "format_version": 99})
    cases["version.onnx"] = (TaskMapModelMismatchError, "version 99")
    _rewrite(model, tmp_path / "json.onnx", "{not json")
    cases["json.onnx"] = (TaskMapModelMismatchError, "not valid JSON")
    _rewrite(model, tmp_path / "shape.onnx", lambda m: {**m, "input": {**m["input"], "height_px": 64}})
    cases["shape.onnx"] = (TaskMapModelMismatchError, "the graph takes")
    for name, (kind, message) in cases.items():
        with pytest.raises(kind, match=message) as info:
            OnnxTaskMapSource(tmp_path / name)
        text = str(info.value)
        assert name in text and "fix:" in text and info.value.field == "task_map.model_path", text


def test_the_grasp_model_is_not_a_task_map_model() -> None:
    with pytest.raises(TaskMapModelMismatchError, match="grasp-success model, not a task-map model"):
        OnnxTaskMapSource(REPO / "models" / "vtgrasp-default.onnx")


def test_the_robot_side_imports_no_torch() -> None:
    code = "import sys, policy.taskmap; assert 'torch' not in sys.modules and 'sapien' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)


def test_the_shipped_model_opens_and_says_how_it_was_made() -> None:
    path = REPO / "models" / "vtgrasp-taskmap.onnx"
    meta = read_taskmap_metadata(path)
    assert path.stat().st_size < 2_000_000
    assert meta["tasks"] == list(TASKS) and len(meta["training"]["data_sha256"]) == 64
    # depth only (any depth camera feeds it), with the height above the table fit to it with the camera intrinsics
    assert meta["input"]["channels"] == ["depth", "valid", "height"]
    aug = meta["training"]["augmentation"]  # trained with the shape augmentation (models/README.md)
    assert aug["zoom_range"][0] < 1.0 < aug["zoom_range"][1] and aug["relief_range"][0] < 1.0 < aug["relief_range"][1]
    test = meta["metrics"]["test"]
    assert test["scenes"] >= 20 and set(test["tasks"]) == set(TASKS) and test["graph_sha256"] == meta["graph_sha256"]


def test_the_source_resizes_with_the_resize_matrix_weights(model: Path) -> None:
    src = OnnxTaskMapSource(model)
    a = np.random.default_rng(0).random((12, 16)).astype(np.float32)
    want = resize_matrix(12, 48) @ a @ resize_matrix(16, 64).T
    assert np.allclose(src.resize(a, 48, 64), want, atol=1e-4)


def test_whole_and_uneven_blocks_average_alike() -> None:
    rng = np.random.default_rng(1)
    depth = rng.random((48, 64)).astype(np.float32)
    valid = rng.random((48, 64)) > 0.3
    d, vf, _ = downsample_frame(depth, valid, None, 24, 32)  # whole 2x2 blocks
    ref = np.where(valid, depth, 0).reshape(24, 2, 32, 2).sum((1, 3)) / np.maximum(valid.reshape(24, 2, 32, 2).sum((1, 3)), 1)
    assert np.allclose(d, ref, atol=1e-6) and np.allclose(vf, valid.reshape(24, 2, 32, 2).mean((1, 3)))
    d2, _, _ = downsample_frame(depth, valid, None, 20, 30)  # uneven blocks take the other path
    assert d2.shape == (20, 30) and np.isfinite(d2).all()
