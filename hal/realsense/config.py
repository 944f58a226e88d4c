"""Configuration of the RealSense depth camera backend."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from hal.config import check_int, check_positive, check_range
from hal.errors import ConfigError
from hal.geometry import Pose, as_pose

IDENTITY_4X4: tuple[tuple[float, ...], ...] = tuple(tuple(float(v) for v in row) for row in np.eye(4))

PLAYBACK_SUFFIXES = (".bag", ".db3")  # ROS1 bags (SDK <= 2.55) and the ROS2 sqlite bags that SDK 2.56+ records


def pose_field(name: str, value: tuple[tuple[float, ...], ...]) -> Pose:
    """Validate a 4x4 pose given as nested tuples (how YAML/JSON configs hold it) and return it as a matrix."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(name, f"must be a 4x4 nested list of numbers: {exc}") from exc
    return as_pose(arr, name=name)


@dataclass(frozen=True, kw_only=True)
class RealSenseConfig:
    """One D400-series camera (D415, D435, D435i, D455, D405), live or played back from a recording."""

    # Which camera: the serial number printed on it (``rs-enumerate-devices``). Empty: the first camera found; set it when
    # more than one camera is plugged in, so a restart never swaps them.
    serial: str = ""
    # Play a recording (.bag from the RealSense Viewer / SDK <= 2.55, .db3 from SDK >= 2.56) instead of a live camera:
    # offline runs and the tests. Width, height and fps then come from the recording.
    playback_path: str = ""
    # Stream size and rate. 848x480 is the D435's best depth resolution; 640x480 also suits the D415 and the colour sensor.
    width_px: int = 640
    height_px: int = 480
    fps: int = 30
    # Colour stream, needed for ChArUco hand-eye calibration and for pictures; the policy itself uses depth only.
    enable_color: bool = True
    # Reproject depth into the colour camera so depth and colour pixels coincide; intrinsics are then the colour stream's.
    align_to_color: bool = True
    # Depth outside [min_depth_m, max_depth_m] is marked invalid (D435 min-Z is about 0.1-0.3 m; beyond 3 m noise grows).
    min_depth_m: float = 0.1
    max_depth_m: float = 3.0
    # How long the grabber thread waits for one frameset before it checks whether the camera is gone.
    frame_timeout_s: float = 0.5
    # connect() returns only once the first frame arrived; it fails after this long (USB enumeration can take seconds).
    connect_timeout_s: float = 10.0
    # latest() without max_age_s: frames older than this are stale (two to three frame periods at 30 fps plus margin).
    stale_after_s: float = 0.5
    # No frame for this long: the camera is treated as unplugged and the pipeline is restarted until it comes back.
    reconnect_after_s: float = 2.0
    # Wait between restart attempts while the camera is gone.
    reconnect_interval_s: float = 1.0
    # Playback only: replay at the recorded rate (True) or as fast as frames are read (False); loop at the end or stop.
    realtime_playback: bool = True
    repeat_playback: bool = False
    # The camera's pose in the world (robot base) frame, 4x4 row-major, OpenCV camera axes; `vtgrasp calibrate hand-eye`
    # (eye-to-hand) writes it. The identity is a placeholder that only suits tests.
    T_world_camera: tuple[tuple[float, ...], ...] = IDENTITY_4X4

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px", "fps"):
            value = getattr(self, name)
            check_int(name, value, low=1)
        check_range("min_depth_m", self.min_depth_m, 0.0, 20.0)
        check_range("max_depth_m", self.max_depth_m, 0.0, 65.0)
        if self.max_depth_m <= self.min_depth_m:
            raise ConfigError("max_depth_m", f"must exceed min_depth_m ({self.min_depth_m}), got {self.max_depth_m}")
        for name in ("frame_timeout_s", "connect_timeout_s", "stale_after_s", "reconnect_after_s", "reconnect_interval_s"):
            check_positive(name, getattr(self, name))
        if self.align_to_color and not self.enable_color:
            raise ConfigError("align_to_color", "needs enable_color: depth can only be aligned to a colour stream")
        if self.playback_path and not self.playback_path.endswith(PLAYBACK_SUFFIXES):
            raise ConfigError("playback_path", f"must be a RealSense recording ({', '.join(PLAYBACK_SUFFIXES)}), got "
                              f"{os.path.basename(self.playback_path)!r}")
        if self.serial and self.playback_path:
            raise ConfigError("serial", "give either serial (live camera) or playback_path (recording), not both")
        object.__setattr__(self, "T_world_camera", tuple(tuple(float(v) for v in row) for row in self.pose()))

    def pose(self) -> Pose:
        """``T_world_camera`` as a 4x4 matrix."""
        return pose_field("T_world_camera", self.T_world_camera)
