"""Shared SAPIEN fixtures: one physics-only rig and one rendering world per test session (scenes are rebuilt per reset,
so sharing them costs nothing in isolation; the first render of a process compiles shaders once)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from hal.geometry import make_pose
from hal.sim.config import SimWorldConfig
from hal.sim.objects import ObjectSpec, Part, Primitive, make_object
from hal.sim.trial import SimRig
from hal.sim.world import SimWorld

TABLE_X = 0.5  # where tests put a single object (the middle of the spawn area)


def box_spec(half: tuple[float, float, float] = (0.025, 0.025, 0.025), *, mass_kg: float = 0.1, friction: float = 0.8,
             lid: bool = False) -> ObjectSpec:
    """A plain box (origin at the centre of its base), optionally with a 1 cm lid part."""
    body = Part("body", (Primitive("box", make_pose(None, (0, 0, half[2])), half),),
                {"carry": True, "pour": True, "handover": True, "open": False}, (0.8, 0.2, 0.2))
    parts = [body]
    if lid:
        parts.append(Part("lid", (Primitive("box", make_pose(None, (0, 0, 2 * half[2] + 0.005)), (half[0], half[1], 0.005)),),
                          {"carry": True, "pour": False, "handover": True, "open": True}, (0.2, 0.2, 0.8)))
    return ObjectSpec(family="box", shape_id=1, parts=tuple(parts), mass_kg=mass_kg, friction=friction,
                      rest_rotations=(np.eye(3),))


def can_spec() -> ObjectSpec:
    return make_object("can", 3)


def at(x: float = TABLE_X, y: float = 0.0, yaw_rad: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return make_pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), (x, y, 0.0))


@pytest.fixture(scope="session")
def rig() -> Iterator[SimRig]:
    """World (physics only) + gripper + arm + tactile array + oracle, connected."""
    r = SimRig(SimWorldConfig(render=False), camera=False).connect()
    yield r
    r.close()
    r.world.close()


@pytest.fixture(scope="session")
def render_world() -> Iterator[SimWorld]:
    w = SimWorld(SimWorldConfig())
    w.reset(0)
    yield w
    w.close()
