"""Network inputs from grasp records, and the array container that training and evaluation share. No torch here.

The steps are those of the robot at decision time (:class:`policy.executor.AttemptExecutor`), applied to a stored attempt:

    gripper counts when closed + mode -> joint angles (perception.kinematics.counts_to_joint_angles)
    T_camera_wrist = inv(T_world_camera) @ T_world_wrist (the measured wrist pose when recorded, else the goal)
    -> taxel positions and normals in the camera frame (GripperKinematics.taxel_poses)
    -> VisuotactileEncoder(EncoderConfig).encode(depth frame, positions, normals, contact flags, task map, T_camera_wrist)

so a model trained on the dataset sees exactly what the daemon will compute on the robot. Joint angles come from the counts,
not from any simulator joint state, for the same reason.

Groups for the split by object (:func:`attempt_group`): the grasped object's id, taken from the attempt's ``meta``
(``object_id``, ``target_object_id`` or ``target_object``) or, when the observation holds a single object, that object. With
``group_by="family"`` its family (held-out object families); ``"scene"`` groups by scene id. An attempt whose target object
cannot be told falls back to its scene id (and is counted in ``source["group_fallbacks"]``).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError, VtgraspError
from hal.geometry import invert
from perception.encoder import EncoderConfig, VisuotactileEncoder
from perception.kinematics import GripperKinematics, counts_to_joint_angles
from policy.dataset import DatasetReader

if TYPE_CHECKING:
    from perception.encoder import VisuotactileEncoder
    from perception.kinematics import GripperKinematics
    from policy.dataset.records import Attempt, Observation
    from policy.selection import TaskMapSource

log = logging.getLogger(__name__)

GROUP_BY = ("object", "family", "scene")
TARGET_KEYS = ("object_id", "target_object_id", "target_object")


@dataclass(kw_only=True, eq=False)
class TrainingData:
    """Arrays for training and evaluation. ``task_y`` is NaN where a sample has no task label; ``tasks`` holds the task
    name of each sample ("" for none)."""

    X: NDArray[np.float32]
    y: NDArray[np.int64]
    groups: NDArray[Any]
    tasks: NDArray[Any] | None = None
    task_y: NDArray[np.float64] | None = None
    channel_names: tuple[str, ...] = ()
    encoder_config: Mapping[str, Any] | None = None
    source: Mapping[str, Any] = field(default_factory=dict)  # where the data came from (dataset path, id, counts), for metadata

    def __post_init__(self) -> None:
        self.X = np.asarray(self.X)
        if self.X.ndim != 4:
            raise ValueError(f"X must be (N, C, H, W), got shape {self.X.shape}")
        if self.X.dtype != np.float32:
            raise ValueError(f"X must be float32, got {self.X.dtype}")
        n = self.X.shape[0]
        y = np.asarray(self.y).reshape(-1)
        if y.shape != (n,) or (n and not np.all((y == 0) | (y == 1))):
            raise ValueError(f"y must be {n} labels in {{0, 1}}, got shape {y.shape}")
        self.y = y.astype(np.int64)
        self.groups = np.asarray(self.groups).reshape(-1)
        if self.groups.shape != (n,):
            raise ValueError(f"groups must have one id per sample ({n}), got {self.groups.shape}")
        if self.tasks is not None:
            self.tasks = np.asarray(["" if t is None else str(t) for t in self.tasks])
            if self.tasks.shape != (n,):
                raise ValueError(f"tasks must have one name per sample ({n}), got {self.tasks.shape}")
        if self.task_y is not None:
            self.task_y = np.asarray(self.task_y, dtype=np.float64).reshape(-1)
            if self.task_y.shape != (n,):
                raise ValueError(f"task_y must have one label per sample ({n}), got {self.task_y.shape}")
            lab = self.task_y[np.isfinite(self.task_y)]
            if not np.all((lab == 0) | (lab == 1)):
                raise ValueError("task_y must be 0, 1 or NaN (no label)")
        if self.channel_names and len(self.channel_names) != self.X.shape[1]:
            raise ValueError(f"{len(self.channel_names)} channel names for {self.X.shape[1]} channels")
        if n and not np.all(np.isfinite(self.X)):
            raise ValueError("X holds NaN or inf values")

    def __len__(self) -> int:
        return int(self.X.shape[0])

    @property
    def has_task_labels(self) -> bool:
        return self.task_y is not None and bool(np.any(np.isfinite(self.task_y)))

    def subset(self, idx: NDArray[np.int64]) -> TrainingData:
        return TrainingData(
            X=self.X[idx], y=self.y[idx], groups=self.groups[idx],
            tasks=None if self.tasks is None else self.tasks[idx],
            task_y=None if self.task_y is None else self.task_y[idx],
            channel_names=self.channel_names, encoder_config=self.encoder_config, source=self.source,
        )


def concat_training_data(a: TrainingData, b: TrainingData, *, source: Mapping[str, Any] | None = None) -> TrainingData:
    """The samples of ``a`` followed by those of ``b``, e.g. a training dataset and a dataset of held-out object families
    (``vtgrasp train --test-data``). Both must have the same channels and encoder config; ``source`` defaults to ``a``'s
    with ``b``'s under ``"test_data"``. Missing task names / labels become "" / NaN."""
    if tuple(a.channel_names) != tuple(b.channel_names) or a.X.shape[1:] != b.X.shape[1:]:
        raise ConfigError("data", f"cannot join inputs of channels {a.channel_names} {a.X.shape[1:]} and "
                                  f"{b.channel_names} {b.X.shape[1:]}")
    if dict(a.encoder_config or {}) != dict(b.encoder_config or {}):
        raise ConfigError("data", "cannot join inputs built with different encoder configs")

    def cat(x: NDArray[Any] | None, y: NDArray[Any] | None, fill: Any) -> NDArray[Any]:
        xx = np.full(len(a), fill, dtype=object if isinstance(fill, str) else np.float64) if x is None else x
        yy = np.full(len(b), fill, dtype=object if isinstance(fill, str) else np.float64) if y is None else y
        return np.concatenate([np.asarray(xx), np.asarray(yy)])

    return TrainingData(
        X=np.concatenate([a.X, b.X]), y=np.concatenate([a.y, b.y]),
        groups=np.concatenate([a.groups.astype(str), b.groups.astype(str)]),
        tasks=cat(a.tasks, b.tasks, ""), task_y=cat(a.task_y, b.task_y, math.nan),
        channel_names=a.channel_names, encoder_config=a.encoder_config,
        source=dict(source) if source is not None else {**a.source, "test_data": dict(b.source)},
    )


