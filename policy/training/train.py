"""Training of the grasp-success CNN on plain arrays (training extra: torch).

The core is independent of where the arrays come from: :class:`TrainingData` holds ``X`` float32 ``(N, C, H, W)`` (the encoder's
output), grasp labels ``y``, the object (or object family) id of every sample in ``groups``, and optionally task names and
task-success labels. :mod:`policy.inputs` builds it from a dataset directory; :mod:`policy.training.dexnet` from Dex-Net 2.0 tensors;
tests from synthetic arrays.

What :func:`train_model` guarantees:

- **Split by group** (:func:`split_by_group`): every object (family) id lands in exactly one of train / validation / test, so a
  test score is always on objects the network never saw.
- **Fixed seed**: the split, the weight initialisation, the batch order and dropout all derive from ``TrainConfig.seed``; two
  runs with the same seed and thread count give the same weights.
- **Validation every epoch** (and ``evals_per_epoch`` times per epoch for a finer error-vs-steps curve), **early stopping** on the
  validation loss after ``patience_epochs`` epochs without an improvement of ``min_delta``, and the best weights restored at the end.
- **Checkpoints** as a ``state_dict`` (``weights.pt``) beside a JSON document (``checkpoint.json``: configs, normalisation,
  encoder config, training summary and history, lineage, SHA-256 of the weights). The best checkpoint is rewritten atomically
  whenever validation improves, so a killed run leaves its best model. :func:`load_checkpoint` uses
  ``torch.load(..., weights_only=True)``: a checkpoint that would need arbitrary unpickling is refused.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import pickle
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from hal.config import check_int, check_positive, check_range, config_from_dict
from hal.digest import file_sha256
from hal.errors import ConfigError, VtgraspError
from policy.inputs import Split, TrainingData, split_by_group
from policy.metrics import classification_metrics, evaluate_predictions, json_safe
from policy.training.model import GraspCNN, ModelConfig
from policy.training.provenance import utc_now, versions

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "vtgrasp-checkpoint"
CHECKPOINT_VERSION = 1
WEIGHTS_FILE = "weights.pt"
CHECKPOINT_FILE = "checkpoint.json"
HISTORY_FILE = "history.json"


class CheckpointError(VtgraspError):
    """A checkpoint is missing, incomplete, tampered with, or needs more than plain tensors to load."""


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Hyper-parameters of one training run; stored in the checkpoint."""

    seed: int = 0  # split, initialisation, batch order, dropout
    max_epochs: int = 40  # upper bound; early stopping usually ends sooner
    batch_size: int = 64
    learning_rate: float = 1e-3  # Adam
    weight_decay: float = 1e-4  # AdamW decoupled weight decay
    patience_epochs: int = 6  # stop after this many epochs without a validation-loss improvement
    min_delta: float = 1e-4  # improvement smaller than this does not reset the patience
    val_fraction: float = 0.15  # share of the samples (whole groups) used for validation
    test_fraction: float = 0.15  # share of the samples (whole groups) held out for the final test; 0 = no test split
    task_loss_weight: float = 1.0  # weight of the task-success loss (on samples with a task label) next to the grasp loss
    evals_per_epoch: int = 1  # validation points per epoch, for the error-vs-steps curve
    # torch intra-op threads while training. 1 by default: on a shared 2-core machine, 2 OpenMP threads that spin-wait for
    # each other ran the same training 6x slower than 1 thread whenever other processes were busy (and gave the same weights)
    threads: int = 1
    threshold: float = 0.5  # decision threshold for error rates
    model: Mapping[str, Any] = field(default_factory=dict)  # ModelConfig overrides (widths, hidden, dropout, max_final_px)
    # train the task-success head; None = automatic: when the data has task labels and a task channel (without the channel
    # the network cannot know which task it is asked about, so a task head would only learn the task-label base rate)
    task_head: bool | None = None
    # batch-norm layers keep their running statistics (eval mode) while everything else trains. For fine-tuning
    # (policy.training.finetune): the statistics of a few hundred logged grasps are noisy next to those of the large sim set the base
    # model learnt, and a network rebuilt from an ONNX file has its batch norm folded into the convolutions
    freeze_batchnorm: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.freeze_batchnorm, bool):
            raise ConfigError("freeze_batchnorm", f"must be true or false, got {self.freeze_batchnorm!r}")
        for name in ("max_epochs", "batch_size", "patience_epochs", "evals_per_epoch", "threads"):
            value = getattr(self, name)
            check_int(name, value)
            check_positive(name, value)
        check_positive("learning_rate", self.learning_rate)
        check_positive("weight_decay", self.weight_decay, allow_zero=True)
        check_positive("min_delta", self.min_delta, allow_zero=True)
        check_positive("task_loss_weight", self.task_loss_weight, allow_zero=True)
        check_range("val_fraction", self.val_fraction, 0.01, 0.5)
        check_range("test_fraction", self.test_fraction, 0.0, 0.5)
        check_range("threshold", self.threshold, 0.0, 1.0)
        allowed = {"widths", "hidden", "dropout", "max_final_px"}
        unknown = set(self.model) - allowed
        if unknown:
            raise ConfigError(f"model.{sorted(unknown)[0]}", f"unknown model override (allowed: {sorted(allowed)})")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model"] = json.loads(json.dumps(dict(self.model)))
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        return config_from_dict(cls, d, path="train")


