"""Per-pixel task compatibility from the depth image (the paper's visual semantics, its [10]), run with onnxruntime only.

    source = OnnxTaskMapSource("models/vtgrasp-taskmap.onnx")     # validated at open; one onnxruntime thread by default
    heat = source.task_map(frame, "pour")                           # HxW float32 in [0, 1], the frame's size
    GraspSelector(..., task_maps=source)                            # policy.selection.TaskMapSource

The model (trained by :mod:`policy.training.taskmap`, which needs torch; this module never imports it) is a small fully
convolutional network: depth (and colour when the model was trained with it) in, one heat map per task of
:data:`hal.tasks.TASKS` and an object mask out, at a fraction of the camera's resolution. What it expects is in the file:

- ``input``: the network's input size and channels (``depth``, ``valid``, optionally ``height``, optionally ``r``, ``g``,
  ``b``);
- ``normalisation``: how a frame becomes the input (:func:`prepare_input`, the same function training uses, so the two can
  never disagree): the frame is area-averaged down to the input size (invalid pixels left out), depth is taken relative to
  the median valid depth of the frame (the table, for a camera looking at one: the net sees shapes, not the camera's height)
  and divided by ``depth_scale_m``; ``height`` is each pixel's height above the frame's dominant plane (the table, fit to
  the back-projected pixels with the camera intrinsics: :func:`table_height`), divided by ``depth_scale_m`` too; colour
  is scaled by ``rgb_mean`` / ``rgb_std``;
- ``tasks`` (must equal :data:`hal.tasks.TASKS`), ``training`` (data digest, scenes, families) and ``metrics``.

The heat map returned for a task is P(compatible | object) x P(object), resized (bilinearly) to the frame: like the
simulator's ground truth it is near 0 on the table and the background.

A file that is missing, empty, truncated, corrupt, edited after export (its graph checksum), not a task-map model, or made
for other tasks or another input raises :class:`TaskMapModelError` (a :class:`~hal.errors.ConfigError` naming the file and
the fix) when it is opened, before anything else uses it.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hal.config import check_int
from hal.errors import ConfigError
from hal.tasks import TASKS
from hal.types import CameraIntrinsics, DepthFrame
from policy.predictor import graph_sha256

log = logging.getLogger(__name__)

FORMAT = "vtgrasp-taskmap"
FORMAT_VERSION = 1
METADATA_KEY = "vtgrasp.taskmap"  # not the grasp model's key: either file opened as the other is refused by name
GRASP_METADATA_KEY = "vtgrasp.metadata"
INPUT_NAME = "x"
OUTPUT_TASKS = "task_maps"
OUTPUT_OBJECT = "object_mask"
DEPTH_CHANNELS = ("depth", "valid")
HEIGHT_CHANNELS = ("height",)
RGB_CHANNELS = ("r", "g", "b")
# the input channel sets a model may take, in this order: depth always, then the height above the table, then colour
CHANNEL_SETS = (DEPTH_CHANNELS, DEPTH_CHANNELS + HEIGHT_CHANNELS, DEPTH_CHANNELS + RGB_CHANNELS,
                DEPTH_CHANNELS + HEIGHT_CHANNELS + RGB_CHANNELS)
FIELD = "task_map.model_path"


class TaskMapModelError(ConfigError):
    """A task-map model file cannot be used: ``path`` names it, the message says why, the hint how to fix it."""

    def __init__(self, path: str | Path, message: str, *, hint: str | None = None) -> None:
        self.path = Path(path)
        super().__init__(FIELD, f"{self.path}: {message}", hint=hint)


class TaskMapModelFileError(TaskMapModelError):
    """Missing, empty, truncated or corrupt, or its graph differs from the checksum recorded at export."""


class TaskMapModelMismatchError(TaskMapModelError):
    """A valid ONNX file, but not a task-map model, or one made for other tasks, another input or a camera it lacks."""


REBUILD_HINT = "rebuild it with scripts/build_taskmap_model.sh (or vtgrasp taskmap train + export)"


# ------------------------------------------------------------------------------------------------------------------------------
# Frame -> network input (shared with training)


def _bins(n_src: int, n_dst: int, what: str) -> NDArray[np.intp]:
    if n_src < n_dst:
        raise ConfigError("frame", f"the frame's {what} ({n_src} px) is below the task-map model's input ({n_dst} px)",
                          hint="use a camera mode at least as large as the model's input, or a model for smaller frames")
    return np.floor(np.linspace(0, n_src, n_dst + 1)[:-1]).astype(np.intp)


def area_sum(a: NDArray[Any], height: int, width: int) -> NDArray[np.float64]:
    """Sums of ``a`` (H, W[, C]) over a height x width grid of near-equal blocks (the area-average numerator)."""
    H, W = a.shape[:2]
    if H % height == 0 and W % width == 0:  # whole blocks (640x480 -> 320x240): block sums, 10x cheaper than reduceat
        fh, fw = H // height, W // width
        x = np.asarray(a, dtype=np.float32)
        acc = x[0::fh].copy()  # strided adds: far cheaper than a reshape summed over two axes
        for i in range(1, fh):
            acc += x[i::fh]
        out = acc[:, 0::fw].copy()
        for j in range(1, fw):
            out += acc[:, j::fw]
        return out.astype(np.float64)
    rows = _bins(a.shape[0], height, "height")
    cols = _bins(a.shape[1], width, "width")
    s = np.add.reduceat(np.asarray(a, dtype=np.float64), rows, axis=0)
    return np.add.reduceat(s, cols, axis=1)


def downsample_frame(depth_m: NDArray[np.floating[Any]], valid: NDArray[np.bool_], rgb: NDArray[np.uint8] | None,
                     height: int, width: int) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32] | None]:
    """(mean valid depth per block (0 where none), valid fraction per block, mean colour per block or None)."""
    v = np.asarray(valid, dtype=bool)
    H, W = v.shape
    exact = H % height == 0 and W % width == 0
    ones = np.full((height, width), (H // height) * (W // width), dtype=np.float64) if exact else area_sum(np.ones(v.shape), height, width)
    n_valid = area_sum(v, height, width)
    d_sum = area_sum(np.where(v, depth_m, 0.0), height, width)
    depth = np.where(n_valid > 0, d_sum / np.maximum(n_valid, 1.0), 0.0).astype(np.float32)
    col = None if rgb is None else (area_sum(rgb, height, width) / ones[..., None]).astype(np.float32)
    return depth, (n_valid / ones).astype(np.float32), col


def input_intrinsics(intrinsics: CameraIntrinsics, height: int, width: int) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of the frame area-averaged down to height x width: an input pixel's centre is the mean of the
    centres of the frame pixels it averages (OpenCV convention, pixel centres at integers)."""
    sx, sy = intrinsics.width / width, intrinsics.height / height
    return (intrinsics.fx / sx, intrinsics.fy / sy, (intrinsics.cx + 0.5) / sx - 0.5, (intrinsics.cy + 0.5) / sy - 0.5)


