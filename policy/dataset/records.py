"""Typed records of the grasp dataset: what the writer takes and what the reader gives back.

Everything is raw sensor data in the HAL's typed values (:mod:`hal.types`), never rendered channels, so every tactile or
visual representation can be rebuilt from the records. Units and frames follow the HAL: SI units in names, 4x4 poses
``T_a_b`` (metres), gripper positions as 0..255 counts, HAL timestamps ``timestamp_s`` (monotonic or simulated seconds) beside
``wall_time_s`` (Unix time, for the logs of a real robot).

The records a reader returns (:class:`ObservationRecord`, :class:`AttemptRecord`, :class:`LabelRecord`) are subclasses of the
records a writer takes, so a record read from one dataset can be written into another as it is.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from importlib import metadata
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.geometry import as_pose
from hal.types import DepthFrame, GripperCommand, GripperStatus, TactileFrame
from policy.dataset.errors import InvalidRecordError

SOURCES = ("sim", "real")


def software_version() -> str:
    """``vtgrasp <version>`` of the installed package, the default ``software_version`` of every record."""
    try:
        return f"vtgrasp {metadata.version('vtgrasp')}"
    except metadata.PackageNotFoundError:
        # running from a source tree that was never pip-installed: still record something that says so
        return "vtgrasp (not installed)"


class LabelSource(str, Enum):
    """Who decided a label."""

    SIM_ORACLE = "sim_oracle"  # the simulator's ground truth (object still held after the lift; task parts touched)
    GRIPPER_DETECTION = "gripper_detection"  # the gripper's own object detection after the lift (real robot, automatic)
    HUMAN = "human"  # a person, e.g. through `vtgrasp dataset relabel`
    UNLABELLED = "unlabelled"  # recorded before any label was known; every label value is None


def _pose(value: Any, name: str) -> NDArray[np.float64]:
    try:
        return as_pose(value, name=name)
    except ConfigError as exc:
        raise InvalidRecordError(name, str(exc).split(": ", 1)[-1]) from exc


def _opt_bool(value: Any, name: str) -> bool | None:
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise InvalidRecordError(name, f"must be True, False or None, got {value!r}")


def _finite_or_none(value: Any, name: str) -> float | None:
    if value is None:
        return None
    try:
        f = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidRecordError(name, f"must be a number or None, got {value!r}") from exc
    if not math.isfinite(f):
        raise InvalidRecordError(name, f"must be finite, got {value!r}")
    return f


@dataclass(frozen=True, kw_only=True)
class Labels:
    """The labels of one attempt. ``None`` means unknown (e.g. task success on the robot before a person looked)."""

    grasp_success: bool | None
    source: LabelSource
    task: str | None = None  # the task the grasp was aimed at: "carry", "pour", "handover", "open", ...
    task_success: bool | None = None  # success for ``task``
    task_success_all: Mapping[str, bool] = field(default_factory=dict)  # every task the oracle evaluated -> success
    note: str = ""  # free text (who relabelled and why)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "source", LabelSource(self.source))
        except ValueError as exc:
            raise InvalidRecordError(
                "labels.source", f"must be one of {[s.value for s in LabelSource]}, got {self.source!r}"
            ) from exc
        object.__setattr__(self, "grasp_success", _opt_bool(self.grasp_success, "labels.grasp_success"))
        object.__setattr__(self, "task_success", _opt_bool(self.task_success, "labels.task_success"))
        if self.task is not None and (not isinstance(self.task, str) or not self.task):
            raise InvalidRecordError("labels.task", f"must be a non-empty string or None, got {self.task!r}")
        if self.task_success is not None and self.task is None:
            raise InvalidRecordError("labels.task_success", "a task success needs the task it refers to")
        all_tasks = {}
        for k, v in dict(self.task_success_all).items():
            if not isinstance(k, str) or not k or not isinstance(v, (bool, np.bool_)):
                raise InvalidRecordError("labels.task_success_all", f"must map task names to bools, got {k!r}: {v!r}")
            all_tasks[k] = bool(v)
        object.__setattr__(self, "task_success_all", all_tasks)
        if self.source == LabelSource.UNLABELLED and (
            self.grasp_success is not None or self.task_success is not None or all_tasks
        ):
            raise InvalidRecordError("labels.source", "'unlabelled' labels must carry no label values")

    @classmethod
    def unlabelled(cls, *, task: str | None = None) -> Labels:
        return cls(grasp_success=None, source=LabelSource.UNLABELLED, task=task)


@dataclass(frozen=True, kw_only=True)
class LabelRecord(Labels):
    """One stored label row; an attempt's current labels are its newest row, older rows are its relabelling history."""

    id: int
    attempt_id: int
    wall_time_s: float


