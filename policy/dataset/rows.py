"""Records <-> table rows (pure: no SQLite). Rows are tuples in the column order declared in :mod:`policy.dataset.schema`,
already normalised to what SQLite returns, so that their checksums match when read back.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import FaultInfo, FaultSeverity
from hal.types import (
    ActivationState,
    CameraIntrinsics,
    DepthFrame,
    FingerCommand,
    FingerStatus,
    GripperCommand,
    GripperMode,
    GripperStatus,
    MotionState,
    ObjectDetection,
    TactileFrame,
)
from policy.dataset import codec
from policy.dataset.errors import InvalidRecordError
from policy.dataset.records import (
    Attempt,
    AttemptRecord,
    LabelRecord,
    Labels,
    ObjectInfo,
    Observation,
    ObservationRecord,
    Prediction,
    SceneRecord,
)
from policy.dataset.schema import (
    ATTEMPTS,
    ENCODER_CONFIGS,
    JOINTS_DTYPE,
    LABELS,
    OBSERVATIONS,
    POSE_DTYPE,
    SCENES,
    TACTILE_DTYPES,
    Table,
    normalise,
)


def dumps(value: Any, field: str) -> str:
    """Canonical JSON (sorted keys, no NaN) of a JSON-safe value; anything else is an InvalidRecordError naming ``field``."""
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InvalidRecordError(field, f"must be JSON-safe (no NaN, no numpy or custom objects): {exc}") from exc


def config_hash(config_json: str) -> str:
    return hashlib.sha256(config_json.encode("utf-8")).hexdigest()[:16]


def finish_row(table: Table, values: Sequence[object]) -> tuple[object, ...]:
    """Normalise ``values`` (in ``table.columns`` order; CRC columns of large blobs may be given as None), fill in the
    large blobs' CRCs and append the row checksum."""
    if len(values) != len(table.columns):
        raise ValueError(f"{table.name}: {len(values)} values for {len(table.columns)} columns")
    row = [normalise(v, c.type) for v, c in zip(values, table.columns, strict=True)]
    pos = {c.name: i for i, c in enumerate(table.columns)}
    for c in table.large:
        blob = row[pos[c.name]]
        assert c.crc_column is not None
        row[pos[c.crc_column]] = None if blob is None else zlib.crc32(blob)  # type: ignore[arg-type]
    return (*row, row_checksum(table, row))


def blob_ok(table: Table, row: Sequence[object], name: str) -> bool:
    """Whether the large blob ``name`` of ``row`` (in ``table.columns`` order) matches its CRC column."""
    pos = table.position(name)
    col = table.columns[pos]
    assert col.crc_column is not None
    blob, crc = row[pos], row[table.position(col.crc_column)]
    if blob is None or crc is None:
        return blob is None and crc is None
    return isinstance(blob, bytes) and zlib.crc32(blob) == crc


def row_checksum(table: Table, row: Sequence[object]) -> int:
    """Checksum of a row given in ``table.columns`` order (without id and checksum)."""
    return codec.row_checksum([row[i] for i in table.checksummed])


# --- observations ----------------------------------------------------------------------------------------------------------


def _object_to_dict(o: ObjectInfo) -> dict[str, Any]:
    return {"object_id": o.object_id, "family": o.family, "T_world_object": o.T_world_object.reshape(-1).tolist(), "meta": o.meta}


def observation_row(obs: Observation, *, uid: str, software_version: str, level: int) -> tuple[object, ...]:
    f = obs.frame
    tasks = list(obs.heatmaps)
    heat = codec.encode_array(np.stack([obs.heatmaps[t] for t in tasks]), level=level) if tasks else None
    values = (
        uid,
        obs.scene_id,
        obs.source,
        f.seq,
        f.timestamp_s,
        obs.wall_time_s,
        obs.software_version or software_version,
        f.intrinsics.width,
        f.intrinsics.height,
        codec.pack_fixed(f.intrinsics.K, POSE_DTYPE),
        codec.pack_fixed(f.intrinsics.dist, POSE_DTYPE),
        codec.pack_fixed(f.T_world_camera, POSE_DTYPE),
        obs.seed,
        dumps([_object_to_dict(o) for o in obs.objects], "observation.objects"),
        dumps(obs.meta, "observation.meta"),
        dumps(tasks, "observation.heatmaps"),
        None,  # the four CRC columns: finish_row fills them in
        None,
        None,
        None,
        codec.encode_array(f.depth_m, level=level),
        codec.encode_array(f.valid, level=level),
        None if f.rgb is None else codec.encode_array(f.rgb, level=level),
        heat,
    )
    return finish_row(OBSERVATIONS, values)


