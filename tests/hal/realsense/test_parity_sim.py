"""Parity of the RealSense backend with the simulated camera: the same DepthFrame keys, dtypes, shapes, units and
conventions, so everything above the HAL (encoder, planner, dataset) cannot tell them apart."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hal.errors import BackendUnavailableError
from hal.realsense.camera import RealSenseCamera, import_pyrealsense2
from hal.realsense.config import RealSenseConfig
from hal.types import DepthFrame
from tests.hal.conformance import check_depth_frame

try:
    import_pyrealsense2()
except BackendUnavailableError as exc:
    pytest.skip(f"pyrealsense2 unusable here: {exc}", allow_module_level=True)

from tests.hal.realsense.recording import write_recording  # noqa: E402


def _shape_of(frame: DepthFrame) -> dict[str, object]:
    return {
        "fields": sorted(vars(frame)),
        "depth": (frame.depth_m.dtype, frame.depth_m.shape == (frame.intrinsics.height, frame.intrinsics.width)),
        "valid": (frame.valid.dtype, frame.valid.shape == frame.depth_m.shape),
        "rgb": None if frame.rgb is None else (frame.rgb.dtype, frame.rgb.shape == (*frame.depth_m.shape, 3)),
        "K": (frame.intrinsics.K.dtype, frame.intrinsics.K.shape),
        "dist": (frame.intrinsics.dist.dtype, frame.intrinsics.dist.shape),
        "pose": (frame.T_world_camera.dtype, frame.T_world_camera.shape),
        "invalid_are_zero": bool(np.all(frame.depth_m[~frame.valid] == 0.0)),
        "types": (type(frame.seq), type(frame.timestamp_s)),
    }


@pytest.mark.sim
@pytest.mark.slow
def test_realsense_and_sim_frames_have_the_same_form(tmp_path: Path) -> None:
    from hal.sim.camera import SimDepthCamera
    from hal.sim.config import SimCameraConfig
    from hal.sim.world import SimWorld

    world = SimWorld()
    try:
        world.reset(0)
        sim = SimDepthCamera(SimCameraConfig(width=64, height=48, fx=60.0, fy=60.0, cx=32.0, cy=24.0), world=world)
        sim.connect()
        try:
            sim_frame = sim.capture(timeout_s=60.0)
        finally:
            sim.close()
    finally:
        world.close()
    rec = write_recording(tmp_path / "parity.db3", n_frames=10, period_s=0.01)
    with RealSenseCamera(RealSenseConfig(playback_path=str(rec), repeat_playback=True)) as cam:
        real_frame = cam.capture(timeout_s=3.0)
    check_depth_frame(sim_frame)
    check_depth_frame(real_frame)
    assert _shape_of(real_frame) == _shape_of(sim_frame)
    # both in metres on a tabletop scale (sim: the table under a head camera; recording: 0.5-0.9 m)
    for f in (sim_frame, real_frame):
        d = f.depth_m[f.valid]
        assert 0.1 < float(np.median(d)) < 3.0