def table_height(depth: NDArray[np.float32], has: NDArray[np.bool_], intrinsics: tuple[float, float, float, float], *,
                 stride: int = 4, iterations: int = 4, min_band_m: float = 0.003) -> NDArray[np.float32]:
    """Each pixel's height in metres above the frame's dominant plane (0 where ``has`` is false).

    The plane is fit to the back-projected pixels (every ``stride``-th row and column) and refit ``iterations`` times to
    the points within three median deviations of the last fit (at least ``min_band_m``): objects, which stand off the
    table, drop out after the first fit. Its normal points toward the camera, so objects are positive. Height, unlike
    depth, is the same for an object wherever it stands in a tilted camera's view: a rim is a rim's height up."""
    fx, fy, cx, cy = intrinsics
    h, w = depth.shape
    ray_x = (np.arange(w, dtype=np.float64) - cx) / fx  # the ray through pixel (v, u) is (ray_x[u], ray_y[v], 1)
    ray_y = (np.arange(h, dtype=np.float64) - cy) / fy
    ys, xs = np.nonzero(has[::stride, ::stride])
    z = depth[::stride, ::stride][ys, xs].astype(np.float64)
    pts = np.stack([ray_x[xs * stride] * z, ray_y[ys * stride] * z, z], axis=1)
    if len(pts) < 3:
        return np.zeros((h, w), dtype=np.float32)
    keep = np.ones(len(pts), dtype=bool)
    normal, centre = np.array([0.0, 0.0, -1.0]), pts.mean(axis=0)
    for _ in range(iterations):
        if np.count_nonzero(keep) < 3:
            break
        centre = pts[keep].mean(axis=0)
        normal = np.linalg.svd(pts[keep] - centre, full_matrices=False)[2][2]
        if normal @ centre > 0:  # toward the camera, at the origin
            normal = -normal
        r = (pts - centre) @ normal
        keep = np.abs(r) < max(3.0 * float(np.median(np.abs(r[keep]))), min_band_m)
    along = (normal[0] * ray_x[None, :] + normal[1] * ray_y[:, None] + normal[2]).astype(np.float32)
    height = depth * along - np.float32(centre @ normal)
    return np.where(has, height, np.float32(0.0)).astype(np.float32)


