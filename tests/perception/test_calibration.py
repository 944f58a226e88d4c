"""Hand-eye calibration: known answers from synthetic poses (noise-free and noisy), from ChArUco images rendered by
OpenCV, live collection through the HAL interfaces, and the `vtgrasp calibrate hand-eye` command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from hal.geometry import Pose, as_pose, invert, look_at, make_pose, rot_x, rot_y, rot_z
from hal.interfaces import Arm, DepthCamera
from hal.types import CameraIntrinsics, DepthFrame
from perception.calibration import (
    METHODS,
    CalibrationError,
    CharucoBoardSpec,
    collect_samples,
    detect_board,
    load_samples,
    render_board_view,
    rotation_angle_deg,
    save_samples,
    solve_hand_eye,
    solve_samples,
    wrist_poses_around,
)
from runtime.cli import main

K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
INTR = CameraIntrinsics(width=640, height=480, K=K)
SPEC = CharucoBoardSpec()  # 7x5 squares of 4 cm, 3 cm markers
T_BASE_CAMERA = look_at([0.55, 0.05, 0.95], [0.5, 0.0, 0.0])  # fixed camera above the table (eye-to-hand)
T_WRIST_BOARD = make_pose(rot_z(0.15), [-0.14, -0.10, 0.06])  # board on the gripper, face up to the camera
T_WRIST_CAMERA = make_pose(rot_z(math.pi / 2) @ rot_x(0.1), [0.06, 0.0, 0.04])  # camera on the wrist (eye-in-hand)
T_BASE_BOARD = make_pose(rot_x(math.pi) @ rot_z(0.3), [0.40, 0.08, 0.0])  # board on the table, face up
WRIST_CENTER = make_pose(rot_x(math.pi), [0.5, 0.0, 0.5])  # tool pointing down


def err(T: Pose, truth: Pose) -> tuple[float, float]:
    return float(np.linalg.norm(T[:3, 3] - truth[:3, 3])), rotation_angle_deg(truth[:3, :3].T @ T[:3, :3])


def synthetic(setup: str, n: int = 12, seed: int = 1) -> tuple[list[Pose], list[Pose]]:
    wrists = wrist_poses_around(WRIST_CENTER, n, tilt_deg=15.0, shift_m=0.04, seed=seed)
    if setup == "eye_to_hand":
        boards = [invert(T_BASE_CAMERA) @ W @ T_WRIST_BOARD for W in wrists]
    else:
        boards = [invert(W @ T_WRIST_CAMERA) @ T_BASE_BOARD for W in wrists]
    return wrists, boards


def perturb(T: Pose, rng: np.random.Generator, sigma_m: float, sigma_deg: float) -> Pose:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    import cv2

    R, _ = cv2.Rodrigues(axis * math.radians(rng.normal(0.0, sigma_deg)))
    return make_pose(T[:3, :3] @ R, T[:3, 3] + rng.normal(0.0, sigma_m, 3))


@pytest.mark.parametrize("setup,truth", [("eye_to_hand", T_BASE_CAMERA), ("eye_in_hand", T_WRIST_CAMERA)])
@pytest.mark.parametrize("method", [m for m in METHODS if m != "auto"])
def test_noise_free_poses_recover_the_transform(setup: str, truth: Pose, method: str) -> None:
    wrists, boards = synthetic(setup)
    result = solve_hand_eye(wrists, boards, setup=setup, method=method)
    dt, dr = err(result.T, truth)
    assert dt < 1e-3 and dr < 0.1, (method, dt, dr)
    assert result.translation_rms_m < 1e-4 and result.rotation_rms_deg < 0.01, "perfect data: residual ~ 0"
    fixed = T_WRIST_BOARD if setup == "eye_to_hand" else T_BASE_BOARD
    assert err(result.T_fixed, fixed)[0] < 1e-3


@pytest.mark.parametrize("setup,truth", [("eye_to_hand", T_BASE_CAMERA), ("eye_in_hand", T_WRIST_CAMERA)])
def test_noisy_poses_give_honest_residuals(setup: str, truth: Pose) -> None:
    wrists, boards = synthetic(setup, n=20, seed=3)
    rng = np.random.default_rng(7)
    sigma_m, sigma_deg = 0.001, 0.1  # per axis board-pose noise, like a ChArUco detection at 1 m
    noisy = [perturb(B, rng, sigma_m, sigma_deg) for B in boards]
    result = solve_hand_eye(wrists, noisy, setup=setup, method="auto")
    # the residual reflects the noise: for isotropic per-axis noise the deviation norm is about sqrt(3) sigma, plus
    # the rotation noise times the lever arm (~0.5 m); it is neither hidden (~0) nor wildly inflated
    assert 0.5 * sigma_m < result.translation_rms_m < 15 * sigma_m, result.translation_rms_m
    assert 0.3 * sigma_deg < result.rotation_rms_deg < 5 * sigma_deg, result.rotation_rms_deg
    dt, dr = err(result.T, truth)
    assert dt < 3 * result.translation_rms_m + 1e-3 and dr < 3 * result.rotation_rms_deg, (dt, dr)
    assert len(result.methods_tried) == 7 and result.method in result.methods_tried
    # a sample whose board slipped by 2 cm stands out as the worst one
    noisy[5] = make_pose(noisy[5][:3, :3], noisy[5][:3, 3] + [0.02, 0.0, 0.0])
    bad = solve_hand_eye(wrists, noisy, setup=setup, method="park")
    assert bad.worst_sample == 5
    assert bad.translation_max_m > 3 * result.translation_rms_m


def test_degenerate_or_too_few_samples_are_refused() -> None:
    wrists = [make_pose(rot_z(a), [0.5, 0.0, 0.5]) for a in np.linspace(0.0, 1.0, 6)]  # one rotation axis only
    boards = [invert(T_BASE_CAMERA) @ W @ T_WRIST_BOARD for W in wrists]
    with pytest.raises(CalibrationError, match="two distinct axes"):
        solve_hand_eye(wrists, boards)
    with pytest.raises(CalibrationError, match="at least 3"):
        solve_hand_eye(wrists[:2], boards[:2])
    with pytest.raises(ValueError, match="setup"):
        solve_hand_eye(wrists, boards, setup="eye_on_hand")


def test_rendered_board_is_detected_at_its_pose() -> None:
    T = make_pose(rot_x(0.3) @ rot_y(-0.2) @ rot_z(0.1), [-0.12, -0.08, 0.45])
    img = render_board_view(SPEC, INTR, T)
    det = detect_board(img, SPEC, INTR)
    assert det is not None and det.n_corners == (SPEC.squares_x - 1) * (SPEC.squares_y - 1)
    assert det.reprojection_rms_px < 0.5
    dt, dr = err(det.T_camera_board, T)
    assert dt < 2e-3 and dr < 0.3, (dt, dr)
    assert detect_board(np.full((480, 640), 128, np.uint8), SPEC, INTR) is None


def _rendered(setup: str, n: int = 12) -> tuple[list[Pose], list[np.ndarray]]:
    wrists = wrist_poses_around(WRIST_CENTER, n, tilt_deg=10.0, shift_m=0.03, seed=5)
    if setup == "eye_to_hand":
        views = [invert(T_BASE_CAMERA) @ W @ T_WRIST_BOARD for W in wrists]
    else:
        views = [invert(W @ T_WRIST_CAMERA) @ T_BASE_BOARD for W in wrists]
    return wrists, [render_board_view(SPEC, INTR, V) for V in views]


@pytest.mark.parametrize("setup,truth", [("eye_to_hand", T_BASE_CAMERA), ("eye_in_hand", T_WRIST_CAMERA)])
def test_rendered_images_calibrate(setup: str, truth: Pose) -> None:
    wrists, images = _rendered(setup)
    dets = [detect_board(img, SPEC, INTR) for img in images]
    assert all(d is not None for d in dets), "every rendered view shows the board"
    result = solve_hand_eye(wrists, [d.T_camera_board for d in dets if d], setup=setup, method="auto")
    dt, dr = err(result.T, truth)
    # image-based: detection error (~0.1 px) limits it; it stays within a few mm and a fraction of a degree
    assert dt < 3e-3 and dr < 0.3, (dt, dr)
    assert result.translation_rms_m < 3e-3 and result.rotation_rms_deg < 0.3


class _Switch:
    """connect/close/is_connected of the rig's two stand-ins: nothing to open."""

    _on = False

    def connect(self) -> None:
        self._on = True

    def close(self) -> None:
        self._on = False

    @property
    def is_connected(self) -> bool:
        return self._on