def channel_statistics(X: NDArray[np.float32], *, chunk: int = 4096) -> tuple[list[float], list[float]]:
    """Per-channel mean and standard deviation of ``X`` (N, C, H, W), in float64, chunked to bound memory."""
    c = X.shape[1]
    s = np.zeros(c)
    s2 = np.zeros(c)
    count = 0
    for start in range(0, X.shape[0], chunk):
        part = X[start : start + chunk].astype(np.float64)
        s += part.sum(axis=(0, 2, 3))
        s2 += (part**2).sum(axis=(0, 2, 3))
        count += part.shape[0] * part.shape[2] * part.shape[3]
    mean = s / max(count, 1)
    var = np.maximum(s2 / max(count, 1) - mean**2, 0.0)
    return mean.tolist(), np.sqrt(var).tolist()


def predict_proba(model: GraspCNN, X: NDArray[np.float32], *, batch_size: int = 256) -> tuple[NDArray[np.float64],
                                                                                              NDArray[np.float64] | None]:
    """Grasp (and task) success probabilities of ``model`` in eval mode."""
    model.eval()
    grasp: list[NDArray[np.float64]] = []
    task: list[NDArray[np.float64]] = []
    with torch.inference_mode():
        for start in range(0, X.shape[0], batch_size):
            g, t = model(torch.from_numpy(np.ascontiguousarray(X[start : start + batch_size])))
            grasp.append(torch.sigmoid(g).double().numpy())
            if t is not None:
                task.append(torch.sigmoid(t).double().numpy())
    g_all = np.concatenate(grasp) if grasp else np.zeros(0)
    t_all = (np.concatenate(task) if task else np.zeros(0)) if model.task_head is not None else None
    return g_all, t_all


def evaluate_model(model: GraspCNN, data: TrainingData, *, threshold: float = 0.5) -> dict[str, Any]:
    """:func:`policy.metrics.evaluate_predictions` of ``model`` on ``data``."""
    p, tp = predict_proba(model, data.X)
    return evaluate_predictions(data.y, p, tasks=data.tasks, task_y=data.task_y if tp is not None else None, task_p=tp,
                                threshold=threshold)


@dataclass
class TrainResult:
    model: GraspCNN
    metadata: dict[str, Any]  # the checkpoint document (also written to checkpoint.json when out_dir is given)
    history: list[dict[str, Any]]
    split: Split
    checkpoint_dir: Path | None

    @property
    def test_metrics(self) -> dict[str, Any] | None:
        m = self.metadata["training"].get("test_metrics")
        return dict(m) if m is not None else None