def normalise(depth: NDArray[np.float32], valid_fraction: NDArray[np.float32], rgb: NDArray[np.float32] | None,
              channels: Sequence[str], norm: Mapping[str, Any],
              intrinsics: tuple[float, float, float, float] | None = None) -> NDArray[np.float32]:
    """The network input (C, h, w) from downsampled arrays: see the module docstring. ``intrinsics`` (those of the
    downsampled arrays, :func:`input_intrinsics`) are needed for the ``height`` channel only."""
    has = valid_fraction > 0.5
    ref = float(np.median(depth[has])) if np.any(has) else 0.0
    scale = float(norm["depth_scale_m"])
    d = np.where(has, (depth - ref) / scale, 0.0)
    out = [d.astype(np.float32), valid_fraction.astype(np.float32)]
    rest = tuple(channels[len(DEPTH_CHANNELS):])
    if rest[: len(HEIGHT_CHANNELS)] == HEIGHT_CHANNELS:
        if intrinsics is None:
            raise ConfigError("task_map", "the task-map model's height channel needs the camera intrinsics, none were given",
                              hint="pass the frame's intrinsics (policy.taskmap.input_intrinsics)")
        out.append(table_height(depth, has, intrinsics) / scale)
        rest = rest[len(HEIGHT_CHANNELS):]
    if rest == RGB_CHANNELS:
        if rgb is None:
            raise ConfigError("task_map", "the task-map model needs colour (its channels include r, g, b), the frame has none",
                              hint="use a depth-only task-map model, or a camera with colour")
        mean = np.asarray(norm["rgb_mean"], dtype=np.float32)
        std = np.asarray(norm["rgb_std"], dtype=np.float32)
        out += list(np.moveaxis((rgb - mean) / std, -1, 0).astype(np.float32))
    return np.stack(out).astype(np.float32)


def prepare_input(frame: DepthFrame, metadata: Mapping[str, Any]) -> NDArray[np.float32]:
    """One frame -> the (C, h, w) input the model described by ``metadata`` takes."""
    inp = metadata["input"]
    channels = list(inp["channels"])
    want_rgb = channels[-len(RGB_CHANNELS):] == list(RGB_CHANNELS)
    h, w = int(inp["height_px"]), int(inp["width_px"])
    depth, vf, rgb = downsample_frame(frame.depth_m, frame.valid, frame.rgb if want_rgb else None, h, w)
    return normalise(depth, vf, rgb, channels, metadata["normalisation"], input_intrinsics(frame.intrinsics, h, w))


def resize_matrix(n_src: int, n_dst: int) -> NDArray[np.float32]:
    """(n_dst, n_src) bilinear interpolation weights, pixel centres aligned (align_corners false)."""
    x = np.clip((np.arange(n_dst) + 0.5) * n_src / n_dst - 0.5, 0.0, n_src - 1)
    lo = np.floor(x).astype(np.intp)
    hi = np.minimum(lo + 1, n_src - 1)
    t = (x - lo).astype(np.float32)
    m = np.zeros((n_dst, n_src), dtype=np.float32)
    m[np.arange(n_dst), lo] += 1.0 - t
    m[np.arange(n_dst), hi] += t
    return m


