"""Ground truth of a simulated grasp: which parts the hand touches, whether the object was held, whether the task is met.

- **Contacts**: every point where a hand link touches an object, expressed in the object frame and assigned to the nearest
  part (:meth:`~hal.sim.objects.ObjectSpec.part_of`), with that part's task labels, as the paper reads task success from the
  labels of the contact points in the object frame.
- **Grasp success** (the paper): after the lift, the object is still with the gripper: it rose by at least
  ``success_lift_fraction`` of the lift and still touches the hand.
- **Task success**: every contact on the grasped object lies on a part compatible with the task (and there is one at least).
  Contacts with other objects are reported but do not count. ``None`` when no task was asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.geometry import Pose, invert, transform_points
from hal.sim.world import SimWorld
from hal.tasks import TASKS


@dataclass(frozen=True)
class LabelledContact:
    """A hand-object contact point with the part it lies on and that part's task labels."""

    link: str
    object_index: int
    part: str
    labels: dict[str, bool]
    point_object_m: NDArray[np.float64]
    normal_force_n: float

    def to_dict(self) -> dict[str, Any]:
        return {"link": self.link, "object": self.object_index, "part": self.part, "labels": self.labels,
                "point_object_m": np.round(self.point_object_m, 4).tolist(), "normal_force_n": round(self.normal_force_n, 3)}


class Oracle:
    """Reads the ground truth of a :class:`~hal.sim.world.SimWorld` (object poses, labels, contacts, outcomes)."""

    def __init__(self, world: SimWorld, *, success_lift_fraction: float = 0.5, min_contact_force_n: float = 0.05) -> None:
        if not 0.0 < success_lift_fraction <= 1.0:
            raise ConfigError("success_lift_fraction", "must be in (0, 1]")
        self.world = world
        self.success_lift_fraction = success_lift_fraction
        self.min_contact_force_n = min_contact_force_n

    def object_poses(self) -> list[Pose]:
        """T_world_object of every object now."""
        return self.world.object_poses()

    def task_labels(self, object_index: int) -> dict[str, dict[str, bool]]:
        """{part name: {task: compatible}} of an object."""
        spec = self.world.objects[object_index].spec
        return {p.name: dict(p.labels) for p in spec.parts}

    def contacts(self) -> list[LabelledContact]:
        """Hand-object contacts of the last physics step, labelled with parts."""
        world = self.world
        raw = [c for c in world.hand_contacts(min_normal_force_n=self.min_contact_force_n) if c.other >= 0]
        out: list[LabelledContact] = []
        by_obj: dict[int, list[int]] = {}
        for i, c in enumerate(raw):
            by_obj.setdefault(c.other, []).append(i)
        for k, idx in by_obj.items():
            obj = world.objects[k]
            pts = transform_points(invert(obj.pose()), np.array([raw[i].point_world for i in idx]))
            parts = obj.spec.part_of(pts)
            for j, i in enumerate(idx):
                part = obj.spec.parts[int(parts[j])]
                out.append(LabelledContact(link=raw[i].link, object_index=k, part=part.name, labels=dict(part.labels),
                                           point_object_m=pts[j], normal_force_n=raw[i].normal_force_n))
        return out

    def grasped_object(self, contacts: list[LabelledContact] | None = None) -> int | None:
        """The object touched by the most fingers (at least two), or None."""
        contacts = self.contacts() if contacts is None else contacts
        fingers: dict[int, set[str]] = {}
        for c in contacts:
            if not c.link.startswith("finger_"):
                continue  # the palm (or another non-finger link) touching an object does not pinch it
            fingers.setdefault(c.object_index, set()).add(c.link.split("_")[1])  # finger_<f>_link_<k>
        if not fingers:
            return None
        best = max(fingers, key=lambda k: (len(fingers[k]), -k))
        return best if len(fingers[best]) >= 2 else None

    def touches_hand(self, object_index: int) -> bool:
        return any(c.other == object_index for c in self.world.hand_contacts(min_normal_force_n=self.min_contact_force_n))

    def grasp_success(self, object_index: int, *, z_before_m: float, lift_m: float) -> bool:
        """After a lift of ``lift_m``: the object rose by at least the success fraction of it and still touches the hand."""
        z = float(self.world.objects[object_index].pose()[2, 3])
        return (z - z_before_m) >= self.success_lift_fraction * lift_m and self.touches_hand(object_index)

    @staticmethod
    def task_success(task: str | None, contacts: list[LabelledContact], object_index: int | None) -> bool | None:
        """Every contact on the grasped object is on a part compatible with ``task`` (None without a task)."""
        if task is None:
            return None
        if task not in TASKS:
            raise ConfigError("task", f"must be one of {list(TASKS)}, got {task!r}")
        if object_index is None:
            return False
        mine = [c for c in contacts if c.object_index == object_index]
        return bool(mine) and all(c.labels[task] for c in mine)


__all__ = ["LabelledContact", "Oracle"]
