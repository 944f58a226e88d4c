"""Synthetic but well-formed records, for tests and benchmarks of code that reads the dataset (no simulator needed).

The values are random but have the real types, shapes, units and ranges: a tabletop depth image with a box on it, a 30-taxel
TakkTile frame with a few contacts, an 11-joint 3F state, Robotiq statuses before and after a pinch close.
"""

from __future__ import annotations

import numpy as np

from hal.errors import FaultInfo, FaultSeverity
from hal.geometry import look_at, make_pose, rot_z
from hal.tasks import TASKS
from hal.types import (
    NO_FAULT,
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
from policy.dataset.records import Attempt, Labels, LabelSource, ObjectInfo, Observation, Prediction

FAMILIES = ("mug", "bottle", "box", "bowl")
LAYOUT_ID = "robotiq3f-takkstrip-2x3-v1"
N_TAXELS = 30
JOINT_NAMES = tuple(f"finger_{f}_joint_{j}" for f in "abc" for j in (1, 2, 3)) + ("palm_finger_b_joint", "palm_finger_c_joint")


def observation(
    rng: np.random.Generator,
    *,
    scene_id: str,
    height: int = 48,
    width: int = 64,
    rgb: bool = True,
    heatmaps: bool = True,
    seed: int | None = None,
    source: str = "sim",
) -> Observation:
    K = CameraIntrinsics.from_fov(width, height, np.deg2rad(58.0))
    T_world_camera = look_at([0.0, -0.6, 0.9], [0.0, 0.0, 0.0])
    v, u = np.mgrid[0:height, 0:width]
    depth = (0.9 + 0.002 * (v - height / 2) + rng.normal(0, 0.001, (height, width))).astype(np.float32)
    box = (abs(u - width / 2) < width / 6) & (abs(v - height / 2) < height / 5)
    depth[box] -= 0.08
    valid = rng.random((height, width)) > 0.02
    depth[~valid] = 0.0
    frame = DepthFrame(
        depth_m=depth,
        valid=valid,
        timestamp_s=float(rng.random() * 100),
        seq=int(rng.integers(0, 1 << 20)),
        intrinsics=K,
        T_world_camera=T_world_camera,
        rgb=rng.integers(0, 256, (height, width, 3), dtype=np.uint8) if rgb else None,
    )
    maps = {t: (box * rng.random((height, width))).astype(np.float32) for t in TASKS} if heatmaps else {}
    objects = tuple(
        ObjectInfo(
            object_id=f"{scene_id}-obj{i}",
            family=str(rng.choice(FAMILIES)),
            T_world_object=make_pose(rot_z(float(rng.uniform(-np.pi, np.pi))), [rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 0.0]),
            meta={"scale": float(rng.uniform(0.8, 1.2))},
        )
        for i in range(int(rng.integers(1, 4)))
    )
    return Observation(frame=frame, scene_id=scene_id, source=source, heatmaps=maps, objects=objects, seed=seed, meta={"table_z_m": 0.0})


def _status(rng: np.random.Generator, *, closed: bool, requested: int, t: float) -> GripperStatus:
    fingers = {}
    for k in "ABC":
        pos = int(rng.integers(60, 178)) if closed else 0
        obj = ObjectDetection.CONTACT_CLOSING if closed and pos < requested else ObjectDetection.AT_TARGET
        fingers[k] = FingerStatus(requested=requested if closed else 0, position=pos, current_raw=int(rng.integers(0, 40)), object=obj)
    fingers["S"] = FingerStatus(requested=0, position=0, current_raw=0, object=ObjectDetection.AT_TARGET)
    return GripperStatus(
        model="3f",
        activated=True,
        mode=GripperMode.PINCH,
        go=True,
        activation=ActivationState.READY,
        motion=MotionState.ALL_STOPPED if closed else MotionState.AT_TARGET,
        fingers=fingers,
        fault=NO_FAULT if rng.random() > 0.05 else FaultInfo(0x05, "action delayed", FaultSeverity.PRIORITY, "wait"),
        timestamp_s=t,
    )


def tactile(rng: np.random.Generator, *, n: int = N_TAXELS) -> TactileFrame:
    contact = rng.random(n) < 0.2
    delta = np.where(contact, rng.uniform(2, 40, n), rng.normal(0, 0.3, n)).astype(np.float32)
    valid = rng.random(n) > 0.03
    pressure = (101.3 + delta).astype(np.float32)
    pressure[~valid] = np.nan
    delta[~valid] = np.nan
    contact &= valid
    return TactileFrame(
        seq=int(rng.integers(0, 1 << 20)),
        timestamp_s=float(rng.random() * 100),
        layout_id=LAYOUT_ID,
        padc=rng.integers(300, 700, n).astype(np.uint16),
        tadc=rng.integers(400, 600, n).astype(np.uint16),
        pressure_kpa=pressure,
        delta_kpa=delta,
        temperature_c=rng.uniform(24, 30, n).astype(np.float32),
        contact=contact,
        valid=valid,
    )


def attempt(rng: np.random.Generator, observation_id: int, *, with_prediction: bool = True) -> Attempt:
    T = make_pose(rot_z(float(rng.uniform(-np.pi, np.pi))), rng.uniform(-0.2, 0.2, 3))
    success = bool(rng.random() < 0.5)
    task = str(rng.choice(TASKS))
    all_tasks = {t: bool(success and rng.random() < 0.6) for t in TASKS}
    return Attempt(
        observation_id=observation_id,
        T_world_wrist=T,
        T_world_wrist_actual=T,
        command=GripperCommand(fingers=FingerCommand(position=177, speed=128, force=100), mode=GripperMode.PINCH),
        status_before=_status(rng, closed=False, requested=0, t=1.0),
        status_after=_status(rng, closed=True, requested=177, t=2.5),
        tactile=tactile(rng),
        joint_positions_rad=rng.uniform(-0.2, 1.2, len(JOINT_NAMES)),
        joint_names=JOINT_NAMES,
        labels=Labels(
            grasp_success=success,
            source=LabelSource.SIM_ORACLE,
            task=task,
            task_success=all_tasks[task],
            task_success_all=all_tasks,
        ),
        planner_score=float(rng.random()),
        prediction=Prediction(model_version="tvgrasp-test-1", grasp_success_prob=float(rng.random())) if with_prediction else None,
        encoder_config={"channels": ["depth", "tactile_blob"], "crop_px": 96, "sigma_px": 2.0},
        meta={"candidate_rank": int(rng.integers(0, 20)), "pick": "good" if rng.random() < 0.5 else "poor"},
    )
