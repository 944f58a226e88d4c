"""Sim scenes with ground-truth task maps for the task-map model: rendering, training arrays, and scoring a source.

Scenes come from :class:`hal.sim.world.SimWorld` (seeded: a seed always gives the same scene) seen by the head camera
(:class:`hal.sim.camera.SimDepthCamera`, D435-like depth noise), whose ``task_map`` renders the per-part labels of the
object library. Splits follow the object library: ``"train"`` draws training shapes of ``families`` only; ``"test"`` draws
the held-out shapes of those families and every shape of ``held_out_families``. Needs sapien (the ``sim`` extra), not torch.
"""

from __future__ import annotations

import hashlib
import logging
import statistics
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import HalError
from hal.sim.camera import SimDepthCamera
from hal.sim.config import FAMILIES, SimWorldConfig
from hal.sim.world import SimWorld
from hal.tasks import TASKS
from hal.types import DepthFrame
from policy.metrics import roc_auc
from policy.taskmap import area_sum, downsample_frame, input_intrinsics

log = logging.getLogger(__name__)

# the grasp model's split (scripts/build_default_model.sh): these families train, bowl and composite are never seen
TRAIN_FAMILIES: tuple[str, ...] = ("mug", "bottle", "box", "can", "tool", "convex")
HELD_OUT_FAMILIES: tuple[str, ...] = tuple(f for f in FAMILIES if f not in TRAIN_FAMILIES)
IOU_THRESHOLD = 0.5


@dataclass(frozen=True, kw_only=True)
class SceneSpec:
    """Which scenes to render."""

    split: str = "train"  # "train" | "test" | "all" (hal.sim.objects.ObjectLibrary)
    families: tuple[str, ...] = TRAIN_FAMILIES
    held_out_families: tuple[str, ...] = HELD_OUT_FAMILIES  # only the "test" (and "all") split draws them
    n_objects: tuple[int, int] = (1, 5)  # objects per scene, inclusive

    def world_config(self) -> Any:

        fams = self.families if self.split == "train" else tuple(f for f in self.families if f not in self.held_out_families)
        return SimWorldConfig(split=self.split, families=fams, held_out_families=self.held_out_families, n_objects=self.n_objects)

    def to_dict(self) -> dict[str, Any]:
        return {"split": self.split, "families": list(self.families), "held_out_families": list(self.held_out_families),
                "n_objects": list(self.n_objects)}


@dataclass
class RenderedScene:
    seed: int
    frame: DepthFrame
    object_index: NDArray[np.int32]  # per pixel, -1 off the objects
    task_maps: dict[str, NDArray[np.float32]]  # ground truth, frame size
    families: list[str]


def render_scenes(seeds: Sequence[int], spec: SceneSpec) -> Iterator[RenderedScene]:
    """One frame per seed (seeds whose scene cannot be built are skipped with a warning)."""

    world = SimWorld(spec.world_config())
    camera = SimDepthCamera(world=world)
    try:
        for seed in seeds:
            try:
                world.reset(int(seed))
                if not camera.is_connected:
                    camera.connect()
                frame = camera.capture()
            except HalError as exc:
                log.warning("scene %d skipped: %s", seed, exc)
                continue
            yield RenderedScene(seed=int(seed), frame=frame, object_index=camera.object_mask(),
                                task_maps={t: camera.task_map(t) for t in TASKS},
                                families=[o.spec.family for o in world.objects])
    finally:
        camera.close()
        world.close()


# ------------------------------------------------------------------------------------------------------------------------------
# Training arrays