class RigArm(_Switch, Arm):
    """A perfect arm for the collection test: it is wherever it was sent."""

    def __init__(self) -> None:
        self._T = WRIST_CENTER.copy()

    def __str__(self) -> str:
        return "rig-arm"

    def wrist_pose(self) -> Pose:
        return self._T.copy()

    def move_to(self, T_world_wrist: Pose, *, speed_m_s: float = 0.25, timeout_s: float = 10.0) -> Pose:
        self._T = as_pose(T_world_wrist)
        return self._T.copy()

    def stop(self) -> None:
        return None


class RigCamera(_Switch, DepthCamera):
    """A fixed camera that renders the board the arm holds (eye-to-hand), through OpenCV."""

    def __init__(self, arm: RigArm) -> None:
        self.arm = arm
        self.seq = 0

    def __str__(self) -> str:
        return "rig-camera"

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return INTR

    @property
    def T_world_camera(self) -> Pose:
        return T_BASE_CAMERA.copy()

    def capture(self, *, timeout_s: float = 1.0) -> DepthFrame:
        gray = render_board_view(SPEC, INTR, invert(T_BASE_CAMERA) @ self.arm.wrist_pose() @ T_WRIST_BOARD)
        self.seq += 1
        return DepthFrame(depth_m=np.full((480, 640), 0.9, np.float32), valid=np.ones((480, 640), bool),
                          timestamp_s=float(self.seq), seq=self.seq, intrinsics=INTR, T_world_camera=T_BASE_CAMERA,
                          rgb=np.repeat(gray[..., None], 3, axis=2))


