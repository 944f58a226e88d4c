"""The SAPIEN world: scenes from seeds, deterministic replay, re-sampling of bad spawns, divergence detection."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import DeviceOperationError
from hal.geometry import make_pose
from hal.sim.config import SimWorldConfig
from hal.sim.trial import SimRig, run_scripted_trial
from hal.sim.world import SimulationDivergedError, SimWorld
from tests.hal.sim.conftest import at, box_spec

pytestmark = pytest.mark.sim


def _poses(world: SimWorld) -> list[np.ndarray]:
    return [p.copy() for p in world.object_poses()]


def test_a_seed_is_always_the_same_scene(rig: SimRig) -> None:
    w = rig.world
    first = w.reset(11)
    p1 = _poses(w)
    w.step(200)
    after1 = _poses(w)
    w.reset(12)
    assert [o["name"] for o in w.info.objects] != [o["name"] for o in first.objects] or not all(  # type: ignore[union-attr]
        np.array_equal(a, b) for a, b in zip(_poses(w), p1, strict=False))
    again = w.reset(11)
    assert again.to_dict() == first.to_dict()
    assert all(np.array_equal(a, b) for a, b in zip(_poses(w), p1, strict=True))
    w.step(200)
    assert all(np.array_equal(a, b) for a, b in zip(_poses(w), after1, strict=True))  # bit-identical replay


def test_objects_rest_on_the_table_apart(rig: SimRig) -> None:
    w = rig.world
    for seed in range(6):
        info = w.reset(seed)
        assert 1 <= len(w.objects) <= w.config.n_objects[1]
        for o in w.objects:
            T = o.pose()
            assert abs(T[0, 3] - 0.5) < 0.5 and abs(T[1, 3]) < 0.6, "on the table"
            assert np.linalg.norm(o.body.linear_velocity) < w.config.rest_speed_m_s
        assert all(o["rest_pose"] is not None for o in info.objects)


def test_intersecting_and_off_table_spawns_are_resampled(rig: SimRig) -> None:
    w = rig.world
    spec = box_spec()
    # two boxes in the same place, one beyond the table's edge: neither can stay where it was put
    info = w.reset(5, objects=[(spec, at()), (spec, at()), (spec, make_pose(None, (1.5, 0.0, 0.0)))])
    assert info.resampled >= 2 and info.attempts >= 2
    assert len(w.objects) == 3
    xy = np.array([o.pose()[:2, 3] for o in w.objects])
    gaps = [np.linalg.norm(xy[i] - xy[j]) for i in range(3) for j in range(i + 1, 3)]
    assert min(gaps) > 0.05, "no two boxes overlap after re-sampling"
    assert all(abs(x - 0.5) < 0.5 for x in xy[:, 0])
    # re-sampling is part of the seed's stream: the same request gives the same scene
    assert w.reset(5, objects=[(spec, at()), (spec, at()), (spec, make_pose(None, (1.5, 0.0, 0.0)))]).to_dict() == info.to_dict()


def test_crowded_scene_keeps_only_what_fits() -> None:
    w = SimWorld(SimWorldConfig(render=False, n_objects=(12, 12), spawn_half_extent_xy_m=(0.06, 0.06)))
    try:
        w.reset(1)
        assert 1 <= len(w.objects) < 12
        w.check_health()
    finally:
        w.close()


def test_exploding_and_nan_simulation_is_detected(rig: SimRig) -> None:
    w = rig.world
    w.reset(2)
    w.objects[0].body.set_linear_velocity(np.array([300.0, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(SimulationDivergedError, match="speed"):
        w.step(w.config.health_check_every_steps)
    w.reset(2)
    w.objects[0].body.set_linear_velocity(np.array([np.nan, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(SimulationDivergedError, match="NaN"):
        w.step(w.config.health_check_every_steps)
    assert issubclass(SimulationDivergedError, DeviceOperationError)


def test_a_diverged_trial_is_invalid_not_failed(rig: SimRig) -> None:
    w = rig.world

    def explode() -> None:  # an object shot away mid-trial: the solver "exploded"
        if 1.0 < w.time_s < 1.01:
            w.objects[0].body.set_linear_velocity(np.array([0.0, 0.0, 500.0], dtype=np.float32))

    w.add_hook(explode)
    try:
        r = run_scripted_trial(rig, 3, render=False)
    finally:
        w.remove_hook(explode)
    assert r.valid is False and r.success is False and r.error and "speed" in r.error
    ok = run_scripted_trial(rig, 3, render=False, lift_m=0.05)
    assert ok.valid is True


def test_step_needs_a_scene() -> None:
    w = SimWorld(SimWorldConfig(render=False))
    with pytest.raises(DeviceOperationError, match="reset"):
        w.step(1)


def test_scenes_of_the_test_split_hold_only_unseen_shapes() -> None:
    w = SimWorld(SimWorldConfig(render=False, split="test", held_out_families=("tool",), n_objects=(2, 3)))
    try:
        seen = set()
        for seed in range(4):
            info = w.reset(seed)
            assert all(o["held_out"] for o in info.objects)
            seen |= {o["family"] for o in info.objects}
        assert "tool" in seen or len(seen) > 1
    finally:
        w.close()
