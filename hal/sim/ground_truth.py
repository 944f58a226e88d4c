"""The simulator's one verdict on a grasp, used by collection, the sim daemon and the benchmarks alike.

The label rule (docs/dataset.md, "Labels"), in the order a grasp happens:

1. When the fingers have closed (:meth:`SimGroundTruth.closed`, before the decision and before any lift), the oracle takes the
   hand-object contacts. The **grasped object** is the one at least two fingers touch (:meth:`Oracle.grasped_object`);
   the **target** is the grasped object, or, when no object is touched by two fingers, the object with the most contacts
   (a one-finger-and-palm grip can still lift it). The target's height is noted.
2. After a committed lift (:meth:`SimGroundTruth.lifted`) the world runs ``hold_s`` more simulated seconds and is checked for
   divergence (:class:`~hal.sim.world.SimulationDivergedError`: the trial is invalid, not a failure). **Grasp success**: there
   is a target, it rose by at least the oracle's success fraction of the lift and still touches the hand.
3. **Task success** for every task (``task_success_all``), from the contacts at closing: every contact on the *grasped*
   object lies on a part compatible with the task; False when no object was grasped by two fingers. The asked task's entry
   is ``task_success``. This is where the fingers were, whether or not the object then stayed in the hand (the selection
   result's ``task_success`` is this *and* grasp success).

Importing this module imports no SAPIEN (the world and the oracle are passed in).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.sim.oracle import LabelledContact, Oracle
from hal.tasks import TASKS
from hal.types import DepthFrame


@dataclass(frozen=True)
class GroundTruthVerdict:
    """The simulator's verdict on one closed (and possibly lifted) grasp; see the module doc for the rule."""

    success: bool  # grasp success (False when not lifted)
    task_success: bool | None  # the asked task's grip verdict (None without a task)
    object_index: int | None  # the target object (grasped by two fingers, else the most contacted), or None
    task_success_all: dict[str, bool] = field(default_factory=dict)  # every task's grip verdict
    grasped_by_two_fingers: bool = False
    hand_contacts: int = 0
    contact_parts: tuple[str, ...] = ()  # the target's parts the hand touched
    detail: dict[str, Any] = field(default_factory=dict)


class SimGroundTruth:
    """Task maps from the simulated camera's ground truth and the oracle's verdict, for every caller in sim.

    ``world``: :class:`hal.sim.world.SimWorld`; ``camera``: :class:`hal.sim.camera.SimDepthCamera` (or None: no task maps);
    ``oracle``: :class:`hal.sim.oracle.Oracle`, or None for task maps only (a simulated camera beside real or emulated hands).
    ``hold_s``: simulated seconds the object must stay in the hand after the lift.
    """

    def __init__(self, world: Any, camera: Any, oracle: Oracle | None, *, hold_s: float = 0.3) -> None:
        self.world, self.camera, self.oracle = world, camera, oracle
        self.hold_s = float(hold_s)
        self.contacts: list[LabelledContact] = []
        self.grasped: int | None = None
        self.target: int | None = None
        self.z_before_m = 0.0

    # --- task maps (the selection loop's TaskMapSource) ----------------------------------------------------------------

    def task_map(self, frame: DepthFrame, task: str) -> NDArray[np.float32] | None:
        if self.camera is None or not hasattr(self.camera, "task_map"):
            return None
        return np.asarray(self.camera.task_map(task), dtype=np.float32)

    # --- the verdict ---------------------------------------------------------------------------------------------------

    @property
    def last_object_id(self) -> str | None:
        """The target object of the last ``closed()`` (see the module doc), or None."""
        return None if self.target is None else str(self.world.objects[self.target].spec.name)

    def closed(self) -> None:
        """The fingers have closed: take the contacts, the grasped object, the target and its height."""
        if self.oracle is None:
            return
        self.contacts = list(self.oracle.contacts())
        self.grasped = self.oracle.grasped_object(self.contacts)
        self.target = self.grasped
        if self.target is None and self.contacts:
            self.target = Counter(c.object_index for c in self.contacts).most_common(1)[0][0]
        self.z_before_m = float(self.world.objects[self.target].pose()[2, 3]) if self.target is not None else 0.0

    def grip_labels(self) -> dict[str, bool]:
        """Every task's grip verdict for the contacts of the last ``closed()``."""
        if self.oracle is None:
            return {}
        return {t: bool(self.oracle.task_success(t, self.contacts, self.grasped)) for t in TASKS}

    def oracle_labels(self) -> dict[str, bool]:
        """The dataset's ``task_success_all`` for the grasp of the last ``closed()`` (same as :meth:`grip_labels`)."""
        return self.grip_labels()

    def verdict(self, *, task: str | None, lifted: bool, lift_m: float) -> GroundTruthVerdict:
        """The verdict on the grasp of the last ``closed()``. With ``lifted``, first hold ``hold_s`` and check the physics."""
        if self.oracle is None:
            raise ConfigError("ground_truth", "no oracle: the sim ground truth was built for task maps only")
        if task is not None and task not in TASKS:
            raise ConfigError("task", f"must be one of {list(TASKS)}, got {task!r}")
        if lifted:
            if self.hold_s > 0:
                self.world.step_for(self.hold_s)
            self.world.check_health()
        k = self.target
        success = bool(lifted and k is not None
                       and self.oracle.grasp_success(k, z_before_m=self.z_before_m, lift_m=lift_m))
        grips = self.grip_labels()
        parts = tuple(sorted({c.part for c in self.contacts if c.object_index == k}))
        return GroundTruthVerdict(
            success=success, task_success=None if task is None else grips[task], object_index=k, task_success_all=grips,
            grasped_by_two_fingers=self.grasped is not None, hand_contacts=len(self.contacts), contact_parts=parts,
            detail={"object": self.last_object_id},
        )

    def lifted(self, *, task: str | None, lift_m: float) -> GroundTruthVerdict:
        """The verdict after a committed lift (the selection loop's GroundTruth)."""
        return self.verdict(task=task, lifted=True, lift_m=lift_m)


__all__ = ["GroundTruthVerdict", "SimGroundTruth"]
