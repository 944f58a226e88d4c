"""Score grasp candidates with an exported ONNX model, through onnxruntime only (the robot-side install has no torch).

    pred = GraspPredictor("models/vtgrasp-default.onnx", encoder_config=encoder.config)   # validates, warms up
    out = pred.predict(x)              # x float32 (B, C, H, W) from the encoder; out.grasp_success (B,), out.task_success or None

What is checked when a model is opened, each failure with its own error (all :class:`PredictorError`, a :class:`~hal.errors.VtgraspError`):

- the file exists and is a complete ONNX protobuf (:class:`ModelFileError` for missing, empty, truncated or corrupt files; the
  graph's SHA-256 recorded at export is recomputed, so flipped bytes inside the weights are caught too, not scored silently);
- the file is no larger than ``max_file_bytes`` (checked before it is read: a huge file is refused, not loaded into memory);
- the vtgrasp metadata is there, of a known format version, and every field of it has its type and range
  (:func:`validate_metadata`: a threshold outside [0, 1], NaN, a string where a number goes, no ``graph_sha256``:
  :class:`ModelMetadataError`);
- the graph's inputs and outputs agree with the metadata;
- the model's encoder config equals the runtime's (:class:`ModelMismatchError`, a :class:`~hal.errors.ConfigError` naming the
  first differing field and listing all of them), and so does the input shape when the caller knows it.

Inputs to :meth:`GraspPredictor.predict` with the wrong rank, shape or dtype, or with NaN/inf, raise :class:`InputShapeError`.
:meth:`GraspPredictor.cancel` stops the inferences in flight (:class:`InferenceCancelled`): a daemon shutting down does not
wait for a slow model.

Whether a model fits the runtime is decided in one place, :func:`check_model_fits`: the encoder config it carries (equal to
the runtime's when the runtime has one), the input shape that config builds, and the task channel (only where task heat maps
can be fed). Every caller (the daemon, the grasp selector, fine-tuning) asks it.

This module must never import torch (a test checks it in a fresh interpreter).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hal.config import check_positive
from hal.errors import ConfigError, VtgraspError
from hal.strict_json import loads_strict

log = logging.getLogger(__name__)

FORMAT = "vtgrasp-grasp-predictor"
FORMAT_VERSION = 1
METADATA_KEY = "vtgrasp.metadata"
FORMAT_VERSION_KEY = "vtgrasp.format_version"
MAX_MODEL_FILE_BYTES = 256 * 2**20  # the shipped model is under 1 MB; a file above this is refused before it is read
GRAPH_FIELD = 7  # ModelProto.graph
METADATA_FIELD = 14  # ModelProto.metadata_props (StringStringEntryProto: key = 1, value = 2)


class PredictorError(VtgraspError):
    """Base of the errors raised when opening or running a grasp-success model."""


class ModelFileError(PredictorError):
    """The model file is missing, empty, truncated, corrupt, or not an ONNX model onnxruntime can load."""


class ModelMetadataError(PredictorError):
    """The ONNX file lacks the vtgrasp metadata, or it is malformed, of an unknown version, or contradicts the graph."""


class ModelMismatchError(ConfigError, PredictorError):
    """The model was trained for a different encoder config (or input shape) than the runtime uses."""

    def __init__(self, field: str, message: str, *, differences: list[str] | None = None, hint: str | None = None) -> None:
        self.differences = list(differences or [])
        super().__init__(field, message, hint=hint)


class TaskChannelUnavailableError(ModelMismatchError):
    """The model has a task channel, but the runtime has no task heat map source to feed it."""


class InputShapeError(PredictorError, ValueError):
    """An input batch has the wrong rank, shape or dtype, or holds non-finite values."""


class InferenceCancelled(PredictorError):
    """An inference was stopped by :meth:`GraspPredictor.cancel` (the daemon is shutting down)."""


class _HasToDict(Protocol):
    def to_dict(self) -> dict[str, Any]: ...


# ------------------------------------------------------------------------------------------------------------------------------
# Minimal protobuf walk of the top level of a ModelProto: enough to find the graph bytes and the metadata without onnx.


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise ValueError("varint runs past the end of the file")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint longer than 10 bytes")


def _fields(buf: bytes) -> list[tuple[int, int, bytes | int]]:
    """(field number, wire type, value) of every top-level field; raises ValueError on truncation or an invalid wire type."""
    out: list[tuple[int, int, bytes | int]] = []
    pos = 0
    while pos < len(buf):
        tag, pos = _varint(buf, pos)
        number, wire = tag >> 3, tag & 7
        if number == 0:
            raise ValueError(f"field number 0 at byte {pos}")
        if wire == 0:
            value, pos = _varint(buf, pos)
            out.append((number, wire, value))
        elif wire == 2:
            length, pos = _varint(buf, pos)
            if pos + length > len(buf):
                raise ValueError(f"field {number} needs {length} bytes at byte {pos}, only {len(buf) - pos} left (truncated?)")
            out.append((number, wire, buf[pos : pos + length]))
            pos += length
        elif wire == 1:
            if pos + 8 > len(buf):
                raise ValueError("fixed64 field past the end of the file")
            out.append((number, wire, buf[pos : pos + 8]))
            pos += 8
        elif wire == 5:
            if pos + 4 > len(buf):
                raise ValueError("fixed32 field past the end of the file")
            out.append((number, wire, buf[pos : pos + 4]))
            pos += 4
        else:
            raise ValueError(f"invalid wire type {wire} for field {number} at byte {pos}")
    return out


def graph_sha256(model_bytes: bytes) -> str:
    """SHA-256 of the serialized graph (ModelProto field 7) as it appears in the file; metadata changes do not affect it."""
    graphs = [v for n, w, v in _fields(model_bytes) if n == GRAPH_FIELD and w == 2]
    if len(graphs) != 1 or not isinstance(graphs[0], bytes):
        raise ValueError(f"expected exactly one graph, found {len(graphs)}")
    return hashlib.sha256(graphs[0]).hexdigest()


def _metadata_props(model_bytes: bytes) -> dict[str, str]:
    props: dict[str, str] = {}
    for number, wire, value in _fields(model_bytes):
        if number != METADATA_FIELD or wire != 2 or not isinstance(value, bytes):
            continue
        entry = {n: v for n, w, v in _fields(value) if w == 2}
        key, val = entry.get(1, b""), entry.get(2, b"")
        assert isinstance(key, bytes) and isinstance(val, bytes)
        props[key.decode("utf-8")] = val.decode("utf-8")
    return props


def _read_model_bytes(path: Path, max_bytes: int = MAX_MODEL_FILE_BYTES) -> bytes:
    if not path.exists():
        raise ModelFileError(f"model file not found: {path}", hint="train and export one (vtgrasp export), or pass the right path")
    if not path.is_file():
        raise ModelFileError(f"model path is not a file: {path}")
    size = path.stat().st_size
    if size > max_bytes:  # before reading: a 2 GB (even sparse) file must not be pulled into memory to be refused
        raise ModelFileError(f"model file {path} is {size} bytes, above the limit of {max_bytes} bytes",
                             hint="a vtgrasp model is a few MB; raise model.max_file_bytes only for a model that needs it")
    data = path.read_bytes()
    if not data:
        raise ModelFileError(f"model file is empty: {path}", hint="re-export the model")
    return data


def parse_metadata(model_bytes: bytes, *, source: str = "model") -> dict[str, Any]:
    """The vtgrasp metadata dict of a serialized model; ModelFileError if the bytes are not a complete protobuf,
    ModelMetadataError if the metadata is missing, malformed, of an unknown version, or a field fails
    :func:`validate_metadata`."""
    try:
        props = _metadata_props(model_bytes)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelFileError(
            f"{source} is not a complete ONNX file ({exc})", hint="the file is truncated or corrupt: re-export it"
        ) from exc
    if METADATA_KEY not in props:
        raise ModelMetadataError(
            f"{source} has no '{METADATA_KEY}' metadata (keys: {sorted(props)})",
            hint="export the model with `vtgrasp export`, which embeds the metadata",
        )
    try:  # strict JSON (hal.strict_json): NaN, Infinity, overflowing numbers and lone surrogates are refused
        meta = loads_strict(props[METADATA_KEY])
    except ValueError as exc:  # json.JSONDecodeError is a ValueError
        raise ModelMetadataError(f"{source}: metadata is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelMetadataError(f"{source}: metadata format is {meta.get('format') if isinstance(meta, dict) else meta!r}, "
                                 f"expected '{FORMAT}'")
    version = meta.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or version > FORMAT_VERSION or version < 1:
        raise ModelMetadataError(
            f"{source}: metadata format version {version!r} is not supported (this vtgrasp reads 1..{FORMAT_VERSION})",
            hint="upgrade vtgrasp to open models exported by a newer version",
        )
    for key in ("inputs", "outputs", "model_config"):
        if key not in meta:
            raise ModelMetadataError(f"{source}: metadata lacks '{key}'")
    validate_metadata(meta, source=source)
    return meta


_SHA256 = re.compile(r"[0-9a-f]{64}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _bad(source: str, key: str, expected: str, value: Any) -> ModelMetadataError:
    shown = repr(value)
    return ModelMetadataError(f"{source}: metadata field '{key}' must be {expected}, got {shown[:80]}",
                              hint="re-export the model with `vtgrasp export` (the metadata was edited or written by hand)")


def validate_metadata(meta: Mapping[str, Any], *, source: str = "model") -> None:
    """Check the type and range of every known metadata field; :class:`ModelMetadataError` names the first bad one.

    Required: ``inputs`` (one ``{name, shape: [batch, C, H, W]}``), ``outputs`` (``grasp_success`` first, then optionally
    ``task_success``), ``model_config`` and ``graph_sha256`` (the export's checksum of the graph: without it, bytes flipped
    inside the weights would load and score silently, so it is not optional). Optional, checked when present:
    ``threshold`` (a finite number in [0, 1]: a negative one would commit every grasp, NaN none), ``encoder_config``
    (a mapping or null), ``channel_names`` (one string per input channel, or none), ``created_utc`` (a string), ``training``,
    ``normalisation``, ``versions`` (mappings) and ``lineage`` (a list of mappings). Unknown fields are kept (a newer
    exporter may add some)."""
    sha = meta.get("graph_sha256")
    if sha is None:
        raise ModelMetadataError(
            f"{source}: metadata lacks 'graph_sha256', the checksum of the graph recorded at export; it is required so that "
            "a corrupt or edited graph is refused instead of scored", hint="re-export the model with `vtgrasp export`")
    if not isinstance(sha, str) or not _SHA256.fullmatch(sha):
        raise _bad(source, "graph_sha256", "64 lowercase hex digits", sha)
    inputs = meta.get("inputs")
    if not isinstance(inputs, list) or len(inputs) != 1 or not isinstance(inputs[0], dict):
        raise _bad(source, "inputs", "a list of one {name, shape} mapping", inputs)
    name, shape = inputs[0].get("name"), inputs[0].get("shape")
    if not isinstance(name, str) or not name:
        raise _bad(source, "inputs[0].name", "a non-empty string", name)
    if (not isinstance(shape, list) or len(shape) != 4 or not isinstance(shape[0], (str, int)) or isinstance(shape[0], bool)
            or not all(isinstance(d, int) and not isinstance(d, bool) and d > 0 for d in shape[1:])):
        raise _bad(source, "inputs[0].shape", "[batch, C, H, W] with positive integer C, H, W", shape)
    if inputs[0].get("dtype", "float32") != "float32":
        raise _bad(source, "inputs[0].dtype", "'float32'", inputs[0].get("dtype"))
    outputs = meta.get("outputs")
    if not isinstance(outputs, list) or not outputs or not all(isinstance(o, dict) and isinstance(o.get("name"), str)
                                                                  for o in outputs):
        raise _bad(source, "outputs", "a non-empty list of {name} mappings", outputs)
    names = [o["name"] for o in outputs]
    if names not in (["grasp_success"], ["grasp_success", "task_success"]):
        raise _bad(source, "outputs", "grasp_success, then optionally task_success", names)
    for key in ("model_config", "training", "normalisation", "versions"):
        if key in meta and not isinstance(meta[key], dict):
            raise _bad(source, key, "a mapping", meta[key])
    if "threshold" in meta and not (_is_number(meta["threshold"]) and 0.0 <= meta["threshold"] <= 1.0):
        raise _bad(source, "threshold", "a number in [0, 1]", meta["threshold"])
    if meta.get("encoder_config") is not None and not isinstance(meta["encoder_config"], dict):
        raise _bad(source, "encoder_config", "a mapping or null", meta["encoder_config"])
    if "channel_names" in meta:
        ch = meta["channel_names"]
        if not isinstance(ch, list) or not all(isinstance(c, str) for c in ch) or len(ch) not in (0, shape[1]):
            raise _bad(source, "channel_names", f"a list of {shape[1]} strings (one per input channel) or none", ch)
    if meta.get("created_utc") is not None and not isinstance(meta["created_utc"], str):
        raise _bad(source, "created_utc", "a string", meta["created_utc"])
    if "lineage" in meta and (not isinstance(meta["lineage"], list) or not all(isinstance(e, dict) for e in meta["lineage"])):
        raise _bad(source, "lineage", "a list of mappings", meta["lineage"])


def read_metadata(path: str | Path, *, max_file_bytes: int = MAX_MODEL_FILE_BYTES) -> dict[str, Any]:
    """The metadata embedded in an exported model file, without creating an inference session."""
    p = Path(path)
    return parse_metadata(_read_model_bytes(p, max_file_bytes), source=str(p))


def _plain(config: Mapping[str, Any] | _HasToDict) -> dict[str, Any]:
    d = config.to_dict() if hasattr(config, "to_dict") else dict(config)  # type: ignore[arg-type]
    plain = json.loads(json.dumps(d, sort_keys=True))
    assert isinstance(plain, dict)
    return plain


def _diff(a: Any, b: Any, path: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            sub = f"{path}.{key}" if path else str(key)
            if key not in a:
                out.append(f"{sub}: model has none, runtime {b[key]!r}")
            elif key not in b:
                out.append(f"{sub}: model {a[key]!r}, runtime has none")
            else:
                _diff(a[key], b[key], sub, out)
    elif isinstance(a, float) or isinstance(b, float):
        if not (isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)):
            out.append(f"{path}: model {a!r}, runtime {b!r}")
    elif a != b:
        out.append(f"{path}: model {a!r}, runtime {b!r}")


def encoder_config_differences(model_config: Mapping[str, Any] | None, runtime_config: Mapping[str, Any] | _HasToDict) -> list[str]:
    """Human-readable differences ``"field: model X, runtime Y"`` between two encoder configs (empty when they agree).

    When ``runtime_config`` is a config object whose class has ``from_dict``, the model's dict is first passed through it, so
    fields added later with defaults (and equivalent spellings) do not count as differences.
    """
    runtime = _plain(runtime_config)
    if model_config is None:
        return ["encoder_config: the model records none, the runtime has one"]
    model = dict(model_config)
    from_dict = getattr(type(runtime_config), "from_dict", None)
    if callable(from_dict) and not isinstance(runtime_config, Mapping):
        try:
            model = _plain(from_dict(model))
        except (ValueError, TypeError, KeyError) as exc:
            return [f"encoder_config: the model's config is not valid for this runtime's encoder ({exc})"]
    else:
        model = _plain(model)
    out: list[str] = []
    _diff(model, runtime, "", out)
    return out


@dataclass(frozen=True, kw_only=True)
class PredictorConfig:
    """How the robot side opens its model (daemon config section ``predictor``)."""

    model_path: str  # the exported ONNX file (models/vtgrasp-default.onnx ships with the repo)
    intra_op_threads: int = 1  # onnxruntime threads for one inference; 1 leaves the other cores to the control loops
    warmup_runs: int = 2  # inferences run at load time so the first real candidate does not pay allocation costs
    max_batch: int = 256  # larger batches are scored in chunks of this size to bound memory

    def __post_init__(self) -> None:
        if not self.model_path:
            raise ConfigError("model_path", "is required")
        check_positive("intra_op_threads", self.intra_op_threads)
        check_positive("warmup_runs", self.warmup_runs, allow_zero=True)
        check_positive("max_batch", self.max_batch)


@dataclass(frozen=True)
class PredictionBatch:
    """Scores of one batch: probabilities in [0, 1], one per candidate."""

    grasp_success: NDArray[np.float32]
    task_success: NDArray[np.float32] | None

    def __len__(self) -> int:
        return int(self.grasp_success.shape[0])


def _ort_errors() -> tuple[type[BaseException], ...]:
    from onnxruntime.capi import onnxruntime_pybind11_state as state

    names = ("Fail", "InvalidArgument", "NoSuchFile", "NoModel", "InvalidProtobuf", "InvalidGraph", "NotImplemented",
             "RuntimeException", "ModelLoaded", "EPFail", "NotFound", "EngineError")
    return (RuntimeError, *(getattr(state, n) for n in names if isinstance(getattr(state, n, None), type)))


class GraspPredictor:
    """An opened, validated, warmed-up ONNX grasp-success model. Thread-safe for concurrent ``predict`` calls
    (onnxruntime sessions are)."""

    def __init__(
        self,
        model_path: str | Path,
        *,
        encoder_config: Mapping[str, Any] | _HasToDict | None = None,
        input_shape: tuple[int, int, int] | None = None,
        intra_op_threads: int = 1,
        warmup_runs: int = 2,
        max_batch: int = 256,
        max_file_bytes: int = MAX_MODEL_FILE_BYTES,
    ) -> None:
        """Open ``model_path`` (refused above ``max_file_bytes``). ``encoder_config`` (the runtime's EncoderConfig or its
        dict) must equal the model's; pass
        ``input_shape`` (the encoder's ``(C, H, W)``) to check that too. Without ``encoder_config`` no encoder check is done
        (offline tools that take the model's own config); the robot side always passes it."""
        import onnxruntime as ort

        self.path = Path(model_path)
        self.max_batch = int(max_batch)
        # the run options of the inferences in flight: cancel() sets their terminate flag, which onnxruntime checks
        # between nodes (also inside a Loop's body), so even a model that loops for minutes stops at once
        self._runs: set[Any] = set()
        self._runs_lock = threading.Lock()
        self._cancelled = False
        data = _read_model_bytes(self.path, int(max_file_bytes))
        self.metadata = parse_metadata(data, source=str(self.path))
        try:
            digest = graph_sha256(data)
        except ValueError as exc:
            raise ModelFileError(f"{self.path} is not a complete ONNX file ({exc})", hint="re-export the model") from exc
        if self.metadata["graph_sha256"] != digest:  # required by validate_metadata
            raise ModelFileError(
                f"{self.path}: the graph does not match the checksum recorded at export (file corrupt or edited)",
                hint="re-export or re-download the model",
            )
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(intra_op_threads)
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self.session = ort.InferenceSession(data, sess_options=options, providers=["CPUExecutionProvider"])
        except _ort_errors() as exc:
            raise ModelFileError(f"onnxruntime cannot load {self.path}: {exc}", hint="the file is corrupt: re-export it") from exc
        self._check_graph()
        if encoder_config is not None:  # the caller's encoder must be the one the model was trained with
            diffs = encoder_config_differences(self.metadata.get("encoder_config"), encoder_config)
            if diffs:
                field = diffs[0].split(":", 1)[0]
                raise ModelMismatchError(
                    f"encoder_config.{field}" if not field.startswith("encoder_config") else field,
                    f"model {self.path.name} was trained with a different encoder config: " + "; ".join(diffs),
                    differences=diffs,
                    hint="use the model's encoder config (see its metadata) or a model trained for this one",
                )
        if input_shape is not None and tuple(input_shape) != self.input_shape:
            raise ModelMismatchError(
                "input_shape", f"model {self.path.name} takes {self.input_shape}, the encoder builds {tuple(input_shape)}"
            )
        for _ in range(int(warmup_runs)):
            self.predict(np.zeros((1, *self.input_shape), dtype=np.float32))
        log.info("%s: loaded, input %s, outputs %s", self, self.input_shape, self.output_names)

    @classmethod
    def from_config(
        cls, config: PredictorConfig, *, encoder_config: Mapping[str, Any] | _HasToDict | None = None,
        input_shape: tuple[int, int, int] | None = None,
    ) -> GraspPredictor:
        return cls(config.model_path, encoder_config=encoder_config, input_shape=input_shape,
                   intra_op_threads=config.intra_op_threads, warmup_runs=config.warmup_runs, max_batch=config.max_batch)

    def _check_graph(self) -> None:
        meta_in = self.metadata["inputs"]
        meta_out = [o["name"] for o in self.metadata["outputs"]]
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(meta_in) != 1 or inputs[0].name != meta_in[0]["name"]:
            raise ModelMetadataError(f"{self.path}: graph inputs {[i.name for i in inputs]} do not match the metadata {meta_in}")
        shape = list(meta_in[0]["shape"])
        if len(shape) != 4 or not all(isinstance(s, int) and s > 0 for s in shape[1:]):
            raise ModelMetadataError(f"{self.path}: metadata input shape {shape} is not (batch, C, H, W)")
        graph_shape = list(inputs[0].shape)
        if len(graph_shape) != 4 or [int(s) if isinstance(s, int) else None for s in graph_shape[1:]] != shape[1:]:
            raise ModelMetadataError(f"{self.path}: graph input shape {graph_shape} does not match the metadata {shape}")
        self.input_name: str = inputs[0].name
        self.input_shape: tuple[int, int, int] = (int(shape[1]), int(shape[2]), int(shape[3]))
        self.output_names: list[str] = [o.name for o in self.session.get_outputs()]
        if self.output_names != meta_out or self.output_names[:1] != ["grasp_success"]:
            raise ModelMetadataError(f"{self.path}: graph outputs {self.output_names} do not match the metadata {meta_out}")

    def __str__(self) -> str:
        return f"GraspPredictor({self.path.name})"

    @property
    def has_task_head(self) -> bool:
        return "task_success" in self.output_names

    @property
    def encoder_config(self) -> dict[str, Any] | None:
        cfg = self.metadata.get("encoder_config")
        return dict(cfg) if cfg is not None else None

    @property
    def channel_names(self) -> list[str]:
        return list(self.metadata.get("channel_names", []))

    @property
    def threshold(self) -> float:
        return float(self.metadata.get("threshold", 0.5))

    def _validate(self, x: Any) -> NDArray[np.float32]:
        if not isinstance(x, np.ndarray):
            raise InputShapeError(f"input must be a numpy array, got {type(x).__name__}", device=str(self))
        if x.ndim == 3:
            x = x[None]
        if x.ndim != 4 or tuple(x.shape[1:]) != self.input_shape:
            raise InputShapeError(
                f"input must have shape (B, {', '.join(map(str, self.input_shape))}) or {self.input_shape}, got {tuple(x.shape)}",
                device=str(self),
                hint="build inputs with the encoder config stored in the model",
            )
        if x.dtype != np.float32:
            if not np.issubdtype(x.dtype, np.floating):
                raise InputShapeError(f"input must be float32, got {x.dtype}", device=str(self))
            x = x.astype(np.float32)
        # min and max propagate NaN and show inf: a third of the cost of np.isfinite(x).all() on a 24 MB batch
        if x.size and not (math.isfinite(float(x.min())) and math.isfinite(float(x.max()))):
            raise InputShapeError("input holds NaN or inf values", device=str(self), hint="check the encoder's inputs")
        return np.ascontiguousarray(x)

    def cancel(self) -> None:
        """Stop every inference in flight and refuse later ones (:class:`InferenceCancelled`); for a shutdown."""
        with self._runs_lock:
            self._cancelled = True
            for run in self._runs:
                run.terminate = True

    def _run(self, chunk: NDArray[np.float32]) -> list[Any]:
        import onnxruntime as ort

        run = ort.RunOptions()
        with self._runs_lock:
            if self._cancelled:
                raise InferenceCancelled("inference cancelled: the model is being shut down", device=str(self))
            self._runs.add(run)
        try:
            return list(self.session.run(self.output_names, {self.input_name: chunk}, run_options=run))
        except _ort_errors() as exc:
            if run.terminate:
                raise InferenceCancelled("inference cancelled: the model is being shut down", device=str(self)) from exc
            raise PredictorError(f"inference failed on a batch of {chunk.shape}: {exc}", device=str(self)) from exc
        finally:
            with self._runs_lock:
                self._runs.discard(run)

    def predict(self, x: NDArray[np.floating[Any]]) -> PredictionBatch:
        """Scores of a batch ``(B, C, H, W)`` (or one ``(C, H, W)`` input); B may be 0."""
        batch = self._validate(x)
        if batch.shape[0] == 0:
            empty = np.zeros(0, dtype=np.float32)
            return PredictionBatch(empty, empty.copy() if self.has_task_head else None)
        parts: list[list[NDArray[np.float32]]] = []
        for start in range(0, batch.shape[0], self.max_batch):
            outs = self._run(batch[start : start + self.max_batch])
            parts.append([np.asarray(o, dtype=np.float32).reshape(-1) for o in outs])
        grasp = np.concatenate([p[0] for p in parts])
        task = np.concatenate([p[1] for p in parts]) if self.has_task_head else None
        return PredictionBatch(grasp, task)

    def score(self, x: NDArray[np.floating[Any]]) -> NDArray[np.float32]:
        """Grasp-success probabilities only, ``(B,)``."""
        return self.predict(x).grasp_success


def check_model_fits(
    model: GraspPredictor | Mapping[str, Any],
    encoder_config: Mapping[str, Any] | _HasToDict | None = None,
    *,
    task_map_available: bool,
) -> Any:
    """The one check that a model can run here; returns the :class:`~perception.encoder.EncoderConfig` to build its inputs.

    ``model`` is an opened :class:`GraspPredictor` or a model's metadata (:func:`read_metadata`). ``encoder_config`` is
    the runtime's encoder config (an EncoderConfig or its dict); None takes the model's own (the daemon builds the inputs
    from what the model carries). ``task_map_available``: the runtime can feed a task heat map (sim ground truth, a learned
    task-map model). Raises :class:`ModelMismatchError` (a ConfigError and a PredictorError) naming the field:
    ``encoder_config`` (the model records none, or one this encoder cannot build), ``encoder_config.<field>`` (it differs
    from the runtime's), ``input_shape`` (the graph takes another shape than the config builds) and
    :class:`TaskChannelUnavailableError` (field ``task_channel``: a task channel with no task map source)."""
    from perception.encoder import EncoderConfig, VisuotactileEncoder

    meta = model.metadata if isinstance(model, GraspPredictor) else model
    where = model.path.name if isinstance(model, GraspPredictor) else "the model"
    recorded = meta.get("encoder_config")
    if recorded is None:
        raise ModelMismatchError("encoder_config", f"{where} carries no encoder config in its metadata; it cannot run here",
                                 hint="re-export it with its encoder config (vtgrasp export does)")
    if encoder_config is None:
        try:
            config = EncoderConfig.from_dict(dict(recorded))
        except (ValueError, TypeError, KeyError) as exc:  # ConfigError is a ValueError
            raise ModelMismatchError("encoder_config", f"{where}'s encoder config is not valid for this encoder: {exc}") from exc
    else:
        diffs = encoder_config_differences(recorded, encoder_config)
        if diffs:
            field = diffs[0].split(":", 1)[0]
            raise ModelMismatchError(
                field if field.startswith("encoder_config") else f"encoder_config.{field}",
                f"{where} was trained with a different encoder config: " + "; ".join(diffs), differences=diffs,
                hint="use the model's encoder config (see its metadata) or a model trained for this one")
        config = encoder_config if isinstance(encoder_config, EncoderConfig) else EncoderConfig.from_dict(_plain(encoder_config))
    shape = tuple(int(d) for d in meta["inputs"][0]["shape"][1:])
    built = tuple(VisuotactileEncoder(config).input_shape)
    if built != shape:
        raise ModelMismatchError("input_shape", f"{where} takes {shape}, its encoder config builds {built}")
    if config.task_channel and not task_map_available:
        raise TaskChannelUnavailableError("task_channel", f"{where} has a task channel, but no task heat map source is "
                                          "available here", hint="use a model trained without the task channel, or "
                                          "configure a task map source (task_map.source)")
    return config
