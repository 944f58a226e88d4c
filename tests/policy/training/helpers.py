"""A small task-map model really trained (a few steps, on synthetic scenes: a raised box is the object, its top half is
compatible with every task) and exported, for the tests of the robot side, the CLI and the daemon."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hal.tasks import TASKS
from hal.types import CameraIntrinsics
from policy.training.scenes import TaskMapData

INPUT_HW = (48, 64)


def synthetic_data(n: int, *, seed: int = 0, rgb: bool = False) -> TaskMapData:
    rng = np.random.default_rng(seed)
    h, w = INPUT_HW
    depth = np.full((n, h, w), 0.8, dtype=np.float32) + rng.normal(0, 0.002, (n, h, w)).astype(np.float32)
    target = np.zeros((n, len(TASKS) + 1, h // 2, w // 2), dtype=np.uint8)
    for i in range(n):
        y0, x0 = rng.integers(4, h - 20), rng.integers(4, w - 24)
        depth[i, y0 : y0 + 16, x0 : x0 + 20] -= 0.06
        target[i, -1, y0 // 2 : (y0 + 16) // 2, x0 // 2 : (x0 + 20) // 2] = 255
        target[i, :-1, y0 // 2 : (y0 + 8) // 2, x0 // 2 : (x0 + 20) // 2] = 255
    col = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8) if rgb else None
    k = CameraIntrinsics.from_fov(w, h, np.deg2rad(58.0))
    camera = np.tile([k.fx, k.fy, k.cx, k.cy], (n, 1))
    return TaskMapData(depth=depth.astype(np.float16), valid=np.full((n, h, w), 255, dtype=np.uint8), rgb=col, target=target,
                       seeds=np.arange(n, dtype=np.int64), camera=camera)


def export_small_model(path: Path, *, rgb: bool = False, height: bool = False, epochs: int = 2) -> Path:
    from policy.training.taskmap import TaskMapNetConfig, TaskMapTrainConfig, export_onnx, load_checkpoint, save_checkpoint, train

    data, val = synthetic_data(24, seed=0, rgb=rgb), synthetic_data(6, seed=1, rgb=rgb)
    cfg = TaskMapTrainConfig(epochs=epochs, batch_size=8, crop_hw=(32, 48), threads=1, rgb=rgb, height=height,
                             net=TaskMapNetConfig(widths=(8, 16), dilations=(2,)))
    result = train(data, val, cfg)
    run = save_checkpoint(result, path.parent / f"{path.stem}-run", extra={"input_hw": list(INPUT_HW)})
    net, doc = load_checkpoint(run)
    export_onnx(net, doc, path, input_hw=INPUT_HW, metrics={"note": "test model"})
    return path