@dataclass(frozen=True)
class Split:
    train: NDArray[np.int64]
    val: NDArray[np.int64]
    test: NDArray[np.int64]
    train_groups: tuple[str, ...]
    val_groups: tuple[str, ...]
    test_groups: tuple[str, ...]

    def summary(self, y: NDArray[np.int64]) -> dict[str, Any]:
        def part(idx: NDArray[np.int64], groups: tuple[str, ...]) -> dict[str, Any]:
            return {"n": int(idx.size), "positives": int(y[idx].sum()), "groups": len(groups)}

        return {
            "rule": "by group: no group (object or family id) in more than one split",
            "train": part(self.train, self.train_groups),
            "val": part(self.val, self.val_groups),
            "test": {**part(self.test, self.test_groups), "group_ids": list(self.test_groups)},
        }


def split_by_group(
    groups: Sequence[Any] | NDArray[Any],
    *,
    val_fraction: float,
    test_fraction: float,
    seed: int,
    test_groups: Sequence[Any] | None = None,
) -> Split:
    """Split sample indices so that each group id is in exactly one of train / val / test.

    Groups are shuffled with ``seed`` and assigned to test until at least ``test_fraction`` of the samples are there (unless
    ``test_groups`` names them explicitly, e.g. held-out object families), then to validation for ``val_fraction``, the rest
    to training. Needs at least 2 groups (3 with a test split); each split gets at least one group.
    """
    g = np.asarray([str(x) for x in np.asarray(groups).reshape(-1)])
    n = g.size
    unique = sorted(set(g.tolist()))
    need = 3 if (test_fraction > 0 or test_groups) else 2
    if len(unique) < need:
        raise ConfigError("groups", f"a split by object needs at least {need} distinct groups, got {len(unique)}",
                          hint="collect grasps on more objects")
    rng = np.random.default_rng(seed)
    order = [unique[i] for i in rng.permutation(len(unique))]
    counts = {u: int(c) for u, c in zip(*np.unique(g, return_counts=True), strict=True)}
    test: list[str] = []
    if test_groups is not None:
        test = sorted({str(t) for t in test_groups})
        missing = [t for t in test if t not in counts]
        if missing:
            raise ConfigError("test_groups", f"not in the data: {missing[:5]}")
        order = [u for u in order if u not in set(test)]
    elif test_fraction > 0:
        while order and (not test or sum(counts[t] for t in test) < test_fraction * n) and len(order) > 2:
            test.append(order.pop(0))
    val: list[str] = []
    while order and (not val or sum(counts[v] for v in val) < val_fraction * n) and len(order) > 1:
        val.append(order.pop(0))
    train = order
    if not train or not val:
        raise ConfigError("groups", f"too few groups ({len(unique)}) for train, validation and test splits")

    def idx(names: list[str]) -> NDArray[np.int64]:
        return np.flatnonzero(np.isin(g, np.asarray(names, dtype=g.dtype))).astype(np.int64) if names else np.zeros(0, np.int64)

    return Split(idx(train), idx(val), idx(test), tuple(sorted(train)), tuple(sorted(val)), tuple(sorted(test)))