# ------------------------------------------------------------------------------------------------------------------------------
# The model file


def check_metadata(meta: Any, path: Path) -> dict[str, Any]:
    """The metadata if it describes a task-map model for this code's tasks; else TaskMapModelMismatchError."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise TaskMapModelMismatchError(path, f"metadata format is {got!r}, expected {FORMAT!r}", hint=REBUILD_HINT)
    version = meta.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise TaskMapModelMismatchError(path, f"metadata format version {version!r} is not supported (this vtgrasp reads "
                                              f"1..{FORMAT_VERSION})", hint="upgrade vtgrasp, or " + REBUILD_HINT)
    for key in ("tasks", "input", "output", "normalisation"):
        if key not in meta:
            raise TaskMapModelMismatchError(path, f"metadata lacks {key!r}", hint=REBUILD_HINT)
    if list(meta["tasks"]) != list(TASKS):
        raise TaskMapModelMismatchError(path, f"the model predicts tasks {list(meta['tasks'])}, this vtgrasp has {list(TASKS)}",
                                        hint="use a task-map model trained for these tasks: " + REBUILD_HINT)
    channels = tuple(meta["input"].get("channels", ()))
    if channels not in CHANNEL_SETS:
        raise TaskMapModelMismatchError(path, f"unknown input channels {list(channels)}", hint=REBUILD_HINT)
    return meta


def read_taskmap_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata of a task-map model file (validated), without running it."""
    return _open(Path(path), threads=1)[1]


def _open(path: Path, *, threads: int) -> tuple[Any, dict[str, Any]]:
    import onnxruntime as ort

    from policy.predictor import _ort_errors

    if not path.is_file():
        raise TaskMapModelFileError(path, "no task-map model file there", hint=REBUILD_HINT + ", or set task_map.model_path")
    data = path.read_bytes()
    if not data:
        raise TaskMapModelFileError(path, "the file is empty", hint=REBUILD_HINT)
    try:
        digest = graph_sha256(data)
    except ValueError as exc:
        raise TaskMapModelFileError(path, f"not a complete ONNX file ({exc})", hint="the file is truncated or corrupt: "
                                    + REBUILD_HINT) from exc
    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        session = ort.InferenceSession(data, sess_options=options, providers=["CPUExecutionProvider"])
    except _ort_errors() as exc:
        raise TaskMapModelFileError(path, f"onnxruntime cannot load it ({exc})", hint="the file is corrupt: " + REBUILD_HINT) from exc
    props = dict(session.get_modelmeta().custom_metadata_map)
    if METADATA_KEY not in props:
        what = "a grasp-success model" if GRASP_METADATA_KEY in props else "an ONNX file without vtgrasp task-map metadata"
        raise TaskMapModelMismatchError(path, f"this is {what}, not a task-map model",
                                        hint="point task_map.model_path at a task-map model (models/vtgrasp-taskmap.onnx)")
    try:
        meta = check_metadata(json.loads(props[METADATA_KEY]), path)
    except json.JSONDecodeError as exc:
        raise TaskMapModelMismatchError(path, f"its metadata is not valid JSON ({exc})", hint=REBUILD_HINT) from exc
    if meta.get("graph_sha256") != digest:
        raise TaskMapModelFileError(path, "the graph does not match the checksum recorded at export (corrupt or edited)",
                                    hint=REBUILD_HINT)
    _check_graph(session, meta, path)
    return session, meta


def _check_graph(session: Any, meta: Mapping[str, Any], path: Path) -> None:
    inp = meta["input"]
    want = [len(inp["channels"]), int(inp["height_px"]), int(inp["width_px"])]
    ins = session.get_inputs()
    if len(ins) != 1 or ins[0].name != INPUT_NAME or list(ins[0].shape[1:]) != want:
        got = [(i.name, i.shape) for i in ins]
        raise TaskMapModelMismatchError(path, f"the graph takes {got}, its metadata says {INPUT_NAME!r} [batch, {want}]",
                                        hint=REBUILD_HINT)
    outs = {o.name: list(o.shape[1:]) for o in session.get_outputs()}
    h, w = int(meta["output"]["height_px"]), int(meta["output"]["width_px"])
    expect = {OUTPUT_TASKS: [len(TASKS), h, w], OUTPUT_OBJECT: [1, h, w]}
    if outs != expect:
        raise TaskMapModelMismatchError(path, f"the graph's outputs are {outs}, its metadata says {expect}", hint=REBUILD_HINT)


