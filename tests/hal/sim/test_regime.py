"""Simulation regimes: validated ranges, deterministic draws on their own stream, and the draws applied in SAPIEN."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.geometry import invert, look_at
from hal.registry import create
from hal.sim.config import SimWorldConfig
from hal.sim.regime import (
    FINGERTIP_LEVER_M,
    NOMINAL,
    REALISTIC,
    RegimeConfig,
    clip_torque,
    draw_object,
    draw_scene,
    get_regime,
)
from hal.sim.world import SimWorld

pytestmark = pytest.mark.sim


def test_regimes_by_name_and_bad_names_say_which_exist() -> None:
    assert get_regime("nominal") is NOMINAL and get_regime("realistic") is REALISTIC
    assert NOMINAL.is_identity and not REALISTIC.is_identity
    with pytest.raises(ConfigError, match="unknown regime 'harsh'") as exc:
        get_regime("harsh")
    assert "realistic" in str(exc.value.hint)
    with pytest.raises(ConfigError, match="regime"):
        SimWorldConfig(regime="harsh")


@pytest.mark.parametrize(("field", "value"), [
    ("mass_scale", (1.5, 0.5)),  # reversed
    ("mass_range_kg", (0.0, 1.0)),  # massless objects
    ("com_offset_fraction", 1.5),  # the centre of mass outside the object
    ("force_gain", (0.0, 1.0)),
    ("fingertip_force_range_n", (60.0, 15.0)),
    ("hand_eye_translation_sigma_m", -0.001),
    ("pad_friction", (0.5,)),
])
def test_bad_ranges_are_refused_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        dataclasses.replace(REALISTIC, **{field: value})


def test_realistic_ranges_are_the_sourced_ones() -> None:
    r = REALISTIC
    assert r.mass_range_kg == (0.03, 1.13) and r.mass_scale == (0.5, 1.5)  # YCB; OpenAI x U[0.5, 1.5]
    assert r.friction_scale == (0.7, 1.3) and r.force_gain == (0.75, 1.5)  # OpenAI Table 1
    assert r.fingertip_force_range_n == (15.0, 60.0)  # Robotiq 3F manual


def test_draws_are_deterministic_per_seed_and_stay_in_their_ranges() -> None:
    a, b = draw_scene(REALISTIC, 7), draw_scene(REALISTIC, 7)
    assert a == dataclasses.replace(b, T_camera_reported=a.T_camera_reported) and np.array_equal(a.T_camera_reported,
                                                                                                   b.T_camera_reported)
    assert draw_scene(REALISTIC, 8).force_gain != a.force_gain
    half = np.array([0.04, 0.02, 0.06])
    masses, frictions, forces, pads, shifts, turns = [], [], [], [], [], []
    for seed in range(300):
        o = draw_object(REALISTIC, seed, seed % 3, catalog_mass_kg=0.4, catalog_friction=0.5, half_extent_m=half,
                        mass_range_kg=(0.03, 1.13))
        masses.append(o.mass_kg)
        frictions.append(o.friction)
        assert np.all(np.abs(o.com_offset_m) <= 0.25 * half + 1e-12)
        s = draw_scene(REALISTIC, seed)
        forces.append(s.force_gain)
        assert s.pad_friction is not None
        pads.append(s.pad_friction)
        shifts.append(np.linalg.norm(s.T_camera_reported[:3, 3]))
        turns.append(math.acos(min(1.0, (np.trace(s.T_camera_reported[:3, :3]) - 1) / 2)))
    assert 0.2 - 1e-9 <= min(masses) and max(masses) <= 0.6 + 1e-9 and np.ptp(masses) > 0.3  # 0.4 kg x U[0.5, 1.5]
    assert 0.35 - 1e-9 <= min(frictions) and max(frictions) <= 0.65 + 1e-9
    assert 0.75 <= min(forces) and max(forces) <= 1.5 and np.median(forces) == pytest.approx(math.sqrt(0.75 * 1.5), rel=0.1)
    assert 0.7 <= min(pads) and max(pads) <= 1.3
    assert 0.001 < np.median(shifts) < 0.006 and max(shifts) < 0.02  # millimetres, never centimetres
    assert max(turns) < math.radians(2.0)
    # a different slot of the same scene is a different draw (objects are not all alike)
    o0, o1 = (draw_object(REALISTIC, 3, k, catalog_mass_kg=0.4, catalog_friction=0.5, half_extent_m=half,
                          mass_range_kg=(0.03, 1.13)) for k in (0, 1))
    assert o0.mass_kg != o1.mass_kg


def test_the_force_clip_holds_the_3f_range() -> None:
    lo, hi = 15.0 * FINGERTIP_LEVER_M, 60.0 * FINGERTIP_LEVER_M
    assert clip_torque(REALISTIC, 0.4) == pytest.approx(lo)
    assert clip_torque(REALISTIC, 9.0) == pytest.approx(hi)
    assert clip_torque(REALISTIC, 2.0) == 2.0
    assert clip_torque(NOMINAL, 0.4) == 0.4


def test_nominal_draws_nothing_and_realistic_applies_its_draws_in_physx() -> None:
    nominal = SimWorld(SimWorldConfig(render=False))
    real = SimWorld(SimWorldConfig(render=False, regime="realistic"))
    try:
        same = 0
        for seed in (3, 4, 5):
            info_n = nominal.reset(seed)
            info_r = real.reset(seed)
            assert nominal.regime_draw is None and all(o.physical is None for o in nominal.objects)
            assert "physical" not in nominal.objects[0].to_dict()
            # the regime has its own stream: the same seed draws the same objects, unless one of them had to be re-sampled
            # (a moved centre of mass can make a rest pose unstable)
            if info_n.resampled == info_r.resampled == 0:
                assert [o.spec.name for o in real.objects] == [o.spec.name for o in nominal.objects]
                same += 1
            assert real.regime_draw is not None
            for o in real.objects:
                p = o.physical
                assert p is not None
                # the mass comes through the shapes' density: PhysX's volume of the primitives differs from ours by < 2 %
                assert float(o.body.mass) == pytest.approx(p.mass_kg, rel=0.02)
                assert 0.03 - 1e-9 <= p.mass_kg <= 1.13 + 1e-9
                assert o.to_dict()["physical"]["mass_kg"] == round(p.mass_kg, 4)
                mat = o.body.get_collision_shapes()[0].get_physical_material()
                assert mat.static_friction == pytest.approx(p.friction, rel=1e-6)
            # the centre of mass really moved: the realistic body's COM differs from the nominal one's by the draw
            for on, orl in zip(nominal.objects, real.objects, strict=True):
                assert orl.physical is not None
                shift = np.asarray(orl.body.cmass_local_pose.p) - np.asarray(on.body.cmass_local_pose.p)
                if orl.spec.name == on.spec.name:
                    assert np.allclose(shift, orl.physical.com_offset_m, atol=1e-6)
                    ratio = float(orl.body.mass) / float(on.body.mass)
                    assert ratio == pytest.approx(orl.physical.mass_kg / on.spec.mass_kg, rel=1e-4)
        assert same >= 1
        # the gripper picks up the pads' friction and the actuator gain
        gripper = create("gripper", {"type": "sim"}, world=real)
        gripper.connect()
        try:
            draw = real.regime_draw
            assert draw is not None and draw.pad_friction is not None
            shape = real.hand.links["finger_b_link_3"].get_collision_shapes()[0]  # type: ignore[union-attr]
            assert shape.get_physical_material().static_friction == pytest.approx(draw.pad_friction, rel=1e-6)
            for force in (0, 120, 255):
                tau = gripper._torque_limit(force, "B")
                assert 15.0 * FINGERTIP_LEVER_M - 1e-9 <= tau <= 60.0 * FINGERTIP_LEVER_M + 1e-9
        finally:
            gripper.close()
    finally:
        nominal.close()
        real.close()


@pytest.mark.slow
def test_the_camera_reports_its_pose_with_the_hand_eye_error_and_scales_depth() -> None:
    world = SimWorld(SimWorldConfig(regime="realistic"))
    try:
        world.reset(2)
        cam = create("camera", {"type": "sim", "noise": "none"}, world=world)
        cam.connect()
        try:
            draw = world.regime_draw
            assert draw is not None
            true = look_at(cam.config.eye_m, cam.config.target_m)
            frame = cam.capture()
            assert np.allclose(frame.T_world_camera, true @ draw.T_camera_reported, atol=1e-5)
            assert np.allclose(cam.T_world_camera, frame.T_world_camera, atol=1e-5)
            err = invert(true) @ frame.T_world_camera
            assert 0.0 < np.linalg.norm(err[:3, 3]) < 0.02
            truth = cam.true_depth()
            m = frame.valid
            assert np.allclose(frame.depth_m[m], truth[m] * draw.depth_scale + draw.depth_offset_m, atol=1e-5)
        finally:
            cam.close()
    finally:
        world.close()


def test_a_custom_regime_is_a_validated_config() -> None:
    r = RegimeConfig(name="heavy", mass_scale=(2.0, 2.0))
    assert not r.is_identity and get_regime(r) is r
