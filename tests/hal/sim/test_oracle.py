"""The oracle's outcome logic on given contact lists (the physics that produces them is in test_physics.py)."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.sim.oracle import LabelledContact, Oracle
from hal.sim.trial import SimRig

BODY = {"carry": True, "pour": True, "handover": True, "open": False}
LID = {"carry": True, "pour": False, "handover": True, "open": True}


def _c(link: str, obj: int, labels: dict[str, bool], part: str = "body") -> LabelledContact:
    return LabelledContact(link=link, object_index=obj, part=part, labels=labels, point_object_m=np.zeros(3), normal_force_n=1.0)


@pytest.mark.sim
def test_grasped_object_counts_fingers_not_links_or_the_palm(rig: SimRig) -> None:
    o = Oracle(rig.world)
    assert o.grasped_object([]) is None
    assert o.grasped_object([_c("finger_a_link_3", 0, BODY), _c("finger_a_link_1", 0, BODY)]) is None  # one finger
    assert o.grasped_object([_c("palm", 1, BODY), _c("finger_a_link_3", 1, BODY)]) is None  # the palm is no finger
    two = [_c("finger_a_link_3", 1, BODY), _c("finger_b_link_3", 1, BODY), _c("finger_c_link_3", 0, BODY)]
    assert o.grasped_object(two) == 1


def test_task_success_needs_every_contact_on_a_compatible_part() -> None:
    on_body = [_c("finger_a_link_3", 0, BODY), _c("finger_b_link_3", 0, BODY)]
    mixed = [*on_body, _c("finger_c_link_3", 0, LID, part="lid")]
    assert Oracle.task_success(None, on_body, 0) is None
    assert Oracle.task_success("pour", on_body, 0) is True
    assert Oracle.task_success("pour", mixed, 0) is False  # one finger on the lid spoils a pour
    assert Oracle.task_success("open", mixed, 0) is False
    assert Oracle.task_success("open", [_c("finger_a_link_3", 0, LID, "lid")], 0) is True
    assert Oracle.task_success("pour", [], 0) is False  # no contact, no task
    assert Oracle.task_success("pour", on_body, 1) is False  # contacts on another object do not count
    assert Oracle.task_success("pour", on_body, None) is False
    with pytest.raises(ConfigError, match="task"):
        Oracle.task_success("juggle", on_body, 0)