# ------------------------------------------------------------------------------------------------------------------------------
# The source


@dataclass(frozen=True)
class TaskMapPrediction:
    """One frame's prediction at the model's output resolution: P(compatible | object) per task and P(object)."""

    seq: int
    task_given_object: dict[str, NDArray[np.float32]]
    object_probability: NDArray[np.float32]

    def heat(self, task: str) -> NDArray[np.float32]:
        return (self.task_given_object[task] * self.object_probability).astype(np.float32)


class OnnxTaskMapSource:
    """A :class:`policy.selection.TaskMapSource` backed by an exported task-map model. One prediction per frame serves every
    task (cached by the frame's ``seq`` and timestamp). Not for concurrent calls (the cache); the daemon has one worker."""

    def __init__(self, model_path: str | Path, *, intra_op_threads: int = 1) -> None:
        check_int("task_map.intra_op_threads", intra_op_threads, low=1)
        self.path = Path(model_path)
        self.session, self.metadata = _open(self.path, threads=intra_op_threads)
        out = self.metadata["output"]
        self.output_shape = (int(out["height_px"]), int(out["width_px"]))
        self._last: tuple[tuple[int, float, int], TaskMapPrediction] | None = None

    def __str__(self) -> str:
        return f"OnnxTaskMapSource({self.path.name})"

    def describe(self) -> str:
        """The model's file name and graph checksum: what a grasp model trained on this source's maps records."""
        return f"model:{self.path.name}:{self.metadata['graph_sha256']}"

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(self.metadata["tasks"])

    @property
    def uses_rgb(self) -> bool:
        return tuple(self.metadata["input"]["channels"][-len(RGB_CHANNELS):]) == RGB_CHANNELS

    def predict(self, frame: DepthFrame) -> TaskMapPrediction:
        key = (int(frame.seq), float(frame.timestamp_s), id(frame.depth_m))
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        x = prepare_input(frame, self.metadata)[None]
        tasks, obj = self.session.run([OUTPUT_TASKS, OUTPUT_OBJECT], {INPUT_NAME: x})
        pred = TaskMapPrediction(seq=int(frame.seq), task_given_object={t: tasks[0, k] for k, t in enumerate(TASKS)},
                                 object_probability=obj[0, 0])
        self._last = (key, pred)
        return pred

    def resize(self, a: NDArray[np.float32], height: int, width: int) -> NDArray[np.float32]:
        """Bilinear resize of a model-resolution map to height x width (pixel centres aligned, edges replicated: the
        weights of :func:`resize_matrix`, computed by OpenCV at a twentieth of the matrix products' cost)."""
        return np.asarray(cv2.resize(np.ascontiguousarray(a, dtype=np.float32), (width, height),
                                     interpolation=cv2.INTER_LINEAR), dtype=np.float32)

    def task_map(self, frame: DepthFrame, task: str) -> NDArray[np.float32]:
        if task not in TASKS:
            raise ConfigError("task", f"must be one of {list(TASKS)}, got {task!r}")
        h, w = frame.depth_m.shape
        return self.resize(self.predict(frame).heat(task), h, w)

    def object_mask(self, frame: DepthFrame) -> NDArray[np.float32]:
        """P(object) per pixel of the frame (resized)."""
        h, w = frame.depth_m.shape
        return self.resize(self.predict(frame).object_probability, h, w)


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "METADATA_KEY",
    "OnnxTaskMapSource",
    "TaskMapModelError",
    "TaskMapModelFileError",
    "TaskMapModelMismatchError",
    "TaskMapPrediction",
    "downsample_frame",
    "input_intrinsics",
    "normalise",
    "prepare_input",
    "read_taskmap_metadata",
    "resize_matrix",
    "table_height",
]