@dataclass
class TaskMapData:
    """Downsampled inputs and soft targets of rendered scenes (what training needs; kept in memory as compact dtypes)."""

    depth: NDArray[np.float16]  # (N, h, w) mean valid depth per input pixel, m
    valid: NDArray[np.uint8]  # (N, h, w) valid fraction x 255
    rgb: NDArray[np.uint8] | None  # (N, h, w, 3) or None
    target: NDArray[np.uint8]  # (N, T + 1, h_out, w_out) compatible fraction per task, object fraction last, x 255
    seeds: NDArray[np.int64]
    # (N, 4) fx, fy, cx, cy of the downsampled depth (policy.taskmap.input_intrinsics): what the height channel needs;
    # None in chunks rendered before it was kept
    camera: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    def digest(self) -> str:
        """SHA-256 of the arrays: the training data's identity, recorded in the exported model."""
        h = hashlib.sha256()
        for a in (self.depth, self.valid, self.target, self.seeds, *(() if self.rgb is None else (self.rgb,)),
                  *(() if self.camera is None else (self.camera,))):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def save(self, path: Any) -> None:
        arrays = {"depth": self.depth, "valid": self.valid, "target": self.target, "seeds": self.seeds}
        if self.rgb is not None:
            arrays["rgb"] = self.rgb
        if self.camera is not None:
            arrays["camera"] = self.camera
        np.savez(path, **arrays)  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: Any) -> TaskMapData:
        with np.load(path) as z:
            return cls(depth=z["depth"], valid=z["valid"], rgb=z["rgb"] if "rgb" in z else None, target=z["target"],
                       seeds=z["seeds"], camera=z["camera"] if "camera" in z else None)


def scene_arrays(scene: RenderedScene, input_hw: tuple[int, int], output_hw: tuple[int, int], *, rgb: bool) -> tuple[Any, ...]:
    f = scene.frame
    depth, vf, col = downsample_frame(f.depth_m, f.valid, f.rgb if rgb else None, *input_hw)
    on = scene.object_index >= 0
    ones = area_sum(np.ones(on.shape), *output_hw)
    maps = [area_sum(scene.task_maps[t], *output_hw) / ones for t in TASKS] + [area_sum(on, *output_hw) / ones]
    target = np.clip(np.round(np.stack(maps) * 255.0), 0, 255).astype(np.uint8)
    vq = np.clip(np.round(vf * 255.0), 0, 255).astype(np.uint8)
    cq = None if col is None else np.clip(np.round(col), 0, 255).astype(np.uint8)
    return depth.astype(np.float16), vq, cq, target, np.asarray(input_intrinsics(f.intrinsics, *input_hw))


def build_data(seeds: Sequence[int], spec: SceneSpec, input_hw: tuple[int, int], output_hw: tuple[int, int], *,
               rgb: bool = False, progress: Any = None) -> TaskMapData:
    """Render ``seeds`` and keep the training arrays. ``progress(i, n)`` is called after each scene."""
    ds, vs, cs, ts, ss, ks = [], [], [], [], [], []
    for i, scene in enumerate(render_scenes(seeds, spec)):
        d, v, c, t, k = scene_arrays(scene, input_hw, output_hw, rgb=rgb)
        ks.append(k)
        ds.append(d)
        vs.append(v)
        cs.append(c)
        ts.append(t)
        ss.append(scene.seed)
        if progress is not None:
            progress(i + 1, len(seeds))
    if not ds:
        raise ValueError("no scene could be rendered")
    return TaskMapData(depth=np.stack(ds), valid=np.stack(vs), rgb=np.stack(cs) if rgb else None, target=np.stack(ts),
                       seeds=np.asarray(ss, dtype=np.int64), camera=np.stack(ks))


# ------------------------------------------------------------------------------------------------------------------------------
# Scoring a task-map source against the ground truth


def iou(y: NDArray[np.bool_], p: NDArray[np.bool_]) -> float:
    """|P and T| / |P or T| (1.0 when both are empty: nothing to find and nothing claimed)."""
    union = int(np.count_nonzero(y | p))
    return 1.0 if union == 0 else float(np.count_nonzero(y & p)) / union


def task_iou(y: NDArray[np.bool_], p: NDArray[np.bool_]) -> float | None:
    """A task's IoU, or None when the truth has no compatible pixel. Then the IoU only says whether the source claimed
    any pixel at all (1.0 or 0.0), as the AUC is undefined without both classes; ``predicted_fraction`` tells how much
    it claimed (scenes of the held-out families have no ``open`` part)."""
    return None if not y.any() else iou(y, p)