def test_live_collection_save_load_and_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    arm = RigArm()
    cam = RigCamera(arm)
    poses = wrist_poses_around(WRIST_CENTER, 10, tilt_deg=10.0, shift_m=0.03, seed=2)
    samples = collect_samples(arm, cam, poses, SPEC, settle_s=0.0)
    assert len(samples) == 10 and all(s.detection is not None for s in samples)
    direct = solve_samples(samples, setup="eye_to_hand")
    assert err(direct.T, T_BASE_CAMERA)[0] < 3e-3

    sample_dir = tmp_path / "samples"
    save_samples(sample_dir, samples, INTR, SPEC)
    loaded, intr, spec = load_samples(sample_dir)
    assert spec == SPEC and np.allclose(intr.K, INTR.K) and len(loaded) == 10
    assert all(np.allclose(a.T_base_wrist, b.T_base_wrist) for a, b in zip(loaded, samples, strict=True))

    config = tmp_path / "robot.yaml"
    config.write_text(yaml.safe_dump({"camera": {"type": "realsense", "serial": "123"}, "arm": {"type": "ur",
                                                                                               "host": "10.0.0.2"}}))
    rc = main(["calibrate", "hand-eye", "--samples", str(sample_dir), "--config", str(config), "--write",
               "--method", "auto"])
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and report["accepted"] and report["written"] == str(config)
    assert report["n_samples"] == 10 and report["residual"]["translation_rms_mm"] < 3.0
    written = yaml.safe_load(config.read_text())
    assert written["camera"]["serial"] == "123" and written["arm"]["host"] == "10.0.0.2", "the rest is kept"
    T = np.asarray(written["camera"]["T_world_camera"])
    assert err(T, T_BASE_CAMERA)[0] < 3e-3 and err(T, T_BASE_CAMERA)[1] < 0.3
    assert written["hand_eye"]["setup"] == "eye_to_hand"
    from hal.config import config_from_dict
    from hal.realsense.config import RealSenseConfig

    section = {k: v for k, v in written["camera"].items() if k != "type"}  # the written section is a valid camera config
    assert np.allclose(config_from_dict(RealSenseConfig, section, path="camera").pose(), T)

    # a residual over the limit writes nothing and exits 1
    before = config.read_text()
    rc = main(["calibrate", "hand-eye", "--samples", str(sample_dir), "--config", str(config), "--write",
               "--max-residual-mm", "0.0001"])
    assert rc == 1 and config.read_text() == before
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["accepted"] is False
    # no input at all is a usage error
    assert main(["calibrate", "hand-eye"]) == 2
