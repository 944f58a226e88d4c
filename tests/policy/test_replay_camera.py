"""The replay camera serves a dataset's recorded frames through the DepthCamera interface, bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hal.errors import ConfigError, DeviceInitError, DeviceTimeoutError
from hal.registry import BACKENDS, backends, create
from policy.dataset import DatasetWriter, Observation
from policy.dataset import synthetic as syn
from policy.replay_camera import ReplayCamera, ReplayCameraConfig
from tests.hal.conformance import check_camera, check_depth_frame, check_lifecycle


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Observation]]:
    path = tmp_path_factory.mktemp("replay") / "grasps"
    rng = np.random.default_rng(0)
    written = []
    with DatasetWriter(path) as w:
        for scene, n in (("s-a", 2), ("s-b", 3)):
            with w.scene(scene, seed=1):
                for _ in range(n):
                    obs = syn.observation(rng, scene_id=scene, source="real")
                    w.add_observation(obs)
                    written.append(obs)
    return path, written


def test_conformance_through_the_registry(dataset: tuple[Path, list[Observation]]) -> None:
    # found through the package's "vtgrasp.backends" entry point: hal.registry names no module above the HAL floor
    assert "replay" not in BACKENDS["camera"] and backends("camera")["replay"] == "policy.replay_camera:ReplayCamera"
    cam = create("camera", {"type": "replay", "dataset_path": str(dataset[0])})
    assert isinstance(cam, ReplayCamera)
    cam.connect()
    try:
        check_lifecycle(cam)
        check_camera(cam)
        check_depth_frame(cam.capture())
        assert "grasps" in str(cam)
    finally:
        cam.close()


def test_frames_are_the_recorded_ones_in_order_and_loop(dataset: tuple[Path, list[Observation]]) -> None:
    path, written = dataset
    with ReplayCamera(ReplayCameraConfig(dataset_path=str(path))) as cam:
        frames = [cam.capture() for _ in range(len(written) + 2)]
    for f, obs in zip(frames, written + written[:2], strict=True):
        r = obs.frame
        assert np.array_equal(f.depth_m, r.depth_m) and f.depth_m.dtype == np.float32
        assert np.array_equal(f.valid, r.valid)
        assert f.rgb is not None and r.rgb is not None and np.array_equal(f.rgb, r.rgb)
        assert np.array_equal(f.intrinsics.K, r.intrinsics.K) and np.array_equal(f.intrinsics.dist, r.intrinsics.dist)
        assert np.array_equal(f.T_world_camera, r.T_world_camera)
    assert [f.seq for f in frames] == sorted({f.seq for f in frames}), "seq increases"


def test_scene_filter_end_of_log_and_pacing(dataset: tuple[Path, list[Observation]]) -> None:
    path, written = dataset
    cfg = ReplayCameraConfig(dataset_path=str(path), scene_id="s-b", loop=False)
    with ReplayCamera(cfg) as cam:
        got = [cam.capture() for _ in range(3)]
        with pytest.raises(DeviceTimeoutError, match="end of the recording"):
            cam.capture()
    assert all(np.array_equal(g.depth_m, w.frame.depth_m) for g, w in zip(got, written[2:], strict=True))
    with ReplayCamera(ReplayCameraConfig(dataset_path=str(path), period_s=10.0)) as slow:
        slow.capture()
        with pytest.raises(DeviceTimeoutError, match="due in"):
            slow.capture(timeout_s=0.01)  # the next frame is 10 s away: say so instead of sleeping past the timeout


def test_open_errors(tmp_path: Path, dataset: tuple[Path, list[Observation]]) -> None:
    with pytest.raises(DeviceInitError, match="cannot open the dataset"):
        ReplayCamera(ReplayCameraConfig(dataset_path=str(tmp_path / "nothing"))).connect()
    cam = ReplayCamera(ReplayCameraConfig(dataset_path=str(dataset[0]), scene_id="no-such-scene"))
    with pytest.raises(DeviceInitError, match="no observation in scene"):
        cam.connect()
    assert not cam.is_connected
    with pytest.raises(ConfigError, match="dataset_path"):
        ReplayCameraConfig(dataset_path="")
