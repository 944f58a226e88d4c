"""Fine-tuning a trained grasp-success model on logged (real) grasps, closing the sim-to-real loop (training extra: torch).

The paper expects the sim-trained network to need retraining or fine-tuning on the robot. This module makes that one safe call
on a lab's own daemon logs (:mod:`policy.dataset` format, usually written by ``vtgrasp daemon``)::

    base = load_base("models/vtgrasp-default.onnx")          # or a training run directory (checkpoint)
    logs = load_logs(["runs/daemon"], base.encoder_config)   # corrupt / unlabelled / unencodable attempts skipped and counted
    result = finetune(base, logs, config=FinetuneConfig(), out_dir="runs/ft-1")
    result.report["held_out"]["before"]["error_rate"], result.report["held_out"]["after"]["error_rate"]

What :func:`finetune` guarantees:

- **Inputs as the base model sees them.** Every logged attempt is encoded with the encoder config stored in the base model
  (:func:`policy.inputs.encode_attempt`, the daemon's own steps), never with flags given now.
- **A held-out split of the logs** by object (default), object family, daemon session or scene: no group is in more than one
  of train / validation / held-out test; or whole logs held out (``held_out_logs``: another session or day, the others
  are then split into train / validation). The before/after report is on the held-out logs only, base and fine-tuned
  model scored on the same attempts. Sim data (``sim``) only ever joins the training part, with its own loss weight.
- **The training loop is** :func:`policy.training.train.train_model` (its fine-tuning hooks: start from the base network, an explicit
  split, per-sample weights), with early stopping on the validation logs and the best weights kept. Batch-norm statistics
  stay those of the base model (a few hundred grasps give noisy statistics, and a network rebuilt from ONNX has them folded
  into its convolutions); ``freeze`` can also keep whole parts fixed (``stem``, ``features``, ``trunk``).
- **Outputs** in ``out_dir``: the checkpoint (``weights.pt`` + ``checkpoint.json``, loadable by
  :func:`policy.training.train.load_checkpoint`), ``history.json``, ``model.onnx`` (exported by
  :func:`policy.training.export.export_checkpoint` and parity-checked against torch), and ``report.json``. The
  metadata's ``lineage`` is the base model's lineage plus one ``finetune`` entry naming the base (path and SHA-256) and
  the logs used (path, dataset uid, counts, a digest of the attempt uids), then the export entry.

A base given as an ONNX file (the shipped model) is rebuilt into a :class:`~policy.training.model.GraspCNN` from the graph's
parameters (:func:`model_from_onnx`): batch norm folded into convolutions by the exporter is rebuilt as a fixed affine step,
and the result is checked against onnxruntime before it is used, so the starting point is exactly the model the robot ran.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from hal.config import check_choice, check_int, check_positive, check_range
from hal.digest import file_sha256
from hal.errors import ConfigError, VtgraspError
from perception.encoder import EncoderConfig, VisuotactileEncoder
from perception.kinematics import GripperKinematics
from policy.dataset import CorruptRecordError, DatasetReader, LabelSource
from policy.inputs import SkipAttempt, Split, TrainingData, attempt_group, encode_attempt, split_by_group
from policy.metrics import evaluate_predictions, json_safe
from policy.predictor import GraspPredictor, encoder_config_differences, read_metadata
from policy.training.export import export_checkpoint, parity_max_abs_diff
from policy.training.model import GraspCNN, ModelConfig, ProbabilityWrapper
from policy.training.provenance import utc_now
from policy.training.train import (
    HISTORY_FILE,
    CheckpointError,
    TrainConfig,
    load_checkpoint,
    predict_proba,
    save_checkpoint,
    train_model,
    weights_path,
)

log = logging.getLogger(__name__)

MODEL_FILE = "model.onnx"
REPORT_FILE = "report.json"
GROUP_BY = ("object", "family", "session", "scene")
FREEZABLE = {  # --freeze name -> parameter-name prefixes of GraspCNN
    "stem": ("features.0.", "features.1."),  # the first convolution (and its batch norm): the layer that sees raw channels
    "features": ("features.",),  # every convolution: only the fully-connected trunk and the heads adapt
    "trunk": ("trunk.",),  # the shared fully-connected layer
}
REBUILD_TOLERANCE = 1e-4  # max |torch - onnxruntime| of a network rebuilt from ONNX on random inputs
PARITY_TOLERANCE = 1e-5  # the same bound `vtgrasp export` uses for an exported model


class FinetuneError(VtgraspError):
    """Fine-tuning cannot run: no usable logged attempts, too few groups for a held-out split, an unusable base model."""


# ------------------------------------------------------------------------------------------------------------------ config


@dataclass(frozen=True, kw_only=True)
class FinetuneConfig:
    """How one fine-tuning run splits, weights and trains; stored in the lineage entry of the model it writes."""

    seed: int = 0  # split of the logs, batch order, dropout
    group_by: str = "object"  # held-out unit of the logs: object, family, session (daemon run) or scene
    held_out_fraction: float = 0.25  # share of the log attempts (whole groups) held out for the before/after report
    val_fraction: float = 0.2  # share of the log attempts (whole groups) for validation (early stopping)
    held_out_groups: tuple[str, ...] = ()  # explicit held-out groups ("object:mug-12", "family:tool"); overrides the fraction
    # whole logs held out for the report (paths as given to load_logs: another session, another day); the other logs are
    # then split into train / validation only. Overrides held_out_fraction; excludes held_out_groups
    held_out_logs: tuple[str, ...] = ()
    max_epochs: int = 40  # upper bound; early stopping on the validation logs usually ends sooner
    # epochs without a validation-loss improvement before stopping: more than from scratch, because a validation part of
    # a hundred logged grasps is noisy and stopping on its first bump left the model next to the base (measured on the
    # proxy logs: patience 6 stopped at epochs 1-7 and helped less, docs/results.md)
    patience_epochs: int = 10
    batch_size: int = 32  # smaller than training from scratch: a few hundred samples still give ten steps per epoch
    # the from-scratch default: on the proxy logs 5e-4 and 3e-4 under-adapted within the patience and 3e-3 overshot
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    sim_weight: float = 0.5  # loss weight of each sim sample next to 1 for each logged one (when sim data is given)
    freeze: tuple[str, ...] = ()  # parts kept as the base has them: any of FREEZABLE ("stem", "features", "trunk")
    threads: int = 1  # torch threads (1: robust on a busy shared machine, see TrainConfig.threads)

    def __post_init__(self) -> None:
        for name in ("seed", "max_epochs", "patience_epochs", "batch_size", "threads"):
            v = getattr(self, name)
            check_int(name, v, low=0 if name == "seed" else 1)
        check_choice("group_by", self.group_by, GROUP_BY)
        check_range("held_out_fraction", self.held_out_fraction, 0.05, 0.5)
        check_range("val_fraction", self.val_fraction, 0.05, 0.5)
        check_positive("learning_rate", self.learning_rate)
        check_positive("weight_decay", self.weight_decay, allow_zero=True)
        check_range("sim_weight", self.sim_weight, 0.0, 100.0)
        for name in ("freeze", "held_out_groups", "held_out_logs"):
            if not isinstance(getattr(self, name), tuple):
                raise ConfigError(name, f"must be a tuple, got {getattr(self, name)!r}")
        if self.held_out_logs and self.held_out_groups:
            raise ConfigError("held_out_logs", "hold out whole logs or groups, not both")
        for f in self.freeze:
            check_choice("freeze", f, tuple(FREEZABLE))

    def train_config(self) -> TrainConfig:
        return TrainConfig(seed=self.seed, max_epochs=self.max_epochs, batch_size=self.batch_size,
                           learning_rate=self.learning_rate, weight_decay=self.weight_decay,
                           patience_epochs=self.patience_epochs, threads=self.threads, freeze_batchnorm=True)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for name in ("freeze", "held_out_groups", "held_out_logs"):
            d[name] = list(getattr(self, name))
        return d


# ------------------------------------------------------------------------------------------------------------------ base model


@dataclass
class BaseModel:
    """The model fine-tuning starts from: the torch network, its metadata (encoder config, threshold, lineage, training) and
    where it came from."""

    model: GraspCNN
    metadata: dict[str, Any]
    path: Path
    kind: str  # "checkpoint" or "onnx"
    sha256: str  # of the ONNX file, or of the checkpoint's weights.pt

    @property
    def encoder_config(self) -> dict[str, Any]:
        cfg = self.metadata.get("encoder_config")
        if not isinstance(cfg, Mapping):
            raise FinetuneError(f"{self.path} records no encoder config: the logs cannot be encoded as it expects",
                                hint="fine-tune a model trained with `vtgrasp train` (it stores its encoder config)")
        return dict(cfg)

    @property
    def threshold(self) -> float:
        return float(self.metadata.get("threshold", 0.5))

    def identity(self) -> dict[str, Any]:
        """What the lineage records about the base."""
        out: dict[str, Any] = {"path": str(self.path), "kind": self.kind, "sha256": self.sha256}
        for key in ("graph_sha256", "created_utc"):
            if key in self.metadata:
                out[key] = self.metadata[key]
        return out


def load_base(path: str | Path) -> BaseModel:
    """The base model at ``path``: a training run directory (or its ``checkpoint.json`` / ``weights.pt``) or an exported
    ``.onnx`` file. Raises :class:`~policy.training.train.CheckpointError`, a :class:`~policy.predictor.PredictorError`, or
    :class:`FinetuneError` when an ONNX graph cannot be rebuilt exactly."""

    p = Path(path)
    if p.suffix == ".onnx" or (p.is_file() and p.suffix not in (".json", ".pt")):
        model, meta = model_from_onnx(p)
        return BaseModel(model=model, metadata=meta, path=p, kind="onnx", sha256=file_sha256(p))
    if not p.exists():
        raise CheckpointError(f"no base model at {p}", hint="pass an exported .onnx file or a `vtgrasp train` run directory")
    model, meta = load_checkpoint(p)
    return BaseModel(model=model, metadata=meta, path=p, kind="checkpoint", sha256=file_sha256(weights_path(p)))


def _tensor_values(proto: Any, names: Sequence[str], input_shape: tuple[int, ...]) -> dict[str, NDArray[np.float32]]:
    """Values of the named tensors of an ONNX graph that do not depend on its input: initializers directly, anything
    computed from them (constant subgraphs the exporter left in, e.g. the folded normalisation) by onnxruntime, with those
    tensors added as graph outputs and every graph optimisation off."""
    import onnx
    import onnxruntime as ort
    from onnx import numpy_helper

    init = {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}
    out = {n: np.asarray(init[n], dtype=np.float32) for n in names if n in init}
    computed = [n for n in dict.fromkeys(names) if n not in init]
    if computed:
        probe = copy.deepcopy(proto)
        del probe.graph.output[:]
        for n in computed:
            probe.graph.output.append(onnx.helper.make_tensor_value_info(n, onnx.TensorProto.FLOAT, None))
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        opts.intra_op_num_threads = 1
        sess = ort.InferenceSession(probe.SerializeToString(), sess_options=opts, providers=["CPUExecutionProvider"])
        values = sess.run(computed, {proto.graph.input[0].name: np.zeros((1, *input_shape), dtype=np.float32)})
        out.update({n: np.asarray(v, dtype=np.float32) for n, v in zip(computed, values, strict=True)})
    return out


def _attr(node: Any, name: str, default: Any) -> Any:
    import onnx

    for a in node.attribute:
        if a.name == name:
            return onnx.helper.get_attribute_value(a)
    return default


def model_from_onnx(path: str | Path, *, tolerance: float = REBUILD_TOLERANCE) -> tuple[GraspCNN, dict[str, Any]]:
    """Rebuild the :class:`GraspCNN` of an exported vtgrasp model (its metadata's ``model_config``) from the graph's
    parameters, and return it (eval mode) with the file's metadata.

    The exporter folds the input normalisation into the stem convolution and may fold batch norm into the convolutions; the
    rebuilt network therefore has identity normalisation, and each batch norm holds the affine step the graph applies after
    that convolution (the convolution's bias moves into its running mean). It computes the same function, which is checked
    on random inputs against onnxruntime (``tolerance``); it is meant for fine-tuning with batch-norm statistics frozen.
    Raises :class:`FinetuneError` when the graph does not have the expected structure or the check fails.
    """
    import onnx


    p = Path(path)
    meta = read_metadata(p)
    try:
        cfg = ModelConfig.from_dict(dict(meta["model_config"]))
    except (ConfigError, KeyError, TypeError) as exc:
        raise FinetuneError(f"{p}: the metadata's model_config cannot be rebuilt ({exc})") from exc
    proto = onnx.load(str(p))
    nodes = list(proto.graph.node)
    producer = {o: n for n in nodes for o in n.output}
    consumers: dict[str, list[Any]] = {}
    for n in nodes:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    model = GraspCNN(cfg)
    model.eval()
    convs = [m for m in model.features if isinstance(m, nn.Conv2d)]
    bns = [model.features[i + 1] for i, m in enumerate(model.features) if isinstance(m, nn.Conv2d)]
    conv_nodes = [n for n in nodes if n.op_type == "Conv"]
    if len(conv_nodes) != len(convs):
        raise FinetuneError(f"{p}: the graph has {len(conv_nodes)} convolutions, its model_config {len(convs)}",
                            hint="fine-tune from the training checkpoint instead")

    def head_gemm(output: str) -> Any:
        name = output
        while name in producer:
            n = producer[name]
            if n.op_type == "Gemm":
                return n
            if n.op_type not in ("Sigmoid", "Squeeze", "Reshape", "Identity", "Flatten"):
                break
            name = n.input[0]
        raise FinetuneError(f"{p}: output {output!r} does not come from a fully-connected layer",
                            hint="fine-tune from the training checkpoint instead")

    heads = {"grasp_head": head_gemm("grasp_success")}
    if cfg.task_head:
        heads["task_head"] = head_gemm("task_success")
    trunk = [n for n in nodes if n.op_type == "Gemm" and n.input[0] in producer and producer[n.input[0]].op_type == "Flatten"]
    if len(trunk) != 1:
        raise FinetuneError(f"{p}: cannot find the trunk's fully-connected layer after the flatten",
                            hint="fine-tune from the training checkpoint instead")
    bn_nodes = []
    for cn in conv_nodes:
        follow = [c for c in consumers.get(cn.output[0], []) if c.op_type == "BatchNormalization"]
        bn_nodes.append(follow[0] if len(follow) == 1 and len(consumers[cn.output[0]]) == 1 else None)
    wanted = [i for cn in conv_nodes for i in cn.input[1:] if i]
    wanted += [i for bn in bn_nodes if bn is not None for i in bn.input[1:5]]
    wanted += [i for g in (*heads.values(), trunk[0]) for i in g.input[1:] if i]
    values = {k: np.array(v, dtype=np.float32) for k, v in _tensor_values(proto, wanted, cfg.input_shape).items()}

    with torch.no_grad():
        model.channel_mean.zero_()
        model.channel_std.fill_(1.0)
        for conv, bn, cn, bnn in zip(convs, bns, conv_nodes, bn_nodes, strict=True):
            assert isinstance(bn, nn.BatchNorm2d) and bn.running_mean is not None and bn.running_var is not None
            w = values[cn.input[1]]
            b = values[cn.input[2]] if len(cn.input) > 2 and cn.input[2] else np.zeros(w.shape[0], np.float32)
            if tuple(w.shape) != tuple(conv.weight.shape):
                raise FinetuneError(f"{p}: convolution {cn.name} has weights {w.shape}, the model expects {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(w))
            if bnn is None:  # batch norm folded into the convolution: keep a fixed affine step holding the bias
                bn.weight.fill_(1.0)
                bn.bias.zero_()
                bn.running_mean.copy_(torch.from_numpy(-b))
                bn.running_var.fill_(1.0 - bn.eps)
            else:
                gamma, beta, mean, var = (values[i] for i in bnn.input[1:5])
                eps = float(_attr(bnn, "epsilon", 1e-5))
                bn.weight.copy_(torch.from_numpy(gamma))
                bn.bias.copy_(torch.from_numpy(beta))
                bn.running_mean.copy_(torch.from_numpy(mean - b))
                bn.running_var.copy_(torch.from_numpy(var + eps - bn.eps))
        for name, gn in (("trunk.1", trunk[0]), *heads.items()):
            layer = model.get_submodule(name)
            assert isinstance(layer, nn.Linear)
            if int(_attr(gn, "transA", 0)):
                raise FinetuneError(f"{p}: fully-connected layer {gn.name} has a transposed input")
            w = values[gn.input[1]] * float(_attr(gn, "alpha", 1.0))
            if not int(_attr(gn, "transB", 0)):
                w = w.T
            b = values[gn.input[2]] * float(_attr(gn, "beta", 1.0)) if len(gn.input) > 2 else np.zeros(w.shape[0], np.float32)
            if tuple(w.shape) != tuple(layer.weight.shape):
                raise FinetuneError(f"{p}: layer {gn.name} has weights {w.shape}, the model expects {tuple(layer.weight.shape)}")
            layer.weight.copy_(torch.from_numpy(np.ascontiguousarray(w)))
            layer.bias.copy_(torch.from_numpy(b.reshape(-1)))
    model.eval()
    rng = np.random.default_rng(0)
    x = rng.standard_normal((8, *cfg.input_shape)).astype(np.float32)
    pred = GraspPredictor(p, warmup_runs=0)
    got = pred.predict(x)
    with torch.inference_mode():
        ref = ProbabilityWrapper(model)(torch.from_numpy(x))
    refs = [ref] if isinstance(ref, torch.Tensor) else list(ref)
    diff = float(np.max(np.abs(refs[0].numpy() - got.grasp_success)))
    if got.task_success is not None:
        diff = max(diff, float(np.max(np.abs(refs[1].numpy() - got.task_success))))
    if not diff <= tolerance:
        raise FinetuneError(f"{p}: the network rebuilt from the graph differs from onnxruntime by {diff:.3g} (> {tolerance})",
                            hint="fine-tune from the training checkpoint instead")
    log.info("rebuilt %s from its ONNX graph (max difference to onnxruntime %.2g)", p.name, diff)
    doc = dict(meta)
    doc["normalisation"] = model.normalisation()
    return model, doc


# ------------------------------------------------------------------------------------------------------------------ logs


@dataclass
class LogData:
    """The encoded, labelled attempts of one or more logs, and an account of every attempt that was left out."""

    data: TrainingData
    uids: list[str]  # attempt uid of each sample (stable across merges), for the lineage digest and the report
    attempt_ids: list[int]  # local attempt id of each sample, in its own log
    log_index: NDArray[np.int64]  # which of the logs each sample came from
    logs: list[dict[str, Any]]  # per log: path, dataset uid, counts (read, used, corrupt, unlabelled, unencodable, ...)
    # what the daemon's model predicted for each sample when it was logged (NaN: no prediction), and that model's version
    logged_prob: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    logged_model: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.data)

    def counts(self) -> dict[str, Any]:
        """Totals over the logs: attempts, used, corrupt, unlabelled, filtered, unencodable (by reason)."""
        total: dict[str, Any] = {"attempts": 0, "used": 0, "corrupt": 0, "unlabelled": 0, "filtered_label_source": 0}
        reasons: Counter[str] = Counter()
        sources: Counter[str] = Counter()
        for entry in self.logs:
            for k in ("attempts", "used", "corrupt", "unlabelled", "filtered_label_source"):
                total[k] += int(entry[k])
            reasons.update(entry["unencodable"])
            sources.update(entry["label_sources"])
        total["unencodable"] = dict(reasons)
        total["skipped"] = total["corrupt"] + total["unlabelled"] + total["filtered_label_source"] + sum(reasons.values())
        total["label_sources"] = dict(sources)
        return total

    def uids_sha256(self, index: NDArray[np.int64] | None = None) -> str:
        """SHA-256 of the sorted attempt uids (of the samples at ``index``, default all): names the logged attempts used."""
        uids = self.uids if index is None else [self.uids[int(i)] for i in index]
        return hashlib.sha256("\n".join(sorted(uids)).encode("utf-8")).hexdigest()


def _group(attempt: Any, obs: Any, group_by: str) -> str:
    if group_by == "session":
        session = attempt.meta.get("session") or obs.meta.get("session")
        return f"session:{session}" if session else f"scene:{obs.scene_id}"
    return attempt_group(attempt, obs, group_by)[0]


def load_logs(
    paths: Sequence[str | Path],
    encoder_config: Mapping[str, Any],
    *,
    group_by: str = "object",
    label_sources: Sequence[str] | None = None,
    kinematics: Any = None,
    progress: Callable[[int, int], None] | None = None,
) -> LogData:
    """Encode every labelled attempt of the logs at ``paths`` with ``encoder_config`` (the base model's).

    Nothing is fatal per attempt; each attempt left out is counted in its log's entry: ``corrupt`` (a damaged attempt, label
    or observation record; the reader's reasons are in ``corrupt_records``), ``unlabelled`` (grasp success unknown, e.g. a
    grasp the model rejected and never lifted), ``filtered_label_source`` (its label source is not in ``label_sources``),
    ``unencodable`` (by reason: another taxel layout, a task channel without the task's heat map, a frame the encoder
    refuses). Raises :class:`FinetuneError` when no attempt at all could be used, and the dataset errors of
    :mod:`policy.dataset` when a log cannot be opened.
    """

    check_choice("group_by", group_by, GROUP_BY)
    wanted_sources = None
    if label_sources is not None:
        wanted_sources = {LabelSource(s).value for s in label_sources}
    encoder = VisuotactileEncoder(EncoderConfig.from_dict(dict(encoder_config)))
    kin = kinematics if kinematics is not None else GripperKinematics()
    xs: list[NDArray[np.float32]] = []
    ys: list[int] = []
    groups: list[str] = []
    tasks: list[str] = []
    task_ys: list[float] = []
    uids: list[str] = []
    ids: list[int] = []
    logged_prob: list[float] = []
    logged_model: list[str] = []
    index: list[int] = []
    entries: list[dict[str, Any]] = []
    for li, path in enumerate(paths):
        with DatasetReader(path) as reader:
            info = reader.info()
            all_ids = reader.attempt_ids()
            entry: dict[str, Any] = {"path": str(path), "dataset_uid": info.dataset_uid, "attempts": len(all_ids), "used": 0,
                                     "corrupt": 0, "unlabelled": 0, "filtered_label_source": 0,
                                     "unencodable": Counter(), "label_sources": Counter()}
            seen = 0
            for done, attempt in enumerate(reader.attempts(ids=all_ids), start=1):
                seen += 1
                if progress is not None and done % 100 == 0:
                    progress(done, len(all_ids))
                labels = attempt.labels
                if labels.grasp_success is None:
                    entry["unlabelled"] += 1
                    continue
                if wanted_sources is not None and labels.source.value not in wanted_sources:
                    entry["filtered_label_source"] += 1
                    continue
                try:
                    obs = reader.observation(attempt.observation_id)
                except (CorruptRecordError, KeyError):
                    entry["corrupt"] += 1
                    continue
                try:
                    x = encode_attempt(encoder, kin, attempt, obs)
                except SkipAttempt as exc:
                    entry["unencodable"][str(exc)] += 1
                    continue
                except (VtgraspError, ValueError, KeyError) as exc:  # a record the encoder refuses: counted, never fatal
                    entry["unencodable"][f"{type(exc).__name__}: {exc}"] += 1
                    continue
                xs.append(x)
                ys.append(int(labels.grasp_success))
                groups.append(_group(attempt, obs, group_by))
                tasks.append(labels.task or "")
                task_ys.append(math.nan if labels.task_success is None else float(labels.task_success))
                uids.append(attempt.uid)
                ids.append(attempt.id)
                pred = attempt.prediction
                logged_prob.append(math.nan if pred is None else float(pred.grasp_success_prob))
                logged_model.append("" if pred is None else pred.model_version)
                index.append(li)
                entry["used"] += 1
                entry["label_sources"][labels.source.value] += 1
            entry["corrupt"] += len(all_ids) - seen  # attempts the reader left out (damaged attempt or label rows)
            entry["corrupt_records"] = [{"table": s.table, "id": s.record_id, "reason": s.reason} for s in reader.skipped][:50]
        entry["unencodable"] = dict(entry["unencodable"])
        entry["label_sources"] = dict(entry["label_sources"])
        entries.append(entry)
        log.info("%s: %d of %d attempts used (%d corrupt, %d unlabelled, %d unencodable)", path, entry["used"],
                 entry["attempts"], entry["corrupt"], entry["unlabelled"], sum(entry["unencodable"].values()))
    if not xs:
        keys = ("path", "attempts", "corrupt", "unlabelled", "filtered_label_source", "unencodable")
        raise FinetuneError(f"no logged attempt could be used: {json.dumps([{k: e[k] for k in keys} for e in entries])}",
                            hint="fine-tuning needs attempts with a known grasp outcome (`vtgrasp dataset relabel` sets them)")
    data = TrainingData(
        X=np.stack(xs), y=np.asarray(ys, dtype=np.int64), groups=np.asarray(groups), tasks=np.asarray(tasks),
        task_y=np.asarray(task_ys, dtype=np.float64), channel_names=tuple(encoder.channel_names),
        encoder_config=encoder.config.to_dict(), source={"kind": "logs", "paths": [str(p) for p in paths], "group_by": group_by},
    )
    return LogData(data=data, uids=uids, attempt_ids=ids, log_index=np.asarray(index, dtype=np.int64), logs=entries,
                   logged_prob=np.asarray(logged_prob, dtype=np.float64), logged_model=logged_model)


# ------------------------------------------------------------------------------------------------------------------ fine-tune


@dataclass
class FinetuneResult:
    model: GraspCNN
    metadata: dict[str, Any]  # the checkpoint document (lineage included)
    report: dict[str, Any]  # what report.json holds
    split: Split  # indices into the logs' samples
    out_dir: Path | None
    onnx_path: Path | None = None
    history: list[dict[str, Any]] = field(default_factory=list)


def _split_logs(logs: LogData, cfg: FinetuneConfig) -> Split:
    """Train / validation / held-out indices of the logs' samples (see FinetuneConfig)."""
    groups = logs.data.groups
    try:
        if not cfg.held_out_logs:
            return split_by_group(groups, val_fraction=cfg.val_fraction, test_fraction=cfg.held_out_fraction, seed=cfg.seed,
                                  test_groups=list(cfg.held_out_groups) or None)
        paths = [e["path"] for e in logs.logs]
        missing = [p for p in cfg.held_out_logs if str(p) not in paths]
        if missing:
            raise ConfigError("held_out_logs", f"{missing} are not among the loaded logs {paths}")
        held = np.isin(logs.log_index, [paths.index(str(p)) for p in cfg.held_out_logs])
        rest = np.flatnonzero(~held).astype(np.int64)
        test = np.flatnonzero(held).astype(np.int64)
        if not rest.size or not test.size:
            raise ConfigError("held_out_logs", "needs usable attempts both in the held-out logs and in the others")
        inner = split_by_group(groups[rest], val_fraction=cfg.val_fraction, test_fraction=0.0, seed=cfg.seed)
    except ConfigError as exc:
        raise FinetuneError(f"cannot hold out part of the logs: {exc}",
                            hint=f"log grasps on more objects, or group by another unit (now: {cfg.group_by})") from exc
    return Split(rest[inner.train], rest[inner.val], test, inner.train_groups, inner.val_groups,
                 tuple(sorted({str(g) for g in groups[test]})))


def _freeze(model: GraspCNN, parts: Sequence[str]) -> list[str]:
    prefixes = tuple(p for part in parts for p in FREEZABLE[part])
    frozen = []
    for name, param in model.named_parameters():
        if name.startswith(prefixes):
            param.requires_grad_(False)
            frozen.append(name)
    return frozen


def _concat(a: TrainingData, b: TrainingData) -> TrainingData:
    def cat(x: Any, y: Any, n: int, m: int, fill: Any) -> Any:
        xx = np.full(n, fill) if x is None else x
        yy = np.full(m, fill) if y is None else y
        return np.concatenate([np.asarray(xx), np.asarray(yy)])

    return TrainingData(
        X=np.concatenate([a.X, b.X]), y=np.concatenate([a.y, b.y]), groups=np.concatenate([a.groups.astype(str), b.groups.astype(str)]),
        tasks=cat(a.tasks, b.tasks, len(a), len(b), ""), task_y=cat(a.task_y, b.task_y, len(a), len(b), np.nan),
        channel_names=a.channel_names, encoder_config=a.encoder_config, source=a.source,
    )


def _metrics(model: GraspCNN, data: TrainingData, threshold: float) -> dict[str, Any]:
    p, tp = predict_proba(model, data.X)
    m = evaluate_predictions(data.y, p, tasks=data.tasks, task_y=data.task_y if tp is not None else None, task_p=tp,
                             threshold=threshold)
    return dict(json_safe(m))


def _summary(m: Mapping[str, Any]) -> dict[str, Any]:
    keys = ("n", "positives", "error_rate", "balanced_accuracy", "roc_auc", "brier", "calibration_error", "true_positive_rate",
            "true_negative_rate")
    return {k: m.get(k) for k in keys}


def logged_prediction_agreement(base: BaseModel, logs: LogData) -> dict[str, Any]:
    """How the base model's predictions on the re-encoded logs compare with what the daemon predicted with the same model
    when it logged them (its model version ends with the file's SHA-256 prefix): a check that fine-tuning sees the inputs
    the robot saw. ``n`` = 0 when the logs were scored by another model."""
    tag = f"@{base.sha256[:12]}"
    mask = np.asarray([m.endswith(tag) for m in logs.logged_model], dtype=bool) & np.isfinite(logs.logged_prob)
    if len(mask) != len(logs) or not mask.any():
        return {"n": 0, "median_abs_diff": None, "max_abs_diff": None}
    p, _ = predict_proba(base.model, logs.data.X[mask])
    d = np.abs(p - logs.logged_prob[mask])
    return {"n": int(mask.sum()), "median_abs_diff": float(np.median(d)), "max_abs_diff": float(d.max()),
            "decisions_agree": float(np.mean((p >= base.threshold) == (logs.logged_prob[mask] >= base.threshold)))}


def finetune(
    base: BaseModel,
    logs: LogData,
    *,
    config: FinetuneConfig | None = None,
    sim: TrainingData | None = None,
    out_dir: str | Path | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    export: bool = True,
) -> FinetuneResult:
    """Fine-tune ``base`` on ``logs`` (optionally with ``sim`` samples in the training part), see the module docstring.

    With ``out_dir`` the checkpoint, history, ``model.onnx`` (when ``export``) and ``report.json`` are written there; the
    export is parity-checked and a model that fails the check is removed (:class:`FinetuneError`)."""
    cfg = config or FinetuneConfig()
    t0 = time.monotonic()
    data = logs.data
    enc = base.encoder_config

    diffs = encoder_config_differences(enc, dict(data.encoder_config or {}))
    if diffs:
        raise FinetuneError(f"the logs were encoded with another encoder config than the base model's: {'; '.join(diffs)}")
    if tuple(data.X.shape[1:]) != base.model.config.input_shape:
        raise FinetuneError(f"the logs' inputs are {data.X.shape[1:]}, the base model takes {base.model.config.input_shape}")
    split = _split_logs(logs, cfg)
    combined, weights, full_split = data, None, split
    n_sim = 0
    if sim is not None and len(sim) and cfg.sim_weight > 0:
        if sim.channel_names != data.channel_names or tuple(sim.X.shape[1:]) != tuple(data.X.shape[1:]):
            raise FinetuneError("the sim data was encoded differently from the logs (channels or size differ)")
        n_sim = len(sim)
        combined = _concat(data, TrainingData(X=sim.X, y=sim.y, groups=np.asarray([f"sim:{g}" for g in sim.groups]),
                                              tasks=sim.tasks, task_y=sim.task_y, channel_names=sim.channel_names,
                                              encoder_config=sim.encoder_config))
        weights = np.concatenate([np.ones(len(data), np.float32), np.full(n_sim, cfg.sim_weight, np.float32)])
        sim_idx = np.arange(len(data), len(data) + n_sim, dtype=np.int64)
        full_split = Split(np.concatenate([split.train, sim_idx]), split.val, split.test,
                           split.train_groups + ("sim",), split.val_groups, split.test_groups)
    init = copy.deepcopy(base.model)
    frozen = _freeze(init, cfg.freeze)
    held_out = data.subset(split.test)
    val = data.subset(split.val)
    before = {"held_out": _metrics(base.model, held_out, base.threshold), "val": _metrics(base.model, val, base.threshold)}
    combined = dataclasses.replace(combined, source={
        "kind": "finetune", "logs": [{k: e[k] for k in ("path", "dataset_uid", "used")} for e in logs.logs],
        "sim": None if sim is None else dict(sim.source)})
    result = train_model(combined, config=cfg.train_config(), init_model=init, split=full_split, sample_weight=weights,
                         progress=progress)
    model = result.model
    after = {"held_out": _metrics(model, held_out, base.threshold), "val": _metrics(model, val, base.threshold)}
    counts = logs.counts()
    train_s = result.metadata["training"]["wall_s"]
    report: dict[str, Any] = {
        "base": base.identity(),
        "logs": logs.logs,
        "counts": counts,
        "split": {
            "group_by": cfg.group_by,
            "train": {"n": int(split.train.size), "positives": int(data.y[split.train].sum()), "groups": len(split.train_groups)},
            "val": {"n": int(split.val.size), "positives": int(data.y[split.val].sum()), "groups": len(split.val_groups)},
            "held_out": {"n": int(split.test.size), "positives": int(data.y[split.test].sum()), "groups": len(split.test_groups),
                         "group_ids": list(split.test_groups)},
            "sim_train": n_sim,
        },
        "held_out": {"before": _summary(before["held_out"]), "after": _summary(after["held_out"])},
        "val": {"before": _summary(before["val"]), "after": _summary(after["val"])},
        "held_out_detail": {"before": before["held_out"], "after": after["held_out"]},
        "training": {k: result.metadata["training"].get(k) for k in ("epochs_run", "steps", "best_epoch", "stopped_early", "wall_s")},
        "config": cfg.to_dict(),
        "frozen_parameters": frozen,
        "base_vs_logged_predictions": logged_prediction_agreement(base, logs),
        "threshold": base.threshold,
    }
    entry = {
        "kind": "finetune",
        "seed": cfg.seed,
        "base": base.identity(),
        "logs": [{"path": e["path"], "dataset_uid": e["dataset_uid"], "attempts": e["attempts"], "used": e["used"],
                  "corrupt": e["corrupt"], "unlabelled": e["unlabelled"], "label_sources": e["label_sources"]} for e in logs.logs],
        "attempts_used": len(logs),  # loaded and encoded, held-out ones included
        "attempt_uids_sha256": logs.uids_sha256(),
        "attempts_trained_on": int(split.train.size + split.val.size),  # train + validation parts (never the held-out)
        "trained_uids_sha256": logs.uids_sha256(np.concatenate([split.train, split.val])),
        "sim_data": None if sim is None else {**{k: v for k, v in dict(sim.source).items() if k in ("path", "dataset_uid", "used")},
                                              "samples": n_sim, "weight": cfg.sim_weight},
        "held_out": {"group_by": cfg.group_by, "groups": len(split.test_groups), "attempts": int(split.test.size),
                     "logs": list(cfg.held_out_logs)},
        "freeze": list(cfg.freeze),
        "error_rate_before": report["held_out"]["before"]["error_rate"],
        "error_rate_after": report["held_out"]["after"]["error_rate"],
    }
    meta = copy.deepcopy(result.metadata)
    meta["threshold"] = base.threshold
    meta["encoder_config"] = enc
    meta["lineage"] = [*copy.deepcopy(list(base.metadata.get("lineage", []))), entry]
    meta["training"]["finetune"] = {k: report[k] for k in ("held_out", "val", "split", "counts")}
    meta = dict(json_safe(meta))

    entry_out = meta["lineage"][-1]
    entry_out.setdefault("created_utc", utc_now())
    out = Path(out_dir) if out_dir is not None else None
    onnx_path = None
    if out is not None:
        save_checkpoint(out, model, meta)
        (out / HISTORY_FILE).write_text(json.dumps(json_safe(result.history), indent=1), encoding="utf-8")
        if export:

            onnx_path = out / MODEL_FILE
            exported = export_checkpoint(out, onnx_path)
            diff = parity_max_abs_diff(model, onnx_path, batch=16, seed=cfg.seed)
            report["export"] = {"path": str(onnx_path), "graph_sha256": exported["graph_sha256"],
                                "parity_max_abs_diff": diff, "parity_ok": diff <= PARITY_TOLERANCE,
                                "lineage": [e["kind"] for e in exported["lineage"]]}
            if not diff <= PARITY_TOLERANCE:
                onnx_path.unlink(missing_ok=True)
                raise FinetuneError(f"the exported model differs from torch by {diff:.3g} (> {PARITY_TOLERANCE}); removed")
        report["wall_s"] = {"train": train_s, "total": round(time.monotonic() - t0, 2)}
        _write_json(out / REPORT_FILE, report)
    else:
        report["wall_s"] = {"train": train_s, "total": round(time.monotonic() - t0, 2)}
    return FinetuneResult(model=model, metadata=meta, report=report, split=split, out_dir=out, onnx_path=onnx_path,
                          history=result.history)


def _write_json(path: Path, doc: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(json_safe(dict(doc)), indent=1, sort_keys=True), encoding="utf-8")
    tmp.replace(path)


__all__ = [
    "FREEZABLE",
    "GROUP_BY",
    "MODEL_FILE",
    "REPORT_FILE",
    "BaseModel",
    "FinetuneConfig",
    "FinetuneError",
    "FinetuneResult",
    "LogData",
    "finetune",
    "load_base",
    "load_logs",
    "model_from_onnx",
]
