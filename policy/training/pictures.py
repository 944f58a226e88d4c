"""Predicted and true task maps over the image (the paper's Fig. 4b), one PNG per scene: a column per task, the predicted
map over the image on top, the simulator's ground truth below; green = compatible, red = not, on the objects (the
ground truth's object pixels), cropped to the objects."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hal.tasks import TASKS

MARGIN_PX = 24
TILE_W_PX = 300


def _base(scene: Any) -> NDArray[np.uint8]:
    f = scene.frame
    if f.rgb is not None:
        img = f.rgb.astype(np.float32)
    else:
        d = np.where(f.valid, f.depth_m, np.nan)
        lo, hi = np.nanpercentile(d, 1), np.nanpercentile(d, 99)
        g = np.nan_to_num(1.0 - (d - lo) / max(hi - lo, 1e-6), nan=0.0) * 255.0
        img = np.repeat(g[..., None], 3, axis=2)
    return (0.45 * img + 0.55 * img.mean(axis=2, keepdims=True)).astype(np.uint8)  # muted, so the colours read


def _overlay(base: NDArray[np.uint8], heat: NDArray[np.float32], on: NDArray[np.bool_]) -> NDArray[np.uint8]:
    h = np.clip(heat, 0.0, 1.0)[..., None]
    col = np.concatenate([(1.0 - h) * 230.0, h * 200.0, np.full_like(h, 30.0)], axis=2)  # RGB: red -> green
    out = base.astype(np.float32)
    out[on] = 0.35 * out[on] + 0.65 * col[on]
    return out.astype(np.uint8)


def scene_picture(source: Any, scene: Any) -> NDArray[np.uint8]:
    """The RGB picture of one scene (rows: predicted, true; columns: tasks)."""
    on = scene.object_index >= 0
    ys, xs = np.nonzero(on)
    H, W = on.shape
    y0, y1, x0, x1 = 0, H, 0, W
    if len(ys):
        y0, y1 = max(0, int(ys.min()) - MARGIN_PX), min(H, int(ys.max()) + MARGIN_PX)
        x0, x1 = max(0, int(xs.min()) - MARGIN_PX), min(W, int(xs.max()) + MARGIN_PX)
    base = _base(scene)
    rows = []
    for label, maps in (("predicted", {t: source.task_map(scene.frame, t) for t in TASKS}), ("true", scene.task_maps)):
        tiles = []
        for t in TASKS:
            crop = _overlay(base, maps[t], on)[y0:y1, x0:x1]
            scale = TILE_W_PX / crop.shape[1]
            tile = np.asarray(cv2.resize(crop, (TILE_W_PX, max(1, round(crop.shape[0] * scale))), interpolation=cv2.INTER_AREA),
                              dtype=np.uint8)
            cv2.putText(tile, f"{t} ({label})", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)


def write_pictures(source: Any, scenes: list[Any], out_dir: Path) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for sc in scenes:
        p = out_dir / f"scene-{sc.seed}.png"
        cv2.imwrite(str(p), cv2.cvtColor(scene_picture(source, sc), cv2.COLOR_RGB2BGR))
        paths.append(str(p))
    return paths


__all__ = ["scene_picture", "write_pictures"]
