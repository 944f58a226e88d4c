"""Train and export the task-map network (torch; the ``train`` extra). The robot side is :mod:`policy.taskmap`.

Network (:class:`TaskMapNet`): a small U-Net. The input (depth relative to the frame's median, valid fraction, optionally
colour; see :func:`policy.taskmap.prepare_input`) at ``input_hw`` (default 240x320, half a 640x480 frame) goes through a
stride-2 stem, two stride-2 stages and two dilated convolutions at 1/8 (the context that tells a bottle's neck from a
mug's rim), then back up with skip connections to ``input_hw / 2`` (120x160), where a 1x1 head gives one logit per task and
one for the object. About 0.1 GMAC per frame: well under 20 ms on one CPU thread.

Targets (:class:`policy.training.scenes.TaskMapData`): per output pixel the fraction of its frame pixels on an object, and
per task the fraction that is compatible. The task heads learn P(compatible | object): their loss is weighted by the
object fraction, so the table teaches the object head only. Training crops (``crop_hw``, centred near a random object pixel,
randomly mirrored) keep each step on the objects instead of the empty table; the full frame is used for validation.
Each crop is also resized (``zoom_range``) and its depth relief scaled (``relief_range``): the held-out families are shapes of
new proportions (a bowl is wider and lower than any mug), and a network that has seen the training shapes only at their own
sizes reads them as something else.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hal.tasks import TASKS
from policy.predictor import graph_sha256
from policy.taskmap import (
    CHANNEL_SETS,
    DEPTH_CHANNELS,
    FORMAT,
    FORMAT_VERSION,
    HEIGHT_CHANNELS,
    INPUT_NAME,
    METADATA_KEY,
    OUTPUT_OBJECT,
    OUTPUT_TASKS,
    RGB_CHANNELS,
    normalise,
)
from policy.training.export import versions
from policy.training.scenes import TaskMapData

log = logging.getLogger(__name__)

DEFAULT_NORMALISATION: dict[str, Any] = {
    "depth": "minus_frame_median",  # the median valid depth of the frame is subtracted (policy.taskmap.normalise)
    "depth_scale_m": 0.1,  # then divided by this: objects on a table span about +-1
    "rgb_mean": [128.0, 128.0, 128.0],
    "rgb_std": [64.0, 64.0, 64.0],
    "downsample": "area_mean_of_valid_pixels",
}


@dataclass(frozen=True, kw_only=True)
class TaskMapNetConfig:
    in_channels: int = 2  # depth, valid (+ height) (+ r, g, b)
    widths: tuple[int, int] = (24, 48)  # at 1/4 and 1/8 of the input
    dilations: tuple[int, ...] = (2, 4)  # the context convolutions at 1/8
    # the input is folded into channels 4x4 (space to depth: no convolution runs at the input's resolution, where one
    # thread spends its time moving memory, not multiplying) and the head unfolds 2x2: the output is half the input
    space_to_depth: int = 4
    depth_to_space: int = 2

    def __post_init__(self) -> None:
        if self.in_channels not in {len(c) for c in CHANNEL_SETS}:
            raise ValueError(f"in_channels must be 2 (depth), 3 (+ height), 5 (+ rgb) or 6 (+ both), got {self.in_channels}")

    @property
    def output_stride(self) -> int:
        return self.space_to_depth // self.depth_to_space


def _cbr(cin: int, cout: int, *, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class TaskMapNet(nn.Module):
    """Logits (B, T + 1, H / output_stride, W / output_stride): one per task, the object last."""

    def __init__(self, config: TaskMapNetConfig | None = None) -> None:
        super().__init__()
        self.config = c = config if config is not None else TaskMapNetConfig()
        w1, w2 = c.widths
        self.s1 = _cbr(c.in_channels * c.space_to_depth**2, w1)
        self.s2 = nn.Sequential(_cbr(w1, w2, stride=2), *(_cbr(w2, w2, dilation=d) for d in c.dilations))
        self.lat = nn.Conv2d(w2, w1, 1)
        self.up = _cbr(w1, w1)
        self.head = nn.Conv2d(w1, (len(TASKS) + 1) * c.depth_to_space**2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f1 = self.s1(F.pixel_unshuffle(x, self.config.space_to_depth))
        f2 = self.s2(f1)
        u = self.up(F.interpolate(self.lat(f2), size=f1.shape[-2:], mode="bilinear", align_corners=False) + f1)
        out: torch.Tensor = F.pixel_shuffle(self.head(u), self.config.depth_to_space)
        return out


class _Exported(nn.Module):
    """The graph that ships: sigmoid probabilities, split into the task maps and the object mask."""

    def __init__(self, net: TaskMapNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p = torch.sigmoid(self.net(x))
        return p[:, : len(TASKS)], p[:, len(TASKS) :]


# ------------------------------------------------------------------------------------------------------------------------------
# Training


@dataclass(frozen=True, kw_only=True)
class TaskMapTrainConfig:
    epochs: int = 12
    # wall-clock budget: the learning rate follows a cosine from lr to 0 over whichever ends first, the epochs or this
    # budget (so a run cut short by a busy machine still anneals), and training stops there
    max_minutes: float = 12.0
    batch_size: int = 16
    lr: float = 3e-3
    weight_decay: float = 1e-4
    # training crop at the input resolution (multiples of 8): an object and its surroundings, a fifth of the frame's cost
    crop_hw: tuple[int, int] = (64, 96)
    # shape augmentation, for shapes of families training never saw (a bowl is a mug twice as wide and half as tall): each
    # crop is cut from a region ``zoom`` times its size and resized to it (objects look 1 / zoom times as wide), and the
    # depth channel's relief about the frame's median is scaled by ``relief`` (objects look that many times as tall);
    # both drawn uniformly in their range, log-uniformly for zoom. (1, 1) and (1, 1): off. The defaults were chosen on
    # the closed loop over validation scenes among four settings (docs/benchmarks.md, "Shape augmentation")
    zoom_range: tuple[float, float] = (0.67, 1.25)
    relief_range: tuple[float, float] = (0.8, 1.25)
    val_frames: int = 40  # full validation frames scored after each epoch (they pick the epoch)
    seed: int = 0
    threads: int = 2
    rgb: bool = False
    # the height above the table as a third input channel (policy.taskmap.table_height): a rim, neck or lid is where an
    # object's top is, whatever the shape and wherever the tilted camera sees it. Chosen on validation scenes (per pixel
    # mean AUC 0.872 -> 0.938, held-out families' object IoU 0.75 -> 0.94; closed loop the same within noise over 400
    # scenes: docs/benchmarks.md, "The height channel")
    height: bool = True
    net: TaskMapNetConfig = field(default_factory=TaskMapNetConfig)
    normalisation: Mapping[str, Any] = field(default_factory=lambda: dict(DEFAULT_NORMALISATION))

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.max_minutes <= 0 or self.lr <= 0:
            raise ValueError("epochs, batch_size, max_minutes and lr must be positive")
        if any(v % 8 for v in self.crop_hw):
            raise ValueError(f"crop_hw must be multiples of 8, got {self.crop_hw}")
        for name in ("zoom_range", "relief_range"):
            lo, hi = getattr(self, name)
            if not 0.2 <= lo <= hi <= 5.0:
                raise ValueError(f"{name} must be (low, high) with 0.2 <= low <= high <= 5, got {(lo, hi)}")


def channels(rgb: bool, height: bool = False) -> list[str]:
    return list(DEPTH_CHANNELS + (HEIGHT_CHANNELS if height else ()) + (RGB_CHANNELS if rgb else ()))


def inputs(data: TaskMapData, norm: Mapping[str, Any], rgb: bool, height: bool = False) -> np.ndarray[Any, Any]:
    """(N, C, h, w) float32 network inputs, through the robot side's own normalise()."""
    if rgb and data.rgb is None:
        raise ValueError("the data were rendered without colour; render them with rgb=True")
    if height and data.camera is None:
        raise ValueError("the data were rendered before their camera intrinsics were kept, which the height channel needs; "
                         "render them again (delete the run's data/ folder)")
    names = channels(rgb, height)
    out = np.empty((len(data), len(names), *data.depth.shape[1:]), dtype=np.float32)
    for i in range(len(data)):
        col = data.rgb[i].astype(np.float32) if rgb and data.rgb is not None else None
        intr = None if data.camera is None else tuple(float(v) for v in data.camera[i])
        out[i] = normalise(data.depth[i].astype(np.float32), data.valid[i].astype(np.float32) / 255.0, col, names, norm,
                           intr)  # type: ignore[arg-type]
    return out


