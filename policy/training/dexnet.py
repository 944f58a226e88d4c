"""The paper's first experiment on the Dex-Net 2.0 tensors: depth alone vs depth + simulated touch (its Fig. 6).

**The layout** (the dataset's README, ``dexnet_2.tar.gz``): a folder of compressed numpy files, one per attribute and file
number, each holding its array under ``arr_0``; the same index in files with the same number is the same datapoint.

- ``depth_ims_tf_table_NNNNN.npz``: ``(n, 32, 32, 1)`` float32 depth images in metres, transformed so that the grasp centre is
  the image centre and the grasp axis is the middle row of pixels;
- ``hand_poses_NNNNN.npz``: ``(n, 7)``; column 2 is the depth of the gripper centre from the camera in metres (the only column
  Dex-Net 2.0 uses); column 6 is the gripper width in pixels of the original (not the transformed) image;
- ``robust_ferrari_canny_NNNNN.npz``: ``(n,)`` robust epsilon quality; label = value > 0.002. The other metric files
  (``ferrari_canny``, ``force_closure``, ``robust_force_closure``, later datasets' ``robust_wrench_resistance``...) are chosen
  with ``DexNetConfig.metric`` and ``threshold``;
- optionally ``object_labels_NNNNN.npz`` ``(n,)`` (in later Dex-Net datasets): the object id of each datapoint, used for the
  split by object. Without it, datapoints are grouped by file number. The public 2.0 files are written object after object, so a
  file holds a few objects and an object spans at most two adjacent files: a file split is nearly, not strictly, by object, and
  ``DexNetData.group_source`` says which one was used.

**Simulated contacts** (the paper: "by gradient along the grasp axis", "constant-peak blobs"): the parallel jaws descend to the
grasp depth and close along the middle row from both sides; each jaw touches the first pixel, walking inward from its open
position, where the depth profile along the axis has risen in front of the jaw plane (depth < grasp depth), i.e. where the
profile's gradient carries the surface past the jaw. A jaw that reaches the centre without such a pixel has no contact.
Each contact becomes a blob: a one at the pixel, a maximum filter, a Gaussian, scaled so an isolated blob peaks at exactly
``constant_peak`` (z = 1 in the paper's Fig. 6).

Arrays load with ``allow_pickle=False``: a data file cannot run code.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from hal.config import check_choice, check_positive
from hal.errors import ConfigError, VtgraspError
from policy.metrics import write_error_plot
from policy.training.train import TrainConfig, TrainingData, train_model

log = logging.getLogger(__name__)

IMAGE_FIELD = "depth_ims_tf_table"
POSE_FIELD = "hand_poses"
OBJECT_FIELD = "object_labels"
DEFAULT_METRIC = "robust_ferrari_canny"
DEFAULT_THRESHOLD = 0.002  # Dex-Net 2.0: robust epsilon > 0.002 is a positive
POSE_DEPTH_COLUMN = 2
POSE_WIDTH_COLUMN = 6
DEPTH_MODES = ("relative", "absolute")


class DexNetError(VtgraspError):
    """The Dex-Net folder is missing files, or its arrays do not have the documented shapes."""


@dataclass(frozen=True, kw_only=True)
class DexNetConfig:
    metric: str = DEFAULT_METRIC  # file prefix of the quality metric that gives the labels
    threshold: float = DEFAULT_THRESHOLD  # label = metric > threshold
    max_files: int | None = None  # read at most this many file numbers (in order); the full set is 6.7 M datapoints
    max_datapoints: int | None = None  # stop after this many datapoints
    jaw_open_px: int | None = None  # jaw start, pixels from the centre along the axis; None = the image edges (32x32 crops)
    depth_tolerance_m: float = 0.0  # a pixel is in front of the jaw plane when depth < grasp depth + this
    blob_radius_px: int = 1  # half-width of the maximum filter (the paper's tolerance for object motion and calibration)
    blob_sigma_px: float = 1.0  # sigma of the Gaussian after it (0: none)
    constant_peak: float = 1.0  # value at the centre of an isolated blob
    depth_mode: str = "relative"  # relative: depth minus grasp depth (folds Dex-Net's pose input into the image); absolute

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z_]+", self.metric):
            raise ConfigError("metric", f"must be a metric file prefix such as {DEFAULT_METRIC!r}, got {self.metric!r}")
        for name in ("max_files", "max_datapoints", "jaw_open_px"):
            v = getattr(self, name)
            if v is not None:
                check_positive(name, v)
        check_positive("depth_tolerance_m", self.depth_tolerance_m, allow_zero=True)
        check_positive("blob_radius_px", self.blob_radius_px, allow_zero=True)
        check_positive("blob_sigma_px", self.blob_sigma_px, allow_zero=True)
        check_positive("constant_peak", self.constant_peak)
        check_choice("depth_mode", self.depth_mode, DEPTH_MODES)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(kw_only=True, eq=False)
class DexNetData:
    depth_m: NDArray[np.float32]  # (N, H, W)
    grasp_depth_m: NDArray[np.float32]  # (N,)
    gripper_width_px: NDArray[np.float32]  # (N,), NaN when the pose file has no column 6
    metric: NDArray[np.float32]  # (N,)
    labels: NDArray[np.int64]  # (N,) 0/1
    groups: NDArray[np.str_]  # (N,) object ids ("obj<id>") or file numbers ("file<NNNNN>")
    group_source: str  # "object_labels" or "file"
    file_numbers: tuple[int, ...]
    config: DexNetConfig = field(default_factory=DexNetConfig)

    def __len__(self) -> int:
        return int(self.depth_m.shape[0])

    def summary(self) -> dict[str, Any]:
        return {
            "kind": "dexnet",
            "n": len(self),
            "positives": int(self.labels.sum()),
            "image_px": list(self.depth_m.shape[1:]),
            "files": len(self.file_numbers),
            "groups": int(np.unique(self.groups).size),
            "group_source": self.group_source,
            "metric": self.config.metric,
            "threshold": self.config.threshold,
        }


def _numbers(directory: Path, prefix: str) -> dict[int, Path]:
    pattern = re.compile(rf"^{re.escape(prefix)}_(\d+)\.npz$")
    out: dict[int, Path] = {}
    for p in directory.iterdir():
        m = pattern.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return out


def _load(path: Path) -> NDArray[Any]:
    try:
        with np.load(path, allow_pickle=False) as f:
            if "arr_0" not in f.files:
                raise DexNetError(f"{path.name} has no 'arr_0' array (has {f.files})")
            return np.asarray(f["arr_0"])
    except (OSError, ValueError, EOFError) as exc:
        raise DexNetError(f"cannot read {path}: {exc}") from exc


def load_dexnet(directory: str | Path, config: DexNetConfig | None = None) -> DexNetData:
    """Read the Dex-Net tensors in ``directory`` (see the module docstring)."""
    cfg = config or DexNetConfig()
    d = Path(directory)
    if not d.is_dir():
        raise DexNetError(f"Dex-Net folder not found: {d}", hint="extract dexnet_2.tar.gz and pass its tensors folder")
    images = _numbers(d, IMAGE_FIELD)
    if not images:
        raise DexNetError(f"no {IMAGE_FIELD}_NNNNN.npz files in {d}")
    poses, metrics, objects = _numbers(d, POSE_FIELD), _numbers(d, cfg.metric), _numbers(d, OBJECT_FIELD)
    numbers = sorted(images)
    if cfg.max_files is not None:
        numbers = numbers[: cfg.max_files]
    missing = [f"{prefix}_{n:05d}.npz" for n in numbers for prefix, have in ((POSE_FIELD, poses), (cfg.metric, metrics))
               if n not in have]
    if missing:
        raise DexNetError(f"{d}: {len(missing)} files missing, e.g. {missing[:3]}",
                          hint=f"each {IMAGE_FIELD} file needs its {POSE_FIELD} and {cfg.metric} file of the same number")
    use_objects = all(n in objects for n in numbers)
    depth_parts: list[NDArray[np.float32]] = []
    pose_parts: list[NDArray[np.float32]] = []
    metric_parts: list[NDArray[np.float32]] = []
    group_parts: list[NDArray[np.str_]] = []
    used: list[int] = []
    total = 0
    shape: tuple[int, int] | None = None
    for n in numbers:
        img = _load(images[n])
        if img.ndim == 4 and img.shape[-1] == 1:
            img = img[..., 0]
        if img.ndim != 3:
            raise DexNetError(f"{images[n].name}: expected (n, H, W, 1) depth images, got {img.shape}")
        if shape is None:
            shape = (int(img.shape[1]), int(img.shape[2]))
        elif tuple(img.shape[1:]) != shape:
            raise DexNetError(f"{images[n].name}: images are {img.shape[1:]}, earlier files {shape}")
        pose = _load(poses[n])
        met = _load(metrics[n]).reshape(-1)
        k = img.shape[0]
        if pose.ndim != 2 or pose.shape[0] != k or pose.shape[1] <= POSE_DEPTH_COLUMN:
            raise DexNetError(f"{poses[n].name}: expected ({k}, 7) hand poses, got {pose.shape}")
        if met.shape != (k,):
            raise DexNetError(f"{metrics[n].name}: expected {k} values, got {met.shape}")
        if use_objects:
            obj = _load(objects[n]).reshape(-1)
            if obj.shape != (k,):
                raise DexNetError(f"{objects[n].name}: expected {k} values, got {obj.shape}")
            groups = np.char.add("obj", obj.astype(np.int64).astype(str))
        else:
            groups = np.full(k, f"file{n:05d}")
        if cfg.max_datapoints is not None and total + k > cfg.max_datapoints:
            k = cfg.max_datapoints - total
            img, pose, met, groups = img[:k], pose[:k], met[:k], groups[:k]
        depth_parts.append(img.astype(np.float32, copy=False))
        pose_parts.append(pose.astype(np.float32, copy=False))
        metric_parts.append(met.astype(np.float32, copy=False))
        group_parts.append(groups)
        used.append(n)
        total += k
        if cfg.max_datapoints is not None and total >= cfg.max_datapoints:
            break
    depth = np.concatenate(depth_parts)
    pose_all = np.concatenate(pose_parts)
    metric = np.concatenate(metric_parts)
    width = pose_all[:, POSE_WIDTH_COLUMN] if pose_all.shape[1] > POSE_WIDTH_COLUMN else np.full(len(depth), np.nan, np.float32)
    bad = ~np.isfinite(depth).all(axis=(1, 2)) | ~np.isfinite(pose_all[:, POSE_DEPTH_COLUMN]) | ~np.isfinite(metric)
    if bad.any():
        log.warning("%s: %d datapoints with non-finite values left out", d, int(bad.sum()))
    keep = ~bad
    data = DexNetData(
        depth_m=np.ascontiguousarray(depth[keep]),
        grasp_depth_m=pose_all[keep, POSE_DEPTH_COLUMN].astype(np.float32),
        gripper_width_px=width[keep].astype(np.float32),
        metric=metric[keep],
        labels=(metric[keep] > cfg.threshold).astype(np.int64),
        groups=np.concatenate(group_parts)[keep],
        group_source="object_labels" if use_objects else "file",
        file_numbers=tuple(used),
        config=cfg,
    )
    log.info("Dex-Net: %d datapoints from %d files, %d positive, groups by %s", len(data), len(used), int(data.labels.sum()),
             data.group_source)
    return data


def simulate_contacts(
    depth_m: NDArray[np.floating[Any]], grasp_depth_m: NDArray[np.floating[Any]], config: DexNetConfig | None = None
) -> NDArray[np.int64]:
    """Contact pixels of the two jaws on the grasp axis (the middle row): ``(N, 2)`` columns (left jaw, right jaw), -1 where a
    jaw reaches the centre without touching. See the module docstring for the rule."""
    cfg = config or DexNetConfig()
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 3:
        raise ValueError(f"depth must be (N, H, W), got {depth.shape}")
    n, h, w = depth.shape
    gd = np.asarray(grasp_depth_m, dtype=np.float64).reshape(-1)
    if gd.shape != (n,):
        raise ValueError(f"grasp depth needs {n} values, got {gd.shape}")
    row = depth[:, h // 2, :]
    front = row < (gd + cfg.depth_tolerance_m)[:, None]  # surface in front of the jaw plane
    centre = w // 2
    half = centre if cfg.jaw_open_px is None else min(centre, int(cfg.jaw_open_px))
    out = np.full((n, 2), -1, dtype=np.int64)
    left = front[:, centre - half : centre]  # walking right from the left jaw's open position to the centre
    hit = left.any(axis=1)
    out[hit, 0] = centre - half + np.argmax(left[hit], axis=1)
    right = front[:, centre : centre + half][:, ::-1]  # walking left from the right jaw's open position
    hit = right.any(axis=1)
    out[hit, 1] = centre + half - 1 - np.argmax(right[hit], axis=1)
    return out


def _blob_scale(cfg: DexNetConfig) -> float:
    size = 4 * (cfg.blob_radius_px + int(np.ceil(3 * cfg.blob_sigma_px))) + 1
    probe = np.zeros((1, size, size), dtype=np.float32)
    probe[0, size // 2, size // 2] = 1.0
    peak = float(_filter(probe, cfg).max())
    return cfg.constant_peak / peak


def _filter(maps: NDArray[np.float32], cfg: DexNetConfig) -> NDArray[np.float32]:
    out = maps
    if cfg.blob_radius_px > 0:
        k = 2 * cfg.blob_radius_px + 1
        out = ndimage.maximum_filter(out, size=(1, k, k), mode="constant")
    if cfg.blob_sigma_px > 0:
        out = ndimage.gaussian_filter(out, sigma=(0, cfg.blob_sigma_px, cfg.blob_sigma_px), mode="constant")
    return np.asarray(out, dtype=np.float32)


def tactile_blobs(contacts: NDArray[np.int64], shape: tuple[int, int], config: DexNetConfig | None = None) -> NDArray[np.float32]:
    """Constant-peak contact blobs ``(N, H, W)`` on the middle row at the columns of :func:`simulate_contacts`."""
    cfg = config or DexNetConfig()
    h, w = shape
    c = np.asarray(contacts)
    maps = np.zeros((c.shape[0], h, w), dtype=np.float32)
    for side in range(c.shape[1]):
        rows = np.flatnonzero(c[:, side] >= 0)
        maps[rows, h // 2, c[rows, side]] = 1.0
    out = _filter(maps, cfg) * _blob_scale(cfg)
    return np.minimum(out, cfg.constant_peak).astype(np.float32)  # two overlapping blobs still peak at the constant


def build_inputs(data: DexNetData, *, touch: bool) -> tuple[NDArray[np.float32], tuple[str, ...]]:
    """Network inputs ``(N, C, H, W)``: the depth channel, plus the tactile blob channel when ``touch``."""
    cfg = data.config
    depth = data.depth_m - data.grasp_depth_m[:, None, None] if cfg.depth_mode == "relative" else data.depth_m
    channels = [depth.astype(np.float32)]
    names: tuple[str, ...] = ("depth",)
    if touch:
        contacts = simulate_contacts(data.depth_m, data.grasp_depth_m, cfg)
        channels.append(tactile_blobs(contacts, data.depth_m.shape[1:], cfg))
        names = ("depth", "tactile_constant")
    return np.ascontiguousarray(np.stack(channels, axis=1)), names


def compare_depth_vs_touch(
    data: DexNetData,
    *,
    train_config: Any = None,
    out_dir: str | Path | None = None,
    progress: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train depth-only and depth+touch models with the same seed and the same split by group; return both test results,
    their error-vs-steps curves, and ``error_ratio`` (depth+touch error / depth error). With ``out_dir``, each run's
    checkpoint goes to ``out_dir/<name>/`` and the Fig. 6 plot to ``out_dir/fig6_dexnet.svg``. Needs the training extra."""

    cfg = train_config or TrainConfig()
    out = Path(out_dir) if out_dir is not None else None
    results: dict[str, Any] = {"data": data.summary(), "dexnet_config": data.config.to_dict(), "train_config": cfg.to_dict()}
    curves: dict[str, list[tuple[float, float]]] = {}
    for name, touch in (("depth", False), ("depth+touch", True)):
        X, channel_names = build_inputs(data, touch=touch)
        td = TrainingData(X=X, y=data.labels, groups=data.groups, channel_names=channel_names,
                          encoder_config={"kind": "dexnet", **data.config.to_dict(), "touch": touch}, source=data.summary())
        cb: Callable[[dict[str, Any]], None] | None = None
        if progress is not None:
            def cb(point: dict[str, Any], _name: str = name) -> None:
                progress(_name, point)
        res = train_model(td, config=cfg, out_dir=None if out is None else out / name.replace("+", "_"), progress=cb)
        test = res.test_metrics
        results[name] = {
            "test": test,
            "best_step": res.metadata["training"]["best_step"],
            "steps": res.metadata["training"]["steps"],
            "wall_s": res.metadata["training"]["wall_s"],
            "history": [{"step": h["step"], "val_error_rate": h["val_error_rate"]} for h in res.history],
        }
        curves[name] = [(float(h["step"]), float(h["val_error_rate"])) for h in res.history]
    e_depth = (results["depth"]["test"] or {}).get("error_rate")
    e_touch = (results["depth+touch"]["test"] or {}).get("error_rate")
    results["error_ratio"] = (e_touch / e_depth) if (e_depth and e_touch is not None) else None
    if out is not None:
        results["plot"] = str(write_error_plot(out / "fig6_dexnet.svg", curves,
                                               title="Dex-Net 2.0: depth vs depth + simulated touch (validation error)"))
    return results


def summary_table(results: Mapping[str, Any]) -> str:
    """A markdown table of :func:`compare_depth_vs_touch` results."""
    lines = ["| input | test error rate | balanced accuracy | ROC AUC | n test |", "|---|---|---|---|---|"]
    for name in ("depth", "depth+touch"):
        t = (results.get(name) or {}).get("test") or {}

        def f(key: str, t: Mapping[str, Any] = t) -> str:
            v = t.get(key)
            return "n/a" if v is None else f"{v:.4f}"

        lines.append(f"| {name} | {f('error_rate')} | {f('balanced_accuracy')} | {f('roc_auc')} | {t.get('n', 'n/a')} |")
    ratio = results.get("error_ratio")
    lines.append("")
    lines.append(f"error ratio (depth+touch / depth): {'n/a' if ratio is None else f'{ratio:.3f}'}")
    return "\n".join(lines) + "\n"
