"""A job of the daemon's worker (a grasp, a release, a recovery) as the API sees it."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

JOB_HISTORY = 200  # finished jobs kept for GET /grasps
JOB_KINDS = ("grasp", "release", "recover")


@dataclass
class Job:
    id: str
    kind: str
    task: str | None = None
    seed: int | None = None
    max_attempts: int | None = None
    state: str = "queued"  # queued -> running -> done
    outcome: str | None = None  # grasp: success | failure | aborted | error; release/recover: success | error | aborted
    reason: str | None = None
    attempts: list[dict[str, Any]] = field(default_factory=list)
    logged_attempt_ids: list[int] = field(default_factory=list)
    observation_id: int | None = None
    result: dict[str, Any] | None = None
    scene: dict[str, Any] | None = None
    created_wall_s: float = field(default_factory=time.time)
    started_wall_s: float | None = None
    finished_wall_s: float | None = None
    abort: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)

    def to_dict(self) -> dict[str, Any]:
        r = self.result or {}
        return {
            "id": self.id, "kind": self.kind, "state": self.state, "task": self.task, "seed": self.seed,
            "outcome": self.outcome, "reason": self.reason, "attempts": list(self.attempts),
            "logged_attempt_ids": list(self.logged_attempt_ids), "observation_id": self.observation_id,
            "committed": r.get("committed"), "holding": r.get("holding"), "oracle_success": r.get("oracle_success"),
            "task_success": r.get("task_success"), "n_candidates": r.get("n_candidates"), "timings_s": r.get("timings_s", {}),
            "abort_requested": self.abort.is_set(), "created_wall_s": self.created_wall_s,
            "started_wall_s": self.started_wall_s, "finished_wall_s": self.finished_wall_s,
        }


__all__ = ["JOB_HISTORY", "JOB_KINDS", "Job"]