def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Object BCE everywhere + task BCE on P(compatible | object), weighted by the object fraction."""
    obj = target[:, -1:]
    task = target[:, :-1] / obj.clamp_min(1e-3)
    l_obj = F.binary_cross_entropy_with_logits(logits[:, -1:], obj)
    w = obj.expand_as(task)
    l_task = (F.binary_cross_entropy_with_logits(logits[:, :-1], task.clamp(0, 1), reduction="none") * w).sum() / w.sum().clamp_min(1.0)
    return l_obj + l_task


def _crops(x: np.ndarray[Any, Any], y: np.ndarray[Any, Any], idx: np.ndarray[Any, Any], crop_hw: tuple[int, int],
           rng: np.random.Generator, *, zoom_range: tuple[float, float] = (1.0, 1.0),
           relief_range: tuple[float, float] = (1.0, 1.0), relief_channels: tuple[int, ...] = (0,)) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch of training crops near random object pixels, mirrored at random, with the shape augmentation of
    :class:`TaskMapTrainConfig` (``zoom_range``, ``relief_range``; ``relief_channels``: the input channels the relief
    scales, the relative depth and the height when the input has it)."""
    ch, cw = crop_hw
    oh, ow = ch // 2, cw // 2
    xs = np.empty((len(idx), x.shape[1], ch, cw), dtype=np.float32)
    ys = np.empty((len(idx), y.shape[1], oh, ow), dtype=np.float32)
    H, W = y.shape[-2:]
    augment = zoom_range != (1.0, 1.0) or relief_range != (1.0, 1.0)
    for k, i in enumerate(idx):
        zoom = float(np.exp(rng.uniform(np.log(zoom_range[0]), np.log(zoom_range[1])))) if augment else 1.0
        # the region at the output's resolution (half the input's), at most the frame
        rh, rw = min(H, max(2, int(round(oh * zoom)))), min(W, max(2, int(round(ow * zoom))))
        on = np.argwhere(y[i, -1] > 0)
        cy, cx = on[rng.integers(len(on))] if len(on) and rng.uniform() < 0.9 else (rng.integers(H), rng.integers(W))
        cy = int(np.clip(cy + rng.integers(-rh // 3, rh // 3 + 1) - rh // 2, 0, H - rh))
        cx = int(np.clip(cx + rng.integers(-rw // 3, rw // 3 + 1) - rw // 2, 0, W - rw))
        xi = x[i, :, 2 * cy : 2 * (cy + rh), 2 * cx : 2 * (cx + rw)]
        yi = y[i, :, cy : cy + rh, cx : cx + rw].astype(np.float32) / 255.0
        if (rh, rw) != (oh, ow):  # area means when shrinking (as the frames are downsampled), bilinear when enlarging
            interp = cv2.INTER_AREA if rh > oh else cv2.INTER_LINEAR
            xi = np.stack([cv2.resize(c, (cw, ch), interpolation=interp) for c in xi])
            yi = np.stack([cv2.resize(c, (ow, oh), interpolation=interp) for c in yi])
        if augment:
            xi = np.array(xi)  # a copy: the crop may be a view of the data
            xi[list(relief_channels)] *= rng.uniform(*relief_range)
        if rng.uniform() < 0.5:
            xi, yi = xi[..., ::-1], yi[..., ::-1]
        xs[k], ys[k] = xi, yi
    return torch.from_numpy(xs), torch.from_numpy(ys)


@torch.no_grad()
def validation_loss(net: TaskMapNet, x: np.ndarray[Any, Any], y: np.ndarray[Any, Any], batch: int = 8) -> float:
    net.eval()
    total, n = 0.0, 0
    for s in range(0, len(x), batch):
        xb = torch.from_numpy(x[s : s + batch])
        yb = torch.from_numpy(y[s : s + batch].astype(np.float32) / 255.0)
        total += float(loss_fn(net(xb), yb)) * len(xb)
        n += len(xb)
    return total / max(n, 1)


@dataclass
class TrainResult:
    net: TaskMapNet
    config: TaskMapTrainConfig
    history: list[dict[str, float]]
    best_epoch: int
    data_sha256: str
    scenes: int
    wall_s: float


def train(data: TaskMapData, val: TaskMapData, config: TaskMapTrainConfig | None = None, *,
          progress: Callable[[dict[str, float]], None] | None = None) -> TrainResult:
    """Train on ``data``; keep the weights of the epoch with the lowest loss on ``val`` (full frames)."""
    cfg = config if config is not None else TaskMapTrainConfig()
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    names = channels(cfg.rgb, cfg.height)
    net_cfg = TaskMapNetConfig(**{**asdict(cfg.net), "in_channels": len(names)})
    net = TaskMapNet(net_cfg)
    x, y = inputs(data, cfg.normalisation, cfg.rgb, cfg.height), data.target
    xv, yv = inputs(val, cfg.normalisation, cfg.rgb, cfg.height)[: cfg.val_frames], val.target[: cfg.val_frames]
    relief_channels = tuple(names.index(c) for c in ("depth", *HEIGHT_CHANNELS) if c in names)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(x) // cfg.batch_size)
    total_steps = cfg.epochs * steps_per_epoch
    budget_s = 60.0 * cfg.max_minutes
    step = 0
    done = False
    best, best_state, best_epoch = float("inf"), None, 0
    history: list[dict[str, float]] = []
    t0 = time.perf_counter()
    for epoch in range(1, cfg.epochs + 1):
        net.train()
        order = rng.permutation(len(x))
        run = 0.0
        n_steps = 0
        for s in range(steps_per_epoch):
            frac = max(step / total_steps, (time.perf_counter() - t0) / budget_s)
            if frac >= 1.0:
                done = True
                break
            warm = min(1.0, (step + 1) / 20.0)  # a short warm-up: BatchNorm statistics settle before the full rate
            for g in opt.param_groups:
                g["lr"] = cfg.lr * warm * 0.5 * (1.0 + np.cos(np.pi * frac))
            xb, yb = _crops(x, y, order[s * cfg.batch_size : (s + 1) * cfg.batch_size], cfg.crop_hw, rng,
                             zoom_range=cfg.zoom_range, relief_range=cfg.relief_range, relief_channels=relief_channels)
            loss = loss_fn(net(xb), yb)
            opt.zero_grad()
            loss.backward()
            opt.step()
            run += loss.item()
            step += 1
            n_steps += 1
        if n_steps == 0:
            break
        vl = validation_loss(net, xv, yv)
        row = {"epoch": epoch, "steps": step, "train_loss": run / n_steps, "val_loss": vl, "wall_s": time.perf_counter() - t0}
        history.append(row)
        if progress is not None:
            progress(row)
        if vl < best:
            best, best_epoch = vl, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        if done or time.perf_counter() - t0 > budget_s:
            log.warning("training stopped in epoch %d (step %d of %d): the %.1f min budget is spent", epoch, step, total_steps,
                        cfg.max_minutes)
            break
    assert best_state is not None
    net.load_state_dict(best_state)
    net.eval()
    return TrainResult(net=net, config=cfg, history=history, best_epoch=best_epoch, data_sha256=data.digest(), scenes=len(data),
                       wall_s=time.perf_counter() - t0)


def save_checkpoint(result: TrainResult, run_dir: str | Path, *, extra: Mapping[str, Any] | None = None) -> Path:
    """RUN/weights.pt + RUN/checkpoint.json (configs, history, data digest)."""
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    torch.save(result.net.state_dict(), run / "weights.pt")
    doc = {"train_config": _plain(asdict(result.config)), "net_config": _plain(asdict(result.net.config)), "history": result.history,
           "best_epoch": result.best_epoch, "data_sha256": result.data_sha256, "scenes": result.scenes,
           "wall_s": round(result.wall_s, 1), **dict(extra or {})}
    (run / "checkpoint.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    return run


def _plain(d: Any) -> Any:
    return json.loads(json.dumps(d, default=lambda o: list(o) if isinstance(o, tuple) else str(o)))


def load_checkpoint(run_dir: str | Path) -> tuple[TaskMapNet, dict[str, Any]]:
    run = Path(run_dir)
    doc = json.loads((run / "checkpoint.json").read_text(encoding="utf-8"))
    nc = doc["net_config"]
    net = TaskMapNet(TaskMapNetConfig(**{**nc, "widths": tuple(nc["widths"]), "dilations": tuple(nc["dilations"])}))
    net.load_state_dict(torch.load(run / "weights.pt", weights_only=True))
    net.eval()
    return net, doc


# ------------------------------------------------------------------------------------------------------------------------------
# Export


def export_onnx(net: TaskMapNet, checkpoint: Mapping[str, Any], out_path: str | Path, *, input_hw: tuple[int, int],
                metrics: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Write the ONNX graph with its metadata (policy.taskmap's format), atomically; check onnxruntime against torch."""
    import io

    import onnx
    import onnxruntime as ort


    net.eval()
    h, w = input_hw
    c = net.config.in_channels
    model = _Exported(net).eval()
    dummy = torch.zeros(1, c, h, w)
    buf = io.BytesIO()
    torch.onnx.export(model, (dummy,), buf, input_names=[INPUT_NAME], output_names=[OUTPUT_TASKS, OUTPUT_OBJECT],  # type: ignore[arg-type]
                      dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_TASKS: {0: "batch"}, OUTPUT_OBJECT: {0: "batch"}},
                      opset_version=17, dynamo=False)
    proto = onnx.load_from_string(buf.getvalue())
    tc = checkpoint["train_config"]
    names = channels(bool(tc.get("rgb")), bool(tc.get("height")))  # a checkpoint from before the height channel has none
    if len(names) != c:
        raise ValueError(f"the checkpoint's network takes {c} channels, its training config names {names}")
    meta: dict[str, Any] = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "tasks": list(TASKS),
        "input": {"name": INPUT_NAME, "channels": names, "height_px": h, "width_px": w, "layout": "NCHW"},
        "output": {"height_px": h // net.config.output_stride, "width_px": w // net.config.output_stride,
                   "task_maps": f"P(compatible | object) per task, in the order of 'tasks' ({OUTPUT_TASKS})",
                   "object_mask": f"P(object) per pixel ({OUTPUT_OBJECT})"},
        "normalisation": tc["normalisation"],
        "network": {"class": "TaskMapNet", **checkpoint["net_config"]},
        "training": {"data_sha256": checkpoint["data_sha256"], "scenes": checkpoint["scenes"],
                     "scene_spec": checkpoint.get("scene_spec"), "seeds": checkpoint.get("seeds"), "seed": tc["seed"],
                     "epochs_run": len(checkpoint["history"]), "best_epoch": checkpoint["best_epoch"],
                     "wall_s": checkpoint.get("wall_s"), "val_loss": min(r["val_loss"] for r in checkpoint["history"]),
                     # a checkpoint from before the shape augmentation trained without it
                     "augmentation": {"zoom_range": list(tc.get("zoom_range", (1.0, 1.0))),
                                      "relief_range": list(tc.get("relief_range", (1.0, 1.0)))}},
        "metrics": dict(metrics or {}), "versions": versions(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    meta["graph_sha256"] = graph_sha256(proto.SerializeToString())
    del proto.metadata_props[:]
    prop = proto.metadata_props.add()
    prop.key, prop.value = METADATA_KEY, json.dumps(meta, sort_keys=True)
    proto.doc_string = f"vtgrasp task-map model; metadata JSON under metadata_props['{METADATA_KEY}']"
    data = proto.SerializeToString()
    if graph_sha256(data) != meta["graph_sha256"]:
        raise RuntimeError("the graph serialised differently once metadata was added; cannot record its checksum")
    # parity: onnxruntime gives what torch gives
    x = torch.randn(2, c, h, w)
    with torch.no_grad():
        ref = model(x)
    sess = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    got = sess.run([OUTPUT_TASKS, OUTPUT_OBJECT], {INPUT_NAME: x.numpy()})
    err = max(float(np.abs(g - r.numpy()).max()) for g, r in zip(got, ref, strict=True))
    if err > 1e-4:
        raise RuntimeError(f"onnxruntime and torch disagree by {err:g}")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(out)
    return meta


def multiply_accumulates(net: TaskMapNet, input_hw: tuple[int, int]) -> int:
    """Conv multiply-accumulates of one frame (for the model card)."""
    total = 0

    def hook(m: nn.Module, _inp: Any, out: torch.Tensor) -> None:
        nonlocal total
        assert isinstance(m, nn.Conv2d)
        k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
        total += int(out.numel() // out.shape[0]) * k

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        net(torch.zeros(1, net.config.in_channels, *input_hw))
    for hdl in hs:
        hdl.remove()
    return total


__all__ = [
    "DEFAULT_NORMALISATION",
    "TaskMapNet",
    "TaskMapNetConfig",
    "TaskMapTrainConfig",
    "TrainResult",
    "export_onnx",
    "load_checkpoint",
    "multiply_accumulates",
    "save_checkpoint",
    "train",
]
