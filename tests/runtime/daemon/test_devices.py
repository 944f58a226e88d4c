"""CalibratedCamera: the config's extrinsics / intrinsics replace the camera's own, fixed (eye-to-hand) or on the wrist
(eye-in-hand). The inner camera here is a minimal DepthCamera serving a constant frame (the wrapper is what is tested)."""

from __future__ import annotations

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.geometry import Pose, make_pose, rot_z
from hal.interfaces import DepthCamera
from hal.types import CameraIntrinsics, DepthFrame
from runtime.daemon.devices import CalibratedCamera

K = CameraIntrinsics(width=8, height=6, K=np.array([[10.0, 0, 4], [0, 10.0, 3], [0, 0, 1]]))


class ConstantCamera(DepthCamera):
    def __init__(self) -> None:
        self.connected = False
        self.seq = 0

    def __str__(self) -> str:
        return "constant-camera"

    def connect(self) -> None:
        self.connected = True

    def close(self) -> None:
        self.connected = False

    @property
    def is_connected(self) -> bool:
        return self.connected

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return K

    @property
    def T_world_camera(self) -> Pose:
        return np.eye(4)

    def capture(self, *, timeout_s: float = 1.0) -> DepthFrame:
        self.seq += 1
        return DepthFrame(depth_m=np.full((6, 8), 0.5, np.float32), valid=np.ones((6, 8), bool), timestamp_s=0.0, seq=self.seq,
                          intrinsics=K, T_world_camera=np.eye(4))


def test_a_fixed_pose_and_intrinsics_replace_the_cameras_own() -> None:
    T = make_pose(rot_z(0.3), (0.1, 0.2, 0.9))
    K2 = CameraIntrinsics(width=8, height=6, K=np.array([[12.0, 0, 4.1], [0, 12.0, 3.1], [0, 0, 1]]), dist=np.array([0.1, 0, 0, 0, 0]))
    with CalibratedCamera(ConstantCamera(), T_world_camera=T, intrinsics=K2) as cam:
        f = cam.capture()
        assert np.allclose(f.T_world_camera, T) and np.allclose(cam.T_world_camera, T)
        assert f.intrinsics.fx == 12.0 and f.intrinsics.dist[0] == 0.1 and cam.intrinsics is K2
        assert str(cam) == "constant-camera" and f.depth_m[0, 0] == np.float32(0.5)


def test_eye_in_hand_follows_the_wrist_at_capture_time() -> None:
    wrist = {"T": make_pose(np.eye(3), (0.5, 0.0, 0.4))}
    T_wc = make_pose(np.eye(3), (0.0, -0.04, 0.07))
    with CalibratedCamera(ConstantCamera(), T_wrist_camera=T_wc, wrist_pose=lambda: wrist["T"]) as cam:
        assert np.allclose(cam.capture().T_world_camera[:3, 3], (0.5, -0.04, 0.47))
        wrist["T"] = make_pose(rot_z(np.pi / 2), (0.2, 0.1, 0.3))
        f = cam.capture()
        assert np.allclose(f.T_world_camera, wrist["T"] @ T_wc)


def test_wrong_combinations_are_config_errors() -> None:
    with pytest.raises(ConfigError):
        CalibratedCamera(ConstantCamera(), T_wrist_camera=np.eye(4))  # no wrist pose source
    with pytest.raises(ConfigError):
        CalibratedCamera(ConstantCamera(), T_world_camera=np.eye(4), T_wrist_camera=np.eye(4), wrist_pose=lambda: np.eye(4))
    small = CameraIntrinsics(width=4, height=3, K=np.array([[5.0, 0, 2], [0, 5.0, 1.5], [0, 0, 1]]))
    cam = CalibratedCamera(ConstantCamera(), intrinsics=small)
    with pytest.raises(ConfigError, match="differs"):
        cam.connect()
    assert not cam.is_connected
