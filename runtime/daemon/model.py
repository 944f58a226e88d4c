"""The daemon's model slot: the model in use, the one before the last swap (the fallback), and the loads in progress.

A swap (PUT /model) loads and validates the new file first (:func:`load_model`: size, checksum, every metadata field,
:func:`~policy.predictor.check_model_fits`), one load at a time and without holding the slot's lock, so the grasps, the
status and abort never wait for it; only a model that passed replaces the current one, which becomes the fallback. A
shutdown cancels the loads in flight (:meth:`ModelSlot.cancel_loads`: onnxruntime stops the warm-up inference).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hal.digest import file_sha256
from hal.errors import ConfigError, VtgraspError
from perception.encoder import VisuotactileEncoder
from policy.predictor import (
    MAX_MODEL_FILE_BYTES,
    GraspPredictor,
    InferenceCancelled,
    InputShapeError,
    PredictorError,
    check_model_fits,
)
from policy.selection import ModelScorer
from runtime.daemon.config import DaemonConfig
from runtime.daemon.errors import Forbidden, ModelNotFound, ModelRejected, NotReady, for_log

log = logging.getLogger(__name__)


@dataclass
class LoadedModel:
    """An opened, validated model with the encoder its metadata asks for."""

    path: Path
    sha256: str
    predictor: GraspPredictor
    scorer: ModelScorer
    loaded_wall_s: float

    @property
    def version(self) -> str:
        return f"{self.path.name}@{self.sha256[:12]}"

    def info(self) -> dict[str, Any]:
        meta = self.predictor.metadata
        training = meta.get("training") or {}
        return {
            "path": str(self.path), "sha256": self.sha256, "version": self.version, "loaded_wall_s": self.loaded_wall_s,
            "format_version": meta.get("format_version"), "created_utc": meta.get("created_utc"),
            "threshold": float(self.predictor.threshold), "has_task_head": bool(self.predictor.has_task_head),
            "input_shape": list(self.predictor.input_shape), "channel_names": list(self.predictor.channel_names),
            "encoder_config": self.scorer.encoder.config.to_dict(),
            "training": {k: training[k] for k in ("n_train", "n_val", "n_test", "best_epoch", "test_metrics", "source")
                         if k in training},
            "lineage": [{k: v for k, v in e.items() if isinstance(v, (str, int, float, bool))} for e in meta.get("lineage", [])],
        }


def check_model_file(path: str | Path, *, field: str = "model.path",
                     hint: str = "export one with policy/training/export.py (the shipped default needs collected sim data), "
                                 "or pass --model") -> Path:
    """The model path, or ConfigError (``field``) when no file is there."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(field, f"no model file at {p}", hint=hint)
    return p


class ModelLoading:
    """One model load in progress, cancellable from another thread (a shutdown must not wait for a slow warm-up)."""

    def __init__(self, path: str = "") -> None:
        self.path = path  # shown in the status while the load runs (model_loading)
        self._lock = threading.Lock()
        self._cancelled = False
        self._predictor: GraspPredictor | None = None

    @property
    def cancelled(self) -> bool:
        return self._cancelled

    def opened(self, predictor: GraspPredictor) -> None:
        with self._lock:
            self._predictor = predictor
            if self._cancelled:
                predictor.cancel()

    def cancel(self) -> None:
        with self._lock:
            self._cancelled = True
            if self._predictor is not None:
                self._predictor.cancel()  # stops a warm-up inference in flight (InferenceCancelled)


def load_model(path: str | Path, *, intra_op_threads: int = 1, warmup_runs: int = 2, task_maps_available: bool,
               max_file_bytes: int = MAX_MODEL_FILE_BYTES, loading: ModelLoading | None = None) -> LoadedModel:
    """Open and validate a model for this robot: a complete, checksummed vtgrasp ONNX file of at most ``max_file_bytes``
    whose metadata is valid and which fits this robot (:func:`~policy.predictor.check_model_fits`: its encoder config,
    input shape, task channel). Raises :class:`~hal.errors.ConfigError` (field ``model.path``) or a
    :class:`~policy.predictor.PredictorError` (:class:`~policy.predictor.InferenceCancelled` when ``loading`` is cancelled)."""
    p = check_model_file(path)
    pred = GraspPredictor(p, intra_op_threads=intra_op_threads, warmup_runs=0, max_file_bytes=max_file_bytes)
    if loading is not None:
        loading.opened(pred)
    encoder = VisuotactileEncoder(check_model_fits(pred, task_map_available=task_maps_available))
    scorer = ModelScorer(pred, encoder)
    for _ in range(int(warmup_runs)):
        pred.predict(np.zeros((1, *pred.input_shape), dtype=np.float32))
    return LoadedModel(path=p.resolve(), sha256=file_sha256(p), predictor=pred, scorer=scorer, loaded_wall_s=time.time())


def open_ranker(path: str | Path, *, intra_op_threads: int = 1, task_maps_available: bool) -> ModelScorer:
    """The depth-only ranking model of ``ranker.path`` (policy.selection.GraspSelector ``ranker``), opened and checked as
    :func:`load_model` does, and refused (ConfigError, field ``ranker.path``) when it reads taxel channels."""
    check_model_file(path, field="ranker.path", hint="export a depth-only model (vtgrasp train --representation none, "
                                                     "then vtgrasp export), or set ranker.path to null")
    scorer = load_model(path, intra_op_threads=intra_op_threads, warmup_runs=1, task_maps_available=task_maps_available).scorer
    if scorer.sees_touch:
        raise ConfigError("ranker.path", f"{Path(path).name} reads {scorer.encoder.config.representation!r} taxel channels, "
                                         "which exist only after a grasp closes",
                          hint="rank with a depth-only model (vtgrasp train --representation none)")
    return scorer