def _loss(
    model: GraspCNN, x: torch.Tensor, y: torch.Tensor, ty: torch.Tensor | None, task_weight: float,
    w: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    g, t = model(x)
    grasp_loss = nn.functional.binary_cross_entropy_with_logits(g, y, weight=w)
    loss = grasp_loss
    if t is not None and ty is not None:
        mask = torch.isfinite(ty)
        if bool(mask.any()):
            loss = loss + task_weight * nn.functional.binary_cross_entropy_with_logits(
                t[mask], ty[mask], weight=None if w is None else w[mask])
    return loss, grasp_loss


def _train_mode(model: GraspCNN, cfg: TrainConfig) -> None:
    model.train()
    if cfg.freeze_batchnorm:
        for m in model.modules():
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.eval()


def _val_point(model: GraspCNN, val: TrainingData, cfg: TrainConfig, *, step: int, epoch: float,
               train_loss: float) -> dict[str, Any]:
    p, tp = predict_proba(model, val.X)
    eps = 1e-7
    pc = np.clip(p, eps, 1 - eps)
    val_loss = float(-np.mean(val.y * np.log(pc) + (1 - val.y) * np.log(1 - pc)))
    m = classification_metrics(val.y, p, threshold=cfg.threshold)
    point: dict[str, Any] = {
        "step": step,
        "epoch": round(epoch, 4),
        "train_loss": train_loss,
        "val_loss": val_loss,
        "val_error_rate": m["error_rate"],
        "val_balanced_accuracy": m["balanced_accuracy"],
        "val_roc_auc": m["roc_auc"],
    }
    if tp is not None and val.task_y is not None:
        lab = np.isfinite(val.task_y)
        if np.any(lab):
            point["val_task_error_rate"] = classification_metrics(val.task_y[lab].astype(np.int64), tp[lab],
                                                                  threshold=cfg.threshold)["error_rate"]
    return point


def train_model(
    data: TrainingData,
    *,
    config: TrainConfig | None = None,
    out_dir: str | Path | None = None,
    test_groups: Sequence[Any] | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    init_model: GraspCNN | None = None,
    split: Split | None = None,
    sample_weight: NDArray[np.floating[Any]] | None = None,
) -> TrainResult:
    """Train a :class:`GraspCNN` on ``data`` (see the module docstring). ``progress`` is called with every validation point.

    Fine-tuning (:mod:`policy.training.finetune`) uses three further arguments: ``init_model`` starts from a copy of that network
    (its architecture, weights and normalisation; the caller's model is left as it is, and its parameters with
    ``requires_grad`` False stay frozen); ``split`` uses these train / validation / test indices instead of a split by group;
    ``sample_weight`` (one value >= 0 per sample of ``data``) weights each training sample's loss.
    """
    cfg = config or TrainConfig()
    t_start = time.monotonic()
    if split is not None and test_groups is not None:
        raise ConfigError("test_groups", "give test_groups or an explicit split, not both")
    if split is None:
        split = split_by_group(data.groups, val_fraction=cfg.val_fraction, test_fraction=cfg.test_fraction, seed=cfg.seed,
                               test_groups=test_groups)
    elif not split.train.size or not split.val.size:
        raise ConfigError("split", f"needs training and validation samples, got {split.train.size} and {split.val.size}")
    train, val = data.subset(split.train), data.subset(split.val)
    test = data.subset(split.test) if split.test.size else None
    n, c, h, w = data.X.shape
    weights: NDArray[np.float32] | None = None
    if sample_weight is not None:
        weights = np.asarray(sample_weight, dtype=np.float32).reshape(-1)
        if weights.shape != (n,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ConfigError("sample_weight", f"needs {n} finite values >= 0, got shape {weights.shape}")
    if init_model is not None:
        model_cfg = init_model.config
        if model_cfg.input_shape != (c, h, w):
            raise ConfigError("init_model", f"the network takes {model_cfg.input_shape}, the data is {(c, h, w)}",
                              hint="encode the data with the encoder config stored with the model")
        task_head = model_cfg.task_head
    else:
        has_task_channel = "task" in data.channel_names or bool((data.encoder_config or {}).get("task_channel", False))
        task_head = (data.has_task_labels and has_task_channel) if cfg.task_head is None else bool(cfg.task_head)
        if task_head and not data.has_task_labels:
            raise ConfigError("task_head", "a task head needs task-success labels (task_y), and the data has none")
        overrides: dict[str, Any] = {k: (tuple(v) if k == "widths" else v) for k, v in cfg.model.items()}
        model_cfg = ModelConfig(
            in_channels=c, height_px=h, width_px=w, task_head=task_head, channel_names=tuple(data.channel_names), **overrides
        )
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        torch.manual_seed(cfg.seed)
        if init_model is None:
            model = GraspCNN(model_cfg)
            mean, std = channel_statistics(train.X)
            model.set_normalisation(mean, std)
        else:
            model = copy.deepcopy(init_model)
        trainable = [p for p in model.parameters() if p.requires_grad]
        if not trainable:
            raise ConfigError("init_model", "every parameter is frozen: nothing to train")
        opt = torch.optim.AdamW(trainable, lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        gen = torch.Generator().manual_seed(cfg.seed)
        X_t = torch.from_numpy(np.ascontiguousarray(train.X))
        y_t = torch.from_numpy(train.y.astype(np.float32))
        ty_t = torch.from_numpy(train.task_y.astype(np.float32)) if (task_head and train.task_y is not None) else None
        w_t = torch.from_numpy(weights[split.train]) if weights is not None else None
        steps_per_epoch = max(1, math.ceil(len(train) / cfg.batch_size))
        eval_every = max(1, math.ceil(steps_per_epoch / cfg.evals_per_epoch))
        history: list[dict[str, Any]] = []
        best_loss = math.inf
        best_state: dict[str, torch.Tensor] | None = None
        best_point: dict[str, Any] | None = None
        epochs_without = 0
        step = 0
        stopped_early = False
        epoch = 0
        run_dir = Path(out_dir) if out_dir is not None else None
        base_meta = _base_metadata(model_cfg, cfg, data, split)
        for epoch in range(1, cfg.max_epochs + 1):
            _train_mode(model, cfg)
            order = torch.randperm(len(train), generator=gen)
            running, seen = 0.0, 0
            for b in range(steps_per_epoch):
                idx = order[b * cfg.batch_size : (b + 1) * cfg.batch_size]
                if idx.numel() < 2:  # batch norm needs two samples; the leftover single sample waits for the next epoch
                    continue
                loss, grasp_loss = _loss(model, X_t[idx], y_t[idx], ty_t[idx] if ty_t is not None else None,
                                         cfg.task_loss_weight, w_t[idx] if w_t is not None else None)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                running += float(grasp_loss.detach()) * idx.numel()
                seen += idx.numel()
                last_in_epoch = b == steps_per_epoch - 1
                if (b + 1) % eval_every == 0 and not last_in_epoch:
                    point = _val_point(model, val, cfg, step=step, epoch=epoch - 1 + (b + 1) / steps_per_epoch,
                                       train_loss=running / max(seen, 1))
                    history.append(point)
                    if progress:
                        progress(point)
                    _train_mode(model, cfg)
            point = _val_point(model, val, cfg, step=step, epoch=float(epoch), train_loss=running / max(seen, 1))
            improved = point["val_loss"] < best_loss - cfg.min_delta
            point["best"] = bool(improved)
            history.append(point)
            if progress:
                progress(point)
            log.info("epoch %d step %d: train loss %.4f, val loss %.4f, val error %.4f%s", epoch, step, point["train_loss"],
                     point["val_loss"], point["val_error_rate"], " (best)" if improved else "")
            if improved:
                best_loss = point["val_loss"]
                best_state = copy.deepcopy(model.state_dict())
                best_point = point
                epochs_without = 0
                if run_dir is not None:
                    interim = _finish_metadata(base_meta, history, best_point, epoch, step, False, t_start, None, None)
                    save_checkpoint(run_dir, model, interim)
            else:
                epochs_without += 1
            if run_dir is not None:
                _atomic_write(run_dir / HISTORY_FILE, json.dumps(json_safe(history), indent=1))
            if epochs_without >= cfg.patience_epochs:
                stopped_early = True
                log.info("early stop after epoch %d: no validation improvement in %d epochs", epoch, cfg.patience_epochs)
                break
        assert best_state is not None and best_point is not None
        model.load_state_dict(best_state)
        model.eval()
        val_metrics = evaluate_model(model, val, threshold=cfg.threshold)
        test_metrics = evaluate_model(model, test, threshold=cfg.threshold) if test is not None else None
    finally:
        torch.set_num_threads(previous_threads)
    meta = _finish_metadata(base_meta, history, best_point, epoch, step, stopped_early, t_start, val_metrics, test_metrics)
    if run_dir is not None:
        save_checkpoint(run_dir, model, meta)
    return TrainResult(model=model, metadata=meta, history=history, split=split, checkpoint_dir=run_dir)


def _base_metadata(model_cfg: ModelConfig, cfg: TrainConfig, data: TrainingData, split: Split) -> dict[str, Any]:
    source = json_safe(dict(data.source))
    return {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "model_config": model_cfg.to_dict(),
        "encoder_config": json_safe(dict(data.encoder_config)) if data.encoder_config is not None else None,
        "channel_names": list(data.channel_names),
        "threshold": cfg.threshold,
        "train_config": cfg.to_dict(),
        "training": {
            "data": {"n": len(data), "positives": int(data.y.sum()), "groups": int(np.unique(data.groups.astype(str)).size),
                     "task_labels": int(np.isfinite(data.task_y).sum()) if data.task_y is not None else 0,
                     "tasks": sorted(set(data.tasks.tolist()) - {""}) if data.tasks is not None else [], "source": source},
            "split": split.summary(data.y),
            "n_train": int(split.train.size),
            "n_val": int(split.val.size),
            "n_test": int(split.test.size),
            "source": source,
            "seed": cfg.seed,
        },
        "lineage": [{"kind": "train", "created_utc": utc_now(), "seed": cfg.seed, "data": source}],
        "versions": versions(),
    }


def _finish_metadata(base: dict[str, Any], history: list[dict[str, Any]], best: dict[str, Any], epochs: int, steps: int,
                     stopped_early: bool, t_start: float, val_metrics: dict[str, Any] | None,
                     test_metrics: dict[str, Any] | None) -> dict[str, Any]:
    meta = copy.deepcopy(base)
    meta["training"].update({
        "epochs_run": epochs,
        "steps": steps,
        "best_epoch": best["epoch"],
        "best_step": best["step"],
        "stopped_early": stopped_early,
        "wall_s": round(time.monotonic() - t_start, 2),
        "val_metrics": val_metrics,
        "test_metrics": test_metrics,
        "history": history,
    })
    result = json_safe(meta)
    assert isinstance(result, dict)
    return result


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _checkpoint_dir(path: str | Path) -> Path:
    p = Path(path)
    return p.parent if p.is_file() or p.suffix in (".json", ".pt") else p


def weights_path(path: str | Path) -> Path:
    return _checkpoint_dir(path) / WEIGHTS_FILE


def save_checkpoint(run_dir: str | Path, model: GraspCNN, metadata: Mapping[str, Any]) -> Path:
    """Write ``weights.pt`` (the state_dict, tensors only) and ``checkpoint.json`` (``metadata`` + normalisation + the
    weights' SHA-256) into ``run_dir``, each atomically. Returns the directory."""
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / (WEIGHTS_FILE + ".tmp")
    torch.save(model.state_dict(), tmp)
    tmp.replace(d / WEIGHTS_FILE)
    doc = dict(metadata)
    doc["normalisation"] = model.normalisation()
    doc["weights_file"] = WEIGHTS_FILE
    doc["weights_sha256"] = file_sha256(d / WEIGHTS_FILE)
    _atomic_write(d / CHECKPOINT_FILE, json.dumps(json_safe(doc), indent=1, sort_keys=True))
    return d


def load_checkpoint(path: str | Path) -> tuple[GraspCNN, dict[str, Any]]:
    """Load a checkpoint directory (or its ``checkpoint.json`` / ``weights.pt``) with ``torch.load(weights_only=True)``.

    Raises CheckpointError when a file is missing, the JSON is malformed or of an unknown version, the weights do not match the
    recorded SHA-256, the weights file needs arbitrary unpickling, or the tensors do not fit the recorded architecture.
    """
    d = _checkpoint_dir(path)
    doc_path, w_path = d / CHECKPOINT_FILE, d / WEIGHTS_FILE
    for p in (doc_path, w_path):
        if not p.is_file():
            raise CheckpointError(f"checkpoint file missing: {p}", hint="pass the run directory written by `vtgrasp train`")
    try:
        meta = json.loads(doc_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{doc_path} is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{doc_path} is not a vtgrasp checkpoint")
    version = meta.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= CHECKPOINT_VERSION:
        raise CheckpointError(f"{doc_path}: checkpoint version {version!r} is not supported (1..{CHECKPOINT_VERSION})")
    recorded = meta.get("weights_sha256")
    if recorded is not None and recorded != file_sha256(w_path):
        raise CheckpointError(f"{w_path} does not match the SHA-256 recorded in {doc_path.name} (corrupt or replaced)")
    try:
        state = torch.load(w_path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{w_path} holds more than plain tensors and was refused (weights_only loading)",
            hint="only load checkpoints written by save_checkpoint; never unpickle untrusted files",
        ) from exc
    except (RuntimeError, EOFError, OSError, ValueError) as exc:
        raise CheckpointError(f"cannot read {w_path}: {exc}") from exc
    if not isinstance(state, Mapping) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise CheckpointError(f"{w_path} is not a state_dict of tensors")
    try:
        model = GraspCNN(ModelConfig.from_dict(meta["model_config"]))
        model.load_state_dict(state, strict=True)
    except (KeyError, ConfigError, RuntimeError) as exc:
        raise CheckpointError(f"{w_path} does not fit the architecture in {doc_path.name}: {exc}") from exc
    model.eval()
    return model, meta
