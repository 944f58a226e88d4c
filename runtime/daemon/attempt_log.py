"""Every attempt the daemon makes, logged in the dataset format (:mod:`policy.dataset`), sim and real alike.

One observation per grasp request (the depth frame the candidates were planned on, with its task heat map when there is
one, and the scene's objects in sim) and one attempt per closed grasp, each written as its own committed SQLite transaction
as soon as it happened: a crash (SIGKILL, power cut with ``durable``) loses at most the record being written, never one
that was reported as logged. Labels say where they came from:

- a committed lift in sim: the oracle (``sim_oracle``): held after the lift, and the task parts touched;
- a committed lift on the robot: the gripper's object detection and the taxels after the lift (``gripper_detection``);
  task success stays unknown until a person relabels it (``vtgrasp dataset relabel``);
- a grasp the model rejected (never lifted): ``unlabelled``; its prediction is recorded.

The writer is created by, and only used from, the thread that owns the devices (SQLite connections are per thread).
"""

from __future__ import annotations

import logging
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.types import DepthFrame
from perception.kinematics import JOINT_NAMES
from policy.dataset import Attempt, DatasetWriter, Labels, LabelSource, ObjectInfo, Observation, Prediction, WriterConfig
from policy.selection import AttemptResult

log = logging.getLogger(__name__)


class AttemptLog:
    """Append-only log of one daemon session into the dataset at ``path``."""

    def __init__(self, path: str | Path, *, source: str, durable: bool = True, session: str | None = None) -> None:
        self.path = Path(path)
        self.source = source
        self.session = session or uuid.uuid4().hex[:12]
        self.writer = DatasetWriter(self.path, WriterConfig(durable=durable))
        self.logged = 0

    def __str__(self) -> str:
        return f"AttemptLog({self.path}, session {self.session})"

    def close(self) -> None:
        self.writer.close()

    def log_observation(self, job_id: str, frame: DepthFrame, *, task: str | None, task_map: NDArray[np.float32] | None,
                        seed: int | None, objects: list[dict[str, Any]] | None, meta: dict[str, Any]) -> int:
        scene_id = f"sim-s{seed}" if self.source == "sim" and seed is not None else f"{self.source}-{self.session}-{job_id}"
        infos = tuple(
            ObjectInfo(object_id=str(o["object_id"]), family=str(o["family"]), T_world_object=np.asarray(o["T_world_object"]),
                       meta={k: v for k, v in o.items() if k not in ("object_id", "family", "T_world_object")})
            for o in (objects or [])
        )
        heat = {task: task_map} if task is not None and task_map is not None else {}
        obs = Observation(frame=frame, scene_id=scene_id, source=self.source, heatmaps=heat, objects=infos, seed=seed,
                          meta={"job": job_id, "session": self.session, **meta})
        return self.writer.add_observation(obs, uid=f"{self.session}/{job_id}/o")

    def log_attempt(self, job_id: str, observation_id: int, attempt: AttemptResult, *, task: str | None, model_version: str | None,
                    encoder_config: dict[str, Any] | None, oracle_all: dict[str, bool] | None,
                    meta: dict[str, Any]) -> int | None:
        """Log one closed grasp (skipped candidates are not attempts: nothing was closed or sensed). Returns its id."""
        out = attempt.outcome
        if out is None:
            return None
        obs = out.observation
        labels = self.labels(attempt, task=task, oracle_all=oracle_all)
        prediction = None
        if model_version is not None and attempt.success_probability is not None:
            prediction = Prediction(model_version=model_version, grasp_success_prob=attempt.success_probability,
                                    task_success_prob=attempt.task_probability)
        record = Attempt(
            observation_id=observation_id, T_world_wrist=obs.T_world_wrist_goal, command=obs.command,
            status_before=obs.gripper_before, status_after=obs.gripper_after, tactile=obs.tactile,
            joint_positions_rad=obs.joint_angles, joint_names=JOINT_NAMES, T_world_wrist_actual=obs.T_world_wrist,
            planner_score=attempt.candidate.candidate.score, prediction=prediction,
            encoder_config=encoder_config if prediction is not None else None,
            labels=labels,
            meta={
                "job": job_id, "session": self.session, "rank": attempt.candidate.rank,
                "planner_rank": attempt.candidate.planner_rank, "task_score": attempt.candidate.task_score,
                "committed": attempt.committed, "lifted": attempt.lifted, "held": attempt.held,
                "object_detected": attempt.object_detected, "decision_ms": round(1e3 * attempt.decision_s, 3),
                "timings_s": {k: round(v, 4) for k, v in attempt.timings_s.items()},
                "tactile_after_lift_contacts": None if out.tactile_after_lift is None else int(out.tactile_after_lift.contact.sum()),
                **meta,
            },
        )
        aid = self.writer.add_attempt(record, uid=f"{self.session}/{job_id}/a{attempt.index}")
        self.logged += 1
        return aid

    def labels(self, attempt: AttemptResult, *, task: str | None, oracle_all: dict[str, bool] | None) -> Labels:
        if not attempt.lifted:
            return Labels.unlabelled(task=task)
        if attempt.oracle_success is not None:
            return Labels(grasp_success=attempt.oracle_success, source=LabelSource.SIM_ORACLE, task=task,
                          task_success=attempt.oracle_task_success if task is not None else None,
                          task_success_all=oracle_all or {})
        return Labels(grasp_success=bool(attempt.held), source=LabelSource.GRIPPER_DETECTION, task=task)


__all__ = ["AttemptLog"]
