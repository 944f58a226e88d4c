"""RealSense backend without hardware: recordings written by the SDK itself (software_device + recorder) are played back
through the same SDK pipeline, depth-unit query, align block and intrinsics read that a live D400 goes through.

Exercised for real: pyrealsense2's pipeline/config start and stop, playback device, depth_units option, stream-profile
intrinsics (Brown-Conrady and inverse Brown-Conrady), the align processing block, frame conversion, the grabber thread,
staleness, restart after the stream stops (end of recording) and after the source disappears (file removed).
Not exercised: USB enumeration of a physical camera, its firmware and the live-device hot-plug path, which only differ in
what the SDK reports (the same RuntimeError and the same restart loop).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hal.errors import BackendUnavailableError, ConfigError, DeviceInitError, DeviceTimeoutError, StaleDataError
from hal.geometry import make_pose, rot_z
from hal.realsense.camera import RealSenseCamera, import_pyrealsense2
from hal.realsense.config import RealSenseConfig
from hal.registry import create
from tests.hal.conformance import check_camera, check_depth_frame, check_lifecycle

try:
    import_pyrealsense2()
except BackendUnavailableError as exc:  # e.g. a machine without libusb-1.0: say so rather than fail every test
    pytest.skip(f"pyrealsense2 unusable here: {exc}", allow_module_level=True)

import cv2  # noqa: E402

from tests.hal.realsense.recording import SERIAL, write_recording  # noqa: E402


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("rs")
    return {
        "basic": write_recording(d / "basic.db3", n_frames=20),
        "d405": write_recording(d / "d405.db3", n_frames=8, depth_units_m=0.0001, color=False, period_s=0.01),
        "inverse": write_recording(d / "inverse.db3", n_frames=3, color_model="inverse_brown_conrady",
                                   color_coeffs=(0.08, -0.05, 0.001, -0.002, 0.01), period_s=0.01),
        "brown": write_recording(d / "brown.db3", n_frames=3, color_model="brown_conrady",
                                 color_coeffs=(0.1, -0.2, 0.001, 0.002, 0.05), period_s=0.01),
    }


def test_conformance_and_registry(recordings: dict[str, Path]) -> None:
    pose = make_pose(rot_z(0.3), [0.5, 0.0, 0.8])
    cam = create("camera", {"type": "realsense", "playback_path": str(recordings["basic"]), "repeat_playback": True,
                            "T_world_camera": pose.tolist()})
    assert isinstance(cam, RealSenseCamera)
    cam.connect()
    try:
        check_lifecycle(cam)
        check_camera(cam, timeout_s=3.0)
        frame = cam.capture(timeout_s=3.0)
        check_depth_frame(frame)
        assert np.allclose(frame.T_world_camera, pose)
        assert frame.rgb is not None and frame.rgb.dtype == np.uint8 and np.all(frame.rgb[..., 1] == 200)
        assert SERIAL in str(cam)
        assert cam.latest(max_age_s=1.0).seq >= frame.seq
    finally:
        cam.close()


def test_depth_is_scaled_by_the_device_unit_and_invalid_pixels_are_zero(recordings: dict[str, Path]) -> None:
    # D405-like depth unit 0.1 mm, no alignment: every pixel can be checked against the raw counts the recording holds
    cfg = RealSenseConfig(playback_path=str(recordings["d405"]), enable_color=False, align_to_color=False,
                          min_depth_m=0.01, max_depth_m=0.1, realtime_playback=False)
    with RealSenseCamera(cfg) as cam:
        assert cam.depth_scale_m == pytest.approx(1e-4, rel=1e-6)
        frame = cam.latest(max_age_s=5.0)
        w, h = cam.intrinsics.width, cam.intrinsics.height
        k = cam.stats.device_frame_number
        raw = np.tile(np.linspace(500, 900, w), (h, 1)).astype(np.uint16) + np.uint16(k)
        expect = raw.astype(np.float32) * np.float32(1e-4)
        assert frame.depth_m.dtype == np.float32 and frame.valid.dtype == np.bool_
        inner = np.ones((h, w), bool)
        inner[:4, :4] = False
        inner[-4:, -4:] = False
        assert np.allclose(frame.depth_m[inner], expect[inner], atol=1e-7)
        assert frame.valid[inner].all()
        assert not frame.valid[:4, :4].any() and not frame.valid[-4:, -4:].any(), "hole and beyond-range pixels invalid"
        assert np.all(frame.depth_m[~frame.valid] == 0.0)
        assert cam.intrinsics.K[0, 0] == pytest.approx(0.9 * w)


def test_brown_conrady_coefficients_are_opencv_order(recordings: dict[str, Path]) -> None:
    cfg = RealSenseConfig(playback_path=str(recordings["brown"]), realtime_playback=False)
    with RealSenseCamera(cfg) as cam:
        assert np.allclose(cam.intrinsics.dist, [0.1, -0.2, 0.001, 0.002, 0.05], atol=1e-7)


def test_inverse_brown_conrady_is_converted_to_an_equivalent_opencv_model(recordings: dict[str, Path]) -> None:
    rs = import_pyrealsense2()
    cfg = RealSenseConfig(playback_path=str(recordings["inverse"]), realtime_playback=False)
    with RealSenseCamera(cfg) as cam:
        intr = cam.intrinsics
        w, h = intr.width, intr.height
        sdk = rs.intrinsics()
        sdk.width, sdk.height, sdk.fx, sdk.fy, sdk.ppx, sdk.ppy = w, h, intr.fx, intr.fy, intr.cx, intr.cy
        sdk.model, sdk.coeffs = rs.distortion.inverse_brown_conrady, [0.08, -0.05, 0.001, -0.002, 0.01]
        pixels = [(u, v) for u in np.linspace(0, w - 1, 7) for v in np.linspace(0, h - 1, 5)]
        # off the fit grid: the SDK's deprojection gives the ray, OpenCV with our coefficients must project it back
        rays = np.array([rs.rs2_deproject_pixel_to_point(sdk, [float(u), float(v)], 1.0) for u, v in pixels])
        back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), intr.K, intr.dist)
        err = np.linalg.norm(back.reshape(-1, 2) - np.array(pixels), axis=1)
        assert err.max() < 0.05, err.max()
        # and OpenCV's undistortion agrees with the SDK's deprojection
        und = cv2.undistortPoints(np.array(pixels, dtype=np.float64).reshape(-1, 1, 2), intr.K, intr.dist).reshape(-1, 2)
        assert np.abs(und - rays[:, :2]).max() * intr.fx < 0.05
        assert not np.allclose(intr.dist, 0.0)


def test_end_of_stream_goes_stale_then_restarts(recordings: dict[str, Path]) -> None:
    cfg = RealSenseConfig(playback_path=str(recordings["basic"]), reconnect_after_s=0.6, reconnect_interval_s=0.3,
                          frame_timeout_s=0.1, stale_after_s=0.2)
    with RealSenseCamera(cfg) as cam:
        first = cam.capture(timeout_s=2.0)
        deadline = time.monotonic() + 5.0
        while True:  # the 20-frame recording ends after ~0.5 s: the newest frame then ages past stale_after_s
            try:
                cam.latest()
            except StaleDataError as exc:
                assert "old" in str(exc)
                break
            assert time.monotonic() < deadline, "a finished recording must go stale"
            time.sleep(0.05)
        after = cam.capture(timeout_s=5.0)  # arrives only after the restart
        assert after.seq > first.seq
        assert cam.stats.reconnects >= 1


def test_source_gone_then_back(recordings: dict[str, Path], tmp_path: Path) -> None:
    path = tmp_path / "unplug.db3"
    path.write_bytes(recordings["basic"].read_bytes())
    cfg = RealSenseConfig(playback_path=str(path), reconnect_after_s=0.3, reconnect_interval_s=0.2, frame_timeout_s=0.1)
    with RealSenseCamera(cfg) as cam:
        cam.capture(timeout_s=2.0)
        hidden = tmp_path / "unplugged.db3"
        os.rename(path, hidden)  # "unplug": every restart attempt now fails
        deadline = time.monotonic() + 6.0
        while cam.stats.failed_restarts == 0:
            assert time.monotonic() < deadline, "restarts must be attempted while the source is gone"
            time.sleep(0.05)
        with pytest.raises(DeviceTimeoutError, match="does not exist"):
            cam.capture(timeout_s=0.3)
        assert cam.is_connected, "the camera keeps trying; it does not give up"
        os.rename(hidden, path)  # "plug back in"
        frame = cam.capture(timeout_s=5.0)
        check_depth_frame(frame)
        assert cam.stats.reconnects >= 1


def test_connect_failures_are_init_errors_and_leave_nothing_running(tmp_path: Path) -> None:
    cam = RealSenseCamera(RealSenseConfig(playback_path=str(tmp_path / "missing.db3")))
    with pytest.raises(DeviceInitError, match="does not exist"):
        cam.connect()
    assert not cam.is_connected
    cam.close()
    live = RealSenseCamera(RealSenseConfig(serial="000000000000", connect_timeout_s=1.0))  # no such camera here
    with pytest.raises(DeviceInitError, match="no RealSense camera with serial 000000000000"):
        live.connect()
    assert not live.is_connected


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="align_to_color"):
        RealSenseConfig(enable_color=False, align_to_color=True)
    with pytest.raises(ConfigError, match="playback_path"):
        RealSenseConfig(playback_path="x.mp4")
    with pytest.raises(ConfigError, match="max_depth_m"):
        RealSenseConfig(min_depth_m=1.0, max_depth_m=0.5)
    with pytest.raises(ConfigError, match="T_world_camera"):
        RealSenseConfig(T_world_camera=((1.0, 0.0), (0.0, 1.0)))
    with pytest.raises(ConfigError, match="camera.width_px"):
        create("camera", {"type": "realsense", "width_px": 0})


def test_missing_package_is_backend_unavailable_with_the_install_hint() -> None:
    code = (
        "import sys; sys.modules['pyrealsense2'] = None\n"
        "from hal.errors import BackendUnavailableError\n"
        "from hal.realsense.camera import RealSenseCamera\n"
        "from hal.realsense.config import RealSenseConfig\n"
        "try:\n    RealSenseCamera(RealSenseConfig()).connect()\n"
        "except BackendUnavailableError as exc:\n    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[3])
    assert "vtgrasp[realsense]" in out.stdout, out.stdout + out.stderr


def test_frames_pass_through_the_encoder_unchanged(recordings: dict[str, Path]) -> None:
    from hal.types import DepthFrame
    from perception.encoder import EncoderConfig, VisuotactileEncoder

    cfg = RealSenseConfig(playback_path=str(recordings["basic"]), repeat_playback=True, align_to_color=False)
    with RealSenseCamera(cfg) as cam:
        frame = cam.capture(timeout_s=3.0)
    h, w = frame.depth_m.shape
    # identity encoding: full view at the frame's own size, metres, no inpainting: the depth channel is the frame itself
    enc = VisuotactileEncoder(EncoderConfig(representation="none", output_height_px=h, output_width_px=w,
                                            depth_normalization="none", inpaint=False))
    no_taxels = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool))
    out = enc.encode(frame, *no_taxels)
    assert out.shape == (1, h, w) and out.dtype == np.float32
    assert np.array_equal(out[0][frame.valid], frame.depth_m[frame.valid])
    # and the camera's frame encodes exactly like a hand-built DepthFrame with the same arrays: nothing backend-specific
    plain = DepthFrame(depth_m=frame.depth_m.copy(), valid=frame.valid.copy(), timestamp_s=0.0, seq=0,
                       intrinsics=frame.intrinsics, T_world_camera=np.eye(4))
    default = VisuotactileEncoder(EncoderConfig(representation="none", output_height_px=24, output_width_px=32))
    assert np.array_equal(default.encode(frame, *no_taxels), default.encode(plain, *no_taxels))