def evaluate_source(source: Any, scenes: Sequence[RenderedScene] | Iterator[RenderedScene], *,
                    timing_frames: int = 20) -> dict[str, Any]:
    """Per task AUC and IoU (prediction and truth thresholded at 0.5) on the ground truth's object pixels, pooled over the
    scenes; ``mean_auc`` over the tasks with both classes present, ``min_iou`` over those with a compatible pixel
    (``task_iou``); ``ms_median``: one frame through the source (input
    preparation, onnxruntime, one task map resized to the frame), median over ``timing_frames`` frames, cache cleared;
    ``cpu_ms_median`` the same in CPU time of the calling thread (onnxruntime with one thread runs on it), which a loaded
    machine does not inflate."""
    ys: dict[str, list[NDArray[np.bool_]]] = {t: [] for t in TASKS}
    ps: dict[str, list[NDArray[np.float32]]] = {t: [] for t in TASKS}
    obj_y: list[NDArray[np.bool_]] = []
    obj_p: list[NDArray[np.float32]] = []
    times: list[float] = []
    cpu: list[float] = []  # this thread's CPU time: what the frame costs a core, even on a machine others load
    families: dict[str, int] = {}
    n = 0
    for scene in scenes:
        n += 1
        on = scene.object_index >= 0
        for fam in scene.families:
            families[fam] = families.get(fam, 0) + 1
        if len(times) < timing_frames:
            source._last = None  # time the whole path, not the per-frame cache
            t0, c0 = time.perf_counter(), time.thread_time()
            source.task_map(scene.frame, TASKS[0])
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        for t in TASKS:
            ys[t].append(scene.task_maps[t][on] >= 0.5)
            ps[t].append(source.task_map(scene.frame, t)[on])
        # the object mask on every pixel, subsampled (the background is most of the frame)
        om = source.object_mask(scene.frame)
        obj_y.append(on[::4, ::4].ravel())
        obj_p.append(om[::4, ::4].ravel())
    if n == 0:
        raise ValueError("no scene to evaluate")
    per: dict[str, dict[str, Any]] = {}
    for t in TASKS:
        y = np.concatenate(ys[t])
        p = np.concatenate(ps[t])
        auc = roc_auc(y.astype(np.int64), p.astype(np.float64))
        ti = task_iou(y, p >= IOU_THRESHOLD)
        per[t] = {"auc": None if np.isnan(auc) else round(auc, 4), "iou": None if ti is None else round(ti, 4),
                  "positive_fraction": round(float(y.mean()), 4),
                  "predicted_fraction": round(float(np.mean(p >= IOU_THRESHOLD)), 4), "pixels": int(y.size)}
    aucs = [v["auc"] for v in per.values() if v["auc"] is not None]
    ious = [v["iou"] for v in per.values() if v["iou"] is not None]
    oy, op = np.concatenate(obj_y), np.concatenate(obj_p)
    ms = [1e3 * x for x in times]
    return {
        "scenes": n, "tasks": per, "mean_auc": round(float(np.mean(aucs)), 4) if aucs else None,
        "min_iou": round(min(ious), 4) if ious else None,
        "object_iou": round(iou(oy, op >= IOU_THRESHOLD), 4),
        "object_auc": round(float(roc_auc(oy.astype(np.int64), op.astype(np.float64))), 4),
        "ms_median": round(statistics.median(ms), 3), "ms_p90": round(float(np.percentile(ms, 90)), 3),
        "cpu_ms_median": round(statistics.median(1e3 * x for x in cpu), 3),
        "timing_frames": len(ms), "objects_by_family": dict(sorted(families.items())),
        **{f"{t}_auc": per[t]["auc"] for t in TASKS}, **{f"{t}_iou": per[t]["iou"] for t in TASKS},
    }


__all__ = [
    "HELD_OUT_FAMILIES",
    "TRAIN_FAMILIES",
    "RenderedScene",
    "SceneSpec",
    "TaskMapData",
    "build_data",
    "evaluate_source",
    "iou",
    "task_iou",
    "render_scenes",
]