@dataclass(frozen=True, kw_only=True)
class Prediction:
    """What a model predicted for the attempt before it was executed (when a model chose it)."""

    model_version: str
    grasp_success_prob: float
    task_success_prob: float | None = None
    outputs: Mapping[str, float] = field(default_factory=dict)  # any further named outputs of the model

    def __post_init__(self) -> None:
        if not isinstance(self.model_version, str) or not self.model_version:
            raise InvalidRecordError("prediction.model_version", "must be a non-empty string")
        for name in ("grasp_success_prob", "task_success_prob"):
            v = _finite_or_none(getattr(self, name), f"prediction.{name}")
            if v is not None and not 0.0 <= v <= 1.0:
                raise InvalidRecordError(f"prediction.{name}", f"must be a probability in [0, 1], got {v}")
            object.__setattr__(self, name, v)
        if self.grasp_success_prob is None:
            raise InvalidRecordError("prediction.grasp_success_prob", "is required")
        outs = {}
        for k, v in dict(self.outputs).items():
            f = _finite_or_none(v, f"prediction.outputs.{k}")
            if f is None:
                raise InvalidRecordError(f"prediction.outputs.{k}", "must be a number")
            outs[str(k)] = f
        object.__setattr__(self, "outputs", outs)


@dataclass(frozen=True, kw_only=True, eq=False)
class ObjectInfo:
    """One object in a scene (sim ground truth; on the robot only when known)."""

    object_id: str
    family: str  # procedural family, e.g. "mug", "bottle", "box"
    T_world_object: NDArray[np.float64]
    meta: Mapping[str, Any] = field(default_factory=dict)  # JSON-safe: scale, mass, mesh seed, task-part names, ...

    def __post_init__(self) -> None:
        for name in ("object_id", "family"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise InvalidRecordError(f"object.{name}", "must be a non-empty string")
        object.__setattr__(self, "T_world_object", _pose(self.T_world_object, "object.T_world_object"))
        object.__setattr__(self, "meta", dict(self.meta))


@dataclass(frozen=True, kw_only=True, eq=False)
class Observation:
    """One depth (and RGB) frame of a scene with its camera, plus sim ground truth when there is some."""

    frame: DepthFrame  # depth_m, valid, rgb, intrinsics (K, dist, size), T_world_camera, seq, timestamp_s
    scene_id: str
    source: str = "sim"  # "sim" or "real"
    heatmaps: Mapping[str, NDArray[np.float32]] = field(default_factory=dict)  # task -> HxW ground-truth task map
    objects: tuple[ObjectInfo, ...] = ()
    seed: int | None = None  # the scene's random seed (sim)
    meta: Mapping[str, Any] = field(default_factory=dict)  # JSON-safe extras (camera serial, table height, ...)
    wall_time_s: float = field(default_factory=time.time)
    software_version: str = ""  # "" = the writer's software_version()

    def __post_init__(self) -> None:
        if not isinstance(self.frame, DepthFrame):
            raise InvalidRecordError("observation.frame", f"must be a hal.types.DepthFrame, got {type(self.frame).__name__}")
        if not isinstance(self.scene_id, str) or not self.scene_id:
            raise InvalidRecordError("observation.scene_id", "must be a non-empty string")
        if self.source not in SOURCES:
            raise InvalidRecordError("observation.source", f"must be one of {list(SOURCES)}, got {self.source!r}")
        shape = self.frame.depth_m.shape
        maps = {}
        for task, m in dict(self.heatmaps).items():
            a = np.asarray(m, dtype=np.float32)
            if a.shape != shape:
                raise InvalidRecordError(f"observation.heatmaps.{task}", f"must have the depth shape {shape}, got {a.shape}")
            maps[str(task)] = a
        object.__setattr__(self, "heatmaps", maps)
        object.__setattr__(self, "objects", tuple(self.objects))
        for o in self.objects:
            if not isinstance(o, ObjectInfo):
                raise InvalidRecordError("observation.objects", f"must hold ObjectInfo values, got {type(o).__name__}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer))):
            raise InvalidRecordError("observation.seed", f"must be an int or None, got {self.seed!r}")
        object.__setattr__(self, "meta", dict(self.meta))


@dataclass(frozen=True, kw_only=True, eq=False)
class ObservationRecord(Observation):
    id: int  # local row id in this dataset (changes when shards merge)
    uid: str  # stable id, unique across shards


@dataclass(frozen=True, kw_only=True, eq=False)
class Attempt:
    """One grasp attempt: where the wrist went, what the gripper was told and reported, what the taxels felt, the labels."""

    observation_id: int  # the observation the grasp was planned on (writer's add_observation() id)
    T_world_wrist: NDArray[np.float64]  # the goal wrist pose the planner gave
    command: GripperCommand  # the closing command actually sent (after clipping)
    status_before: GripperStatus  # gripper status just before closing
    status_after: GripperStatus  # gripper status when closed (before the lift): gives the counts
    tactile: TactileFrame  # the taxel frame read when closed (raw counts, kPa, contact mask, layout id)
    joint_positions_rad: NDArray[np.float64]  # finger joint angles when closed (3F: 11 = 3 x 3 phalanges + 2 palm joints)
    labels: Labels
    joint_names: tuple[str, ...] = ()  # names of joint_positions_rad's entries (URDF joint names), when known
    T_world_wrist_actual: NDArray[np.float64] | None = None  # measured wrist pose when closed, when known
    planner_score: float | None = None
    prediction: Prediction | None = None
    encoder_config: Mapping[str, Any] | None = None  # the encoder config (JSON dict) used for the prediction, if any
    meta: Mapping[str, Any] = field(default_factory=dict)  # JSON-safe: candidate rank, "good"/"poor" pick, planner name, ...
    wall_time_s: float = field(default_factory=time.time)
    software_version: str = ""  # "" = the writer's software_version()

    def __post_init__(self) -> None:
        if isinstance(self.observation_id, bool) or not isinstance(self.observation_id, (int, np.integer)):
            raise InvalidRecordError("attempt.observation_id", f"must be an int, got {self.observation_id!r}")
        object.__setattr__(self, "T_world_wrist", _pose(self.T_world_wrist, "attempt.T_world_wrist"))
        if self.T_world_wrist_actual is not None:
            object.__setattr__(self, "T_world_wrist_actual", _pose(self.T_world_wrist_actual, "attempt.T_world_wrist_actual"))
        for name, tp in (
            ("command", GripperCommand),
            ("status_before", GripperStatus),
            ("status_after", GripperStatus),
            ("tactile", TactileFrame),
            ("labels", Labels),
        ):
            if not isinstance(getattr(self, name), tp):
                raise InvalidRecordError(f"attempt.{name}", f"must be a {tp.__name__}, got {type(getattr(self, name)).__name__}")
        if self.prediction is not None and not isinstance(self.prediction, Prediction):
            raise InvalidRecordError("attempt.prediction", f"must be a Prediction or None, got {type(self.prediction).__name__}")
        if not isinstance(self.tactile.layout_id, str) or not self.tactile.layout_id:
            raise InvalidRecordError("attempt.tactile.layout_id", "must name the taxel layout")
        q = np.array(self.joint_positions_rad, dtype=np.float64)
        if q.ndim != 1 or not np.all(np.isfinite(q)):
            raise InvalidRecordError("attempt.joint_positions_rad", f"must be a finite 1-D array, got shape {q.shape}")
        object.__setattr__(self, "joint_positions_rad", q)
        names = tuple(self.joint_names)
        if names and len(names) != len(q):
            raise InvalidRecordError("attempt.joint_names", f"{len(names)} names for {len(q)} joint positions")
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "planner_score", _finite_or_none(self.planner_score, "attempt.planner_score"))
        if self.encoder_config is not None:
            object.__setattr__(self, "encoder_config", dict(self.encoder_config))
        object.__setattr__(self, "meta", dict(self.meta))

    @property
    def counts(self) -> tuple[int, int, int, int]:
        """Gripper counts (A, B, C, S) when closed, from ``status_after``."""
        return self.status_after.counts()


@dataclass(frozen=True, kw_only=True, eq=False)
class AttemptRecord(Attempt):
    id: int  # local row id in this dataset (changes when shards merge)
    uid: str  # stable id, unique across shards
    scene_id: str
    observation_uid: str
    encoder_config_hash: str | None = None


@dataclass(frozen=True, kw_only=True)
class SceneRecord:
    """A scene's collection status: ``complete`` scenes are never collected again (resume, merge)."""

    scene_id: str
    status: str  # "complete" or "failed"
    seed: int | None
    n_observations: int
    n_attempts: int
    detail: str
    wall_time_s: float
