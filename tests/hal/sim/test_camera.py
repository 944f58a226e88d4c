"""The simulated depth camera: conformance, K and extrinsics agree with the rendered pixels, noise model, task heat maps."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import DeviceInitError
from hal.geometry import invert, transform_points
from hal.registry import create
from hal.sim.camera import SimDepthCamera
from hal.sim.config import SimCameraConfig, SimWorldConfig
from hal.sim.world import SimWorld
from hal.types import DepthFrame
from tests.hal.conformance import check_camera, check_depth_frame, check_lifecycle
from tests.hal.sim.conftest import at, box_spec

pytestmark = [pytest.mark.sim, pytest.mark.slow]  # the first render of a process compiles shaders (seconds)


def _camera(world: SimWorld, **cfg: object) -> SimDepthCamera:
    cam = create("camera", {"type": "sim", **cfg}, world=world)
    assert isinstance(cam, SimDepthCamera)
    cam.connect()
    return cam


def _backproject(frame: DepthFrame, mask: np.ndarray) -> np.ndarray:
    K = frame.intrinsics.K
    v, u = np.nonzero(mask & frame.valid)
    z = frame.depth_m[v, u].astype(np.float64)
    pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return transform_points(frame.T_world_camera, pts)


def test_conformance(render_world: SimWorld) -> None:
    render_world.reset(0)
    cam = _camera(render_world)
    try:
        check_lifecycle(cam)
        check_camera(cam, timeout_s=60.0)
        f = cam.capture()
        assert f.rgb is not None and f.rgb.dtype == np.uint8
        assert np.array_equal(f.intrinsics.K, np.array([[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]]))
        assert np.allclose(f.T_world_camera, cam.T_world_camera, atol=1e-5)
    finally:
        cam.close()


def test_pixels_agree_with_K_and_the_pose(render_world: SimWorld) -> None:
    w = render_world
    w.reset(0, objects=[(box_spec((0.03, 0.02, 0.04), lid=True), at(0.55, 0.05, 0.3))])
    cam = _camera(w, noise="none")
    try:
        f = cam.capture()
        check_depth_frame(f)
        table = _backproject(f, cam.object_mask() == -1)
        assert np.percentile(np.abs(table[:, 2]), 95) < 0.002  # the table top is z = 0 in the world
        box = _backproject(f, cam.object_mask() == 0)
        T_obj = w.objects[0].pose()
        local = transform_points(invert(T_obj), box)
        assert np.all(np.abs(local[:, 0]) < 0.03 + 0.002) and np.all(np.abs(local[:, 1]) < 0.02 + 0.002)
        assert np.all((local[:, 2] > -0.002) & (local[:, 2] < 0.09 + 0.002))
        # the lid's centre projects onto a lid pixel whose depth is the lid's distance
        p_cam = transform_points(invert(f.T_world_camera), (T_obj @ np.array([0, 0, 0.09, 1.0]))[None, :3])[0]
        u, v, _ = f.intrinsics.K @ (p_cam / p_cam[2])
        assert cam.part_mask()[int(round(v)), int(round(u))] == 1
        assert f.depth_m[int(round(v)), int(round(u))] == pytest.approx(p_cam[2], abs=0.002)
    finally:
        cam.close()


def test_task_maps_follow_part_labels(render_world: SimWorld) -> None:
    w = render_world
    w.reset(0, objects=[(box_spec((0.03, 0.03, 0.03), lid=True), at(0.5, 0.0))])
    cam = _camera(w, noise="none")
    try:
        cam.capture()
        obj, part = cam.object_mask(), cam.part_mask()
        lid, body = (obj == 0) & (part == 1), (obj == 0) & (part == 0)
        assert lid.sum() > 100 and body.sum() > 100
        maps = {t: cam.task_map(t) for t in ("carry", "pour", "handover", "open")}
        for m in maps.values():
            assert m.dtype == np.float32 and m.shape == (480, 640) and np.all(m[obj == -1] == 0.0)
        assert np.all(maps["carry"][obj == 0] == 1.0)
        assert np.all(maps["open"][lid] == 1.0) and np.all(maps["open"][body] == 0.0)  # open takes the lid
        assert np.all(maps["pour"][lid] == 0.0) and np.all(maps["pour"][body] == 1.0)  # pour avoids the opening
    finally:
        cam.close()


def test_d435_noise_model_and_determinism(render_world: SimWorld) -> None:
    w = render_world
    w.reset(3)
    cam = _camera(w, noise="d435")
    try:
        f = cam.capture()
        truth = cam.true_depth()
        both = f.valid & (truth > 0)
        err = f.depth_m[both] - truth[both]
        z = truth[both]
        sigma = z**2 * 0.08 / (615.0 * 0.05)
        assert 0.5 < float(np.std(err / np.sqrt(sigma**2 + 0.001**2 / 12))) < 1.5  # the modelled axial noise
        assert np.allclose(np.round(f.depth_m[both] / 0.001) * 0.001, f.depth_m[both], atol=1e-6)  # 1 mm depth unit
        holes = (truth > 0) & ~f.valid
        assert 0.001 < holes.mean() < 0.05
        w.reset(3)
        g = cam.capture()
        w.reset(3)
        h = cam.capture()
        assert np.array_equal(g.depth_m, h.depth_m) and np.array_equal(g.valid, h.valid)  # a seed gives the same frames
    finally:
        cam.close()


def test_wrist_camera_rides_on_the_palm(render_world: SimWorld) -> None:
    w = render_world
    w.reset(0)
    cam = _camera(w, mount="wrist", name="wrist-cam")
    try:
        assert w.hand is not None
        expected = w.hand.wrist_pose() @ cam._T_wrist_camera
        f = cam.capture()
        assert np.allclose(f.T_world_camera, expected, atol=1e-4)
        assert f.T_world_camera[2, 2] < -0.99  # looking down, along the approach axis
    finally:
        cam.close()


def test_no_camera_without_rendering() -> None:
    w = SimWorld(SimWorldConfig(render=False))
    w.reset(0)
    with pytest.raises(DeviceInitError, match="render"):
        SimDepthCamera(SimCameraConfig(), world=w).connect()