class ModelSlot:
    """See the module docstring. ``stopping`` says whether the daemon is shutting down (no swap then). Thread-safe."""

    def __init__(self, config: DaemonConfig, *, task_maps_available: bool, stopping: Callable[[], bool]) -> None:
        self.config = config
        self.task_maps_available = task_maps_available
        self._stopping = stopping
        m = config.model
        self._current = load_model(m.path, intra_op_threads=m.intra_op_threads, warmup_runs=m.warmup_runs,
                                   task_maps_available=task_maps_available, max_file_bytes=m.max_file_bytes)
        # the model in use before the last swap: `rollback` returns to it, and a swapped-in model whose inference
        # fails mid-grasp is replaced by it at once (a fine-tuned model that validates can still fail at run time)
        self._previous: LoadedModel | None = None
        self._lock = threading.Lock()
        self._swap_lock = threading.Lock()  # one load at a time
        self._loading: set[ModelLoading] = set()

    @property
    def current(self) -> LoadedModel:
        with self._lock:
            return self._current

    @property
    def previous(self) -> LoadedModel | None:
        with self._lock:
            return self._previous

    @property
    def loading_path(self) -> str | None:
        """The file a swap is loading right now, if any (the status shows it)."""
        with self._lock:
            return next((m.path for m in self._loading), None)

    def info(self) -> dict[str, Any]:
        with self._lock:
            current, previous = self._current, self._previous
        out = current.info()
        out["fallback"] = None if previous is None else {"path": str(previous.path), "version": previous.version}
        return out

    def rollback(self) -> dict[str, Any]:
        """Go back to the model in use before the last swap (the current one becomes the fallback)."""
        with self._lock:
            if self._previous is None:
                raise ModelNotFound(f"no previous model to fall back to; the current model ({self._current.version}) stays")
            self._current, self._previous = self._previous, self._current
            new, old = self._current, self._previous
        log.warning("model rolled back: %s -> %s", for_log(old.version), for_log(new.version))
        return self.info()

    def failed(self, model: LoadedModel, exc: BaseException) -> None:
        """``model``'s inference failed mid-grasp: fall back to the previous model, if there is one."""
        if not isinstance(exc, PredictorError) or isinstance(exc, InputShapeError | InferenceCancelled):
            return  # inputs are the encoder's business; a cancelled inference (shutdown) is no fault of the model
        with self._lock:
            if self._current is not model or self._previous is None:
                return
            self._current, self._previous = self._previous, model
            now = self._current
        log.error("model %s failed (%s): fell back to %s", for_log(model.version), for_log(exc), for_log(now.version))

    def cancel_loads(self) -> None:
        """Cancel every load in flight (a shutdown); each of them ends with NotReady."""
        with self._lock:
            loads = list(self._loading)
        for loading in loads:
            loading.cancel()

    def swap(self, path: str) -> dict[str, Any]:
        """Load and validate ``path``; on success it replaces the model for the next grasp, otherwise the current one
        stays and :class:`ModelRejected` (403 outside ``api.model_dir``, 404 no file, 422 refused) says why."""
        if self._stopping():
            raise NotReady("the daemon is shutting down; the current model stays")
        p = Path(path)
        allowed = self.config.api.model_dir
        try:
            if allowed is not None:
                root = Path(allowed).resolve()
                try:
                    p.resolve().relative_to(root)
                except ValueError:
                    raise Forbidden(f"models may only be loaded from {root}") from None
            exists = p.is_file()
        except (OSError, ValueError) as exc:  # e.g. a NUL byte in the path, a path too long
            raise ModelNotFound(f"no model file at {path!r}: {exc}") from exc
        if not exists:
            raise ModelNotFound(f"no model file at {path!r}; the current model ({self.current.version}) stays")
        m = self.config.model
        loading = ModelLoading(str(p))
        with self._swap_lock:
            with self._lock:  # checked under the lock cancel_loads takes: a load is either refused or cancelled
                if self._stopping():
                    raise NotReady("the daemon is shutting down; the current model stays")
                self._loading.add(loading)
            log.info("model %s: loading and warming up", for_log(p))
            try:
                new = load_model(p, intra_op_threads=m.intra_op_threads, warmup_runs=m.warmup_runs,
                                 task_maps_available=self.task_maps_available, max_file_bytes=m.max_file_bytes,
                                 loading=loading)
            except InferenceCancelled as exc:
                raise NotReady(f"the daemon is shutting down: the load of {p.name!r} was cancelled, the current model "
                               f"({self.current.version}) stays") from exc
            except (VtgraspError, OSError, ValueError) as exc:
                log.warning("model %s refused: %s", for_log(p), for_log(exc))
                raise ModelRejected(f"model refused, the current one ({self.current.version}) stays: {exc}") from exc
            finally:
                with self._lock:
                    self._loading.discard(loading)
            with self._lock:
                if self._stopping():
                    raise NotReady("the daemon is shutting down; the current model stays")
                old, self._current = self._current, new
                self._previous = old
        log.info("model swapped: %s -> %s (fallback)", for_log(new.version), for_log(old.version))
        return self.info()


__all__ = ["LoadedModel", "ModelLoading", "ModelSlot", "check_model_file", "load_model"]
