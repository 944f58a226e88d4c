"""A :class:`~hal.interfaces.DepthCamera` that serves the depth frames of a dataset recorded by this project (policy.dataset),
for offline runs (the daemon, the planner, the encoder on logged real frames) and tests.

Differs from the interface docstrings only where said here:

- ``capture`` returns the next observation's frame in id order (only ``scene_id``'s when set), starting again after the
  last one when ``loop`` is on, else DeviceTimeoutError. Depth, validity, RGB, intrinsics (with distortion) and
  ``T_world_camera`` are the recorded ones, bit for bit; ``seq`` and ``timestamp_s`` are the replay's own (increasing),
  so callers that check freshness work unchanged. ``period_s`` paces frames like a live camera would.
- ``intrinsics`` and ``T_world_camera`` are those of the frame served last (the first one before any capture).
- Corrupt observations are skipped with a warning (the reader lists them in ``skipped``); a dataset with none readable
  is an error.

It reaches the registry as ``camera.type: replay`` through the ``vtgrasp.backends`` entry point in pyproject.toml (the
HAL floor never imports this one).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from hal.config import check_positive
from hal.errors import ConfigError, DeviceInitError, DeviceTimeoutError
from hal.geometry import Pose
from hal.interfaces import DepthCamera
from hal.lifecycle import DeviceLifecycle
from hal.types import CameraIntrinsics, DepthFrame
from policy.dataset import CorruptRecordError, DatasetError, DatasetReader

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ReplayCameraConfig:
    """Which recorded frames to serve, and how."""

    # The dataset directory written by policy.dataset.DatasetWriter (sim collection or the daemon's real-grasp log).
    dataset_path: str
    # Serve only this scene's observations ("" = every observation in the dataset).
    scene_id: str = ""
    # After the last frame: start again (True) or raise DeviceTimeoutError (False: a run over the log ends).
    loop: bool = True
    # Minimum time between two frames, like a live camera's frame period (0: as fast as capture is called).
    period_s: float = 0.0
    # How long to wait for the dataset's lock when a writer holds it.
    lock_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if not isinstance(self.dataset_path, str) or not self.dataset_path:
            raise ConfigError("dataset_path", "must name a dataset directory")
        check_positive("period_s", self.period_s, allow_zero=True)
        check_positive("lock_timeout_s", self.lock_timeout_s)


class ReplayCamera(DeviceLifecycle, DepthCamera):
    """Frames from a recorded dataset."""

    config_class = ReplayCameraConfig

    def __init__(self, config: ReplayCameraConfig) -> None:
        self.config = config
        self._reader: DatasetReader | None = None
        self._ids: list[int] = []
        self._next = 0
        self._seq = 0
        self._last_served_s = -float("inf")
        self._current: DepthFrame | None = None
        self.served_observation_id: int | None = None  # which observation the last frame came from

    def __str__(self) -> str:
        scene = f", scene {self.config.scene_id}" if self.config.scene_id else ""
        return f"replay({Path(self.config.dataset_path).name}{scene})"

    @property
    def is_connected(self) -> bool:
        return self._reader is not None

    def _open(self) -> None:
        try:
            # migrate=False: a camera must never rewrite a dataset; an old one is upgraded with `vtgrasp dataset`
            reader = DatasetReader(self.config.dataset_path, migrate=False, lock_timeout_s=self.config.lock_timeout_s)
        except DatasetError as exc:
            raise DeviceInitError(f"cannot open the dataset: {exc}", device=str(self)) from exc
        try:
            ids = reader.observation_ids(scene_id=self.config.scene_id or None)
            if not ids:
                raise DeviceInitError("the dataset has no observation" + (f" in scene {self.config.scene_id!r}"
                                                                           if self.config.scene_id else ""),
                                      device=str(self))
            self._reader, self._ids, self._next = reader, ids, 0
            self._current = self._load_next(peek=True)
        except BaseException:
            reader.close()
            self._reader = None
            raise

    def _release(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()

    def _require(self) -> DatasetReader:
        self._require_connected()
        assert self._reader is not None
        return self._reader

    @property
    def intrinsics(self) -> CameraIntrinsics:
        self._require()
        assert self._current is not None
        return self._current.intrinsics

    @property
    def T_world_camera(self) -> Pose:
        self._require()
        assert self._current is not None
        return self._current.T_world_camera.copy()

    def _load_next(self, *, peek: bool = False) -> DepthFrame:
        reader = self._require()
        tried = 0
        while tried < len(self._ids):
            if self._next >= len(self._ids):
                if not self.config.loop:
                    raise DeviceTimeoutError(f"end of the recording ({len(self._ids)} frames) and loop is off",
                                             device=str(self))
                self._next = 0
            oid = self._ids[self._next]
            if not peek:
                self._next += 1
            tried += 1
            try:
                frame = reader.observation(oid).frame
            except CorruptRecordError as exc:
                log.warning("%s: skipping observation %d: %s", self, oid, exc)
                if peek:
                    self._next += 1
                continue
            if not peek:
                self.served_observation_id = oid
            return frame
        raise DeviceInitError("no observation in the dataset could be read", device=str(self))

    def capture(self, *, timeout_s: float = 1.0) -> DepthFrame:
        self._require()
        wait = self._last_served_s + self.config.period_s - time.monotonic()
        if wait > timeout_s:
            raise DeviceTimeoutError(f"next frame due in {wait:.3f} s, after timeout_s={timeout_s}", device=str(self))
        if wait > 0:
            time.sleep(wait)
        recorded = self._load_next()
        self._seq += 1
        now = time.monotonic()
        self._last_served_s = now
        frame = DepthFrame(
            depth_m=recorded.depth_m,
            valid=recorded.valid,
            timestamp_s=now,
            seq=self._seq,
            intrinsics=recorded.intrinsics,
            T_world_camera=recorded.T_world_camera,
            rgb=recorded.rgb,
        )
        self._current = frame
        return frame