def target_object(attempt: Attempt, observation: Observation) -> tuple[str | None, str | None]:
    """(object id, family) of the object the attempt grasped, or (None, None) when the records do not tell."""
    meta = dict(attempt.meta)
    oid = next((str(meta[k]) for k in TARGET_KEYS if meta.get(k) not in (None, "")), None)
    objects = {o.object_id: o for o in observation.objects}
    if oid is None and len(objects) == 1:
        oid = next(iter(objects))
    if oid is None:
        return None, None
    fam = objects[oid].family if oid in objects else meta.get("family") or meta.get("object_family")
    return oid, (str(fam) if fam else None)


def attempt_group(attempt: Attempt, observation: Observation, group_by: str) -> tuple[str, bool]:
    """The split group of an attempt and whether it fell back to the scene id (see the module docstring)."""
    if group_by not in GROUP_BY:
        raise ConfigError("group_by", f"must be one of {list(GROUP_BY)}, got {group_by!r}")
    scene = f"scene:{observation.scene_id}"
    if group_by == "scene":
        return scene, False
    oid, fam = target_object(attempt, observation)
    key = oid if group_by == "object" else fam
    return (f"{group_by}:{key}", False) if key else (scene, True)


def taxels_in_camera(
    kinematics: GripperKinematics, attempt: Attempt, T_world_camera: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(positions (N, 3), normals (N, 3), T_camera_wrist) of the attempt's taxels when closed, as the executor computes them."""

    status = attempt.status_after
    q = counts_to_joint_angles(status.counts(), status.mode)
    T_world_wrist = attempt.T_world_wrist_actual if attempt.T_world_wrist_actual is not None else attempt.T_world_wrist
    T_camera_wrist = invert(np.asarray(T_world_camera, dtype=np.float64)) @ T_world_wrist
    pos, nrm = kinematics.taxel_poses(q, T_camera_wrist)
    return pos[0], nrm[0], T_camera_wrist


class SkipAttempt(Exception):
    """This attempt cannot be encoded with this config (reason in the message); callers count it and go on."""


@functools.lru_cache(maxsize=8)
def _kinematics_of_layout(layout_id: str) -> GripperKinematics:
    from hal.layout import find_layout

    return GripperKinematics(layout=find_layout(layout_id))


def kinematics_for(attempt: Attempt, kinematics: GripperKinematics | None = None) -> GripperKinematics:
    """The kinematics of the taxel layout the attempt was recorded with: ``kinematics`` when its layout is that one, else
    the shipped layout with the attempt's ``layout_id`` (old datasets keep their layout when the default changes).
    Raises :class:`SkipAttempt` when no shipped layout has that id."""
    layout_id = attempt.tactile.layout_id
    if kinematics is not None and kinematics.layout.layout_id == layout_id:
        return kinematics
    try:
        return _kinematics_of_layout(layout_id)
    except ConfigError as exc:
        raise SkipAttempt(f"taxel layout {layout_id!r} is not a shipped layout ({exc})") from exc


def task_map_source_name(task_maps: TaskMapSource | None) -> str:
    """How a task channel was filled, for a model's provenance: ``ground_truth`` (the maps stored with each observation) or
    the source's own description (a task-map model's file name and SHA-256)."""
    if task_maps is None:
        return "ground_truth"
    describe = getattr(task_maps, "describe", None)
    return str(describe()) if callable(describe) else str(task_maps)


def encode_attempt(
    encoder: VisuotactileEncoder, kinematics: GripperKinematics, attempt: Attempt, observation: Observation,
    *, task: str | None = None, task_maps: TaskMapSource | None = None,
) -> NDArray[np.float32]:
    """The (C, H, W) network input of one stored attempt. ``task`` overrides the attempt's own task for the task channel.
    ``task_maps`` (e.g. :class:`policy.taskmap.OnnxTaskMapSource`) draws the task channel from that source on the stored
    depth frame, as the robot does, instead of from the ground-truth map stored with the observation.
    Raises :class:`SkipAttempt` when the attempt cannot be encoded (layout differs, task channel without a task map)."""
    kinematics = kinematics_for(attempt, kinematics)
    task_map = None
    if encoder.config.task_channel:
        name = task or attempt.labels.task
        if not name:
            raise SkipAttempt("the encoder has a task channel but the attempt has no task")
        if task_maps is not None:
            task_map = task_maps.task_map(observation.frame, name)
            if task_map is None:
                raise SkipAttempt(f"the task-map source gave no map for {name!r}")
        elif name not in observation.heatmaps:
            raise SkipAttempt(f"no task heat map for {name!r} in the observation")
        else:
            task_map = observation.heatmaps[name]
    frame = observation.frame
    pos, nrm, T_cw = taxels_in_camera(kinematics, attempt, frame.T_world_camera)
    return encoder.encode(frame, pos, nrm, attempt.tactile.contact, task_map=task_map, T_camera_wrist=T_cw,
                          pressure_kpa=attempt.tactile.delta_kpa)


def load_training_data(
    dataset_dir: str | Path,
    encoder_config: Any,
    *,
    group_by: str = "object",
    task: str | None = None,
    max_attempts: int | None = None,
    kinematics: GripperKinematics | None = None,
    progress: Callable[[int, int], None] | None = None,
    task_maps: TaskMapSource | None = None,
) -> TrainingData:
    """Encode every labelled attempt of the dataset at ``dataset_dir`` with ``encoder_config`` (an EncoderConfig or its dict).

    ``task`` keeps only attempts aimed at that task. With a task channel, ``task_maps`` (a task-map model's source) fills it
    from each stored depth frame instead of the stored ground-truth maps (``source["task_maps"]`` says which). Attempts
    that cannot be encoded are skipped and counted by reason in ``source["skipped"]``; corrupt records are skipped by the
    reader and counted in ``source["corrupt"]``. ``progress`` is called with (done, total) every 256 attempts.
    """

    cfg = encoder_config if isinstance(encoder_config, EncoderConfig) else EncoderConfig.from_dict(dict(encoder_config))
    encoder = VisuotactileEncoder(cfg)
    kin = kinematics if kinematics is not None else GripperKinematics()
    if group_by not in GROUP_BY:
        raise ConfigError("group_by", f"must be one of {list(GROUP_BY)}, got {group_by!r}")
    xs: list[NDArray[np.float32]] = []
    ys: list[int] = []
    groups: list[str] = []
    tasks: list[str] = []
    task_ys: list[float] = []
    skipped: dict[str, int] = {}
    fallbacks = 0
    with DatasetReader(dataset_dir) as reader:
        info = reader.info()
        ids = reader.attempt_ids(labelled_only=True, task=task)
        if max_attempts is not None:
            ids = ids[:max_attempts]
        for done, attempt in enumerate(reader.attempts(ids=ids), start=1):
            if progress is not None and done % 256 == 0:
                progress(done, len(ids))
            if attempt.labels.grasp_success is None:
                continue
            try:
                obs = reader.observation(attempt.observation_id)
                x = encode_attempt(encoder, kin, attempt, obs, task_maps=task_maps)
            except SkipAttempt as exc:
                reason = str(exc)
                skipped[reason] = skipped.get(reason, 0) + 1
                continue
            except (VtgraspError, ValueError, KeyError) as exc:  # a record the encoder refuses: counted, never fatal
                reason = f"{type(exc).__name__}: {exc}"
                skipped[reason] = skipped.get(reason, 0) + 1
                log.debug("attempt %s skipped: %s", attempt.id, exc)
                continue
            group, fell_back = attempt_group(attempt, obs, group_by)
            fallbacks += int(fell_back)
            xs.append(x)
            ys.append(int(attempt.labels.grasp_success))
            groups.append(group)
            tasks.append(attempt.labels.task or "")
            ts = attempt.labels.task_success
            task_ys.append(math.nan if ts is None else float(ts))
        corrupt = len(reader.skipped)
    if not xs:
        raise ConfigError("data", f"no attempt of {dataset_dir} could be encoded (skipped: {skipped or 'no labelled attempts'})")
    if fallbacks:
        log.warning("%d attempts had no known target object: grouped by scene instead", fallbacks)
    source = {
        "kind": "dataset",
        "path": str(dataset_dir),
        "dataset_uid": info.dataset_uid,
        "schema_version": info.schema_version,
        "attempts_read": len(ids),
        "used": len(xs),
        "skipped": skipped,
        "corrupt": corrupt,
        "group_by": group_by,
        "group_fallbacks": fallbacks,
        "task_filter": task,
        "task_maps": task_map_source_name(task_maps) if cfg.task_channel else None,
    }
    return TrainingData(
        X=np.stack(xs), y=np.asarray(ys, dtype=np.int64), groups=np.asarray(groups), tasks=np.asarray(tasks),
        task_y=np.asarray(task_ys, dtype=np.float64), channel_names=tuple(encoder.channel_names), encoder_config=cfg.to_dict(),
        source=source,
    )