def depth_from_row(row: Mapping[str, Any], *, rgb: bool = False) -> DepthFrame:
    """The DepthFrame of an observations row (camera, pose, depth, mask; RGB only when ``rgb``), decoding no other blob."""
    w, h = int(row["width"]), int(row["height"])
    dist_raw = row["dist"]
    intr = CameraIntrinsics(
        width=w,
        height=h,
        K=codec.unpack_fixed(row["K"], POSE_DTYPE, (3, 3)),
        dist=codec.unpack_fixed(dist_raw, POSE_DTYPE, (len(dist_raw) // 8,)),
    )
    frame = DepthFrame(
        depth_m=codec.decode_array(row["depth_m"]),
        valid=codec.decode_array(row["depth_valid"]),
        timestamp_s=float(row["timestamp_s"]),
        seq=int(row["seq"]),
        intrinsics=intr,
        T_world_camera=codec.unpack_fixed(row["T_world_camera"], POSE_DTYPE, (4, 4)),
        rgb=None if not rgb or row["rgb"] is None else codec.decode_array(row["rgb"]),
    )
    # readers cache and share frames between batches: read-only, so a consumer cannot change a cached image in place
    for a in (frame.depth_m, frame.valid, frame.rgb, frame.T_world_camera, frame.intrinsics.K):
        if a is not None:
            a.flags.writeable = False
    return frame


def observation_from_row(row_id: int, row: Mapping[str, Any]) -> ObservationRecord:
    """Decode one observations row (a mapping column -> value). Raises codec.BlobError / ValueError / KeyError on damage."""
    frame = depth_from_row(row, rgb=True)
    w, h = frame.intrinsics.width, frame.intrinsics.height
    tasks = json.loads(row["heatmap_tasks"])
    heatmaps: dict[str, Any] = {}
    if tasks:
        stack = codec.decode_array(row["heatmaps"])
        stack.flags.writeable = False  # cached with the observation, like its frame
        if stack.shape != (len(tasks), h, w):
            raise ValueError(f"heatmaps have shape {stack.shape}, expected {(len(tasks), h, w)}")
        heatmaps = {t: stack[i] for i, t in enumerate(tasks)}
    objects = tuple(
        ObjectInfo(
            object_id=o["object_id"],
            family=o["family"],
            T_world_object=np.asarray(o["T_world_object"], dtype=np.float64).reshape(4, 4),
            meta=o["meta"],
        )
        for o in json.loads(row["objects"])
    )
    return ObservationRecord(
        id=row_id,
        uid=row["uid"],
        frame=frame,
        scene_id=row["scene_id"],
        source=row["source"],
        heatmaps=heatmaps,
        objects=objects,
        seed=row["seed"],
        meta=json.loads(row["meta"]),
        wall_time_s=float(row["wall_time_s"]),
        software_version=row["software_version"],
    )


# --- gripper values from their to_dict() shapes -----------------------------------------------------------------------------


def _finger_command(d: Mapping[str, Any] | None) -> FingerCommand | None:
    if d is None:
        return None
    return FingerCommand(position=int(d["position"]), speed=int(d["speed"]), force=int(d["force"]))


def command_from_dict(d: Mapping[str, Any]) -> GripperCommand:
    fingers = _finger_command(d["fingers"])
    assert fingers is not None
    return GripperCommand(
        fingers=fingers,
        mode=GripperMode[str(d["mode"]).upper()],
        activate=bool(d["activate"]),
        go=bool(d["go"]),
        auto_release=bool(d["auto_release"]),
        finger_b=_finger_command(d.get("finger_b")),
        finger_c=_finger_command(d.get("finger_c")),
        scissor=_finger_command(d.get("scissor")),
    )


def status_from_dict(d: Mapping[str, Any]) -> GripperStatus:
    fault = d["fault"]
    return GripperStatus(
        model=str(d["model"]),
        activated=bool(d["activated"]),
        mode=GripperMode[str(d["mode"]).upper()],
        go=bool(d["go"]),
        activation=ActivationState[str(d["activation"]).upper()],
        motion=MotionState[str(d["motion"]).upper()],
        fingers={
            k: FingerStatus(
                requested=int(f["requested"]),
                position=int(f["position"]),
                current_raw=int(f["current_raw"]),
                object=ObjectDetection[str(f["object"]).upper()],
            )
            for k, f in d["fingers"].items()
        },
        fault=FaultInfo(int(fault["code"]), str(fault["meaning"]), FaultSeverity(fault["severity"]), str(fault["action"])),
        timestamp_s=float(d["timestamp_s"]),
    )


# --- attempts ----------------------------------------------------------------------------------------------------------------


def prediction_to_dict(p: Prediction) -> dict[str, Any]:
    return {
        "model_version": p.model_version,
        "grasp_success_prob": p.grasp_success_prob,
        "task_success_prob": p.task_success_prob,
        "outputs": dict(p.outputs),
    }


def attempt_row(
    a: Attempt,
    *,
    uid: str,
    observation_uid: str,
    scene_id: str,
    software_version: str,
    encoder_config_hash: str | None,
) -> tuple[object, ...]:
    t = a.tactile
    counts = a.counts
    tactile_arrays: dict[str, NDArray[Any]] = {
        "padc": t.padc,
        "tadc": t.tadc,
        "pressure_kpa": t.pressure_kpa,
        "delta_kpa": t.delta_kpa,
        "temperature_c": t.temperature_c,
        "contact": t.contact,
        "tactile_valid": t.valid,
    }
    values = (
        uid,
        a.observation_id,
        observation_uid,
        scene_id,
        a.wall_time_s,
        a.software_version or software_version,
        codec.pack_fixed(a.T_world_wrist, POSE_DTYPE),
        None if a.T_world_wrist_actual is None else codec.pack_fixed(a.T_world_wrist_actual, POSE_DTYPE),
        dumps(a.command.to_dict(), "attempt.command"),
        dumps(a.status_before.to_dict(), "attempt.status_before"),
        dumps(a.status_after.to_dict(), "attempt.status_after"),
        *counts,
        t.layout_id,
        t.n_taxels,
        t.seq,
        t.timestamp_s,
        t.dropped_before,
        *(codec.pack_fixed(tactile_arrays[name], dt) for name, dt in TACTILE_DTYPES.items()),
        len(a.joint_positions_rad),
        codec.pack_fixed(a.joint_positions_rad, JOINTS_DTYPE),
        dumps(list(a.joint_names), "attempt.joint_names"),
        a.planner_score,
        None if a.prediction is None else dumps(prediction_to_dict(a.prediction), "attempt.prediction"),
        None if a.prediction is None else a.prediction.grasp_success_prob,
        None if a.prediction is None else a.prediction.model_version,
        encoder_config_hash,
        dumps(a.meta, "attempt.meta"),
    )
    return finish_row(ATTEMPTS, values)


def attempt_from_row(
    row_id: int, row: Mapping[str, Any], labels: Labels, encoder_config: Mapping[str, Any] | None
) -> AttemptRecord:
    n = int(row["n_taxels"])
    arr = {name: codec.unpack_fixed(row[name], dt, (n,)) for name, dt in TACTILE_DTYPES.items()}
    tactile = TactileFrame(
        seq=int(row["tactile_seq"]),
        timestamp_s=float(row["tactile_timestamp_s"]),
        layout_id=row["layout_id"],
        padc=arr["padc"],
        tadc=arr["tadc"],
        pressure_kpa=arr["pressure_kpa"],
        delta_kpa=arr["delta_kpa"],
        temperature_c=arr["temperature_c"],
        contact=arr["contact"],
        valid=arr["tactile_valid"],
        dropped_before=int(row["tactile_dropped_before"]),
    )
    pred = None
    if row["prediction"] is not None:
        p = json.loads(row["prediction"])
        pred = Prediction(
            model_version=p["model_version"],
            grasp_success_prob=p["grasp_success_prob"],
            task_success_prob=p["task_success_prob"],
            outputs=p["outputs"],
        )
    actual = row["T_world_wrist_actual"]
    return AttemptRecord(
        id=row_id,
        uid=row["uid"],
        scene_id=row["scene_id"],
        observation_uid=row["observation_uid"],
        observation_id=int(row["observation_id"]),
        T_world_wrist=codec.unpack_fixed(row["T_world_wrist"], POSE_DTYPE, (4, 4)),
        T_world_wrist_actual=None if actual is None else codec.unpack_fixed(actual, POSE_DTYPE, (4, 4)),
        command=command_from_dict(json.loads(row["command"])),
        status_before=status_from_dict(json.loads(row["status_before"])),
        status_after=status_from_dict(json.loads(row["status_after"])),
        tactile=tactile,
        joint_positions_rad=codec.unpack_fixed(row["joint_positions_rad"], JOINTS_DTYPE, (int(row["n_joints"]),)),
        joint_names=tuple(json.loads(row["joint_names"])),
        labels=labels,
        planner_score=row["planner_score"],
        prediction=pred,
        encoder_config=encoder_config,
        encoder_config_hash=row["encoder_config_hash"],
        meta=json.loads(row["meta"]),
        wall_time_s=float(row["wall_time_s"]),
        software_version=row["software_version"],
    )


# --- labels, encoder configs, scenes -------------------------------------------------------------------------------------


def _tri(v: bool | None) -> int | None:
    return None if v is None else int(v)


def label_row(labels: Labels, *, attempt_id: int, attempt_uid: str, wall_time_s: float) -> tuple[object, ...]:
    values = (
        attempt_id,
        attempt_uid,
        _tri(labels.grasp_success),
        labels.task,
        _tri(labels.task_success),
        dumps(dict(labels.task_success_all), "labels.task_success_all"),
        labels.source.value,
        labels.note,
        wall_time_s,
    )
    return finish_row(LABELS, values)


def label_from_row(row_id: int, row: Mapping[str, Any]) -> LabelRecord:
    gs, ts = row["grasp_success"], row["task_success"]
    return LabelRecord(
        id=row_id,
        attempt_id=int(row["attempt_id"]),
        grasp_success=None if gs is None else bool(gs),
        task=row["task"],
        task_success=None if ts is None else bool(ts),
        task_success_all=json.loads(row["task_success_all"]),
        source=row["source"],
        note=row["note"],
        wall_time_s=float(row["wall_time_s"]),
    )


def encoder_config_row(config: Mapping[str, Any]) -> tuple[str, tuple[object, ...]]:
    text = dumps(dict(config), "attempt.encoder_config")
    h = config_hash(text)
    return h, finish_row(ENCODER_CONFIGS, (h, text))


def scene_row(
    scene_id: str, *, status: str, seed: int | None, n_observations: int, n_attempts: int, detail: str, wall_time_s: float
) -> tuple[object, ...]:
    return finish_row(SCENES, (scene_id, status, seed, n_observations, n_attempts, detail, wall_time_s))


def scene_from_row(row: Mapping[str, Any]) -> SceneRecord:
    return SceneRecord(
        scene_id=row["scene_id"],
        status=row["status"],
        seed=row["seed"],
        n_observations=int(row["n_observations"]),
        n_attempts=int(row["n_attempts"]),
        detail=row["detail"],
        wall_time_s=float(row["wall_time_s"]),
    )
