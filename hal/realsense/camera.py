"""A :class:`~hal.interfaces.DepthCamera` on pyrealsense2 for Intel RealSense D400-series cameras.

Differs from the interface docstrings only where said here:

- A background thread reads framesets from the SDK pipeline and keeps the newest one as a :class:`~hal.types.DepthFrame`:
  depth (aligned to the colour camera when configured) scaled by the device's depth unit to float32 metres, invalid pixels
  (no return, outside ``[min_depth_m, max_depth_m]``) 0 with ``valid`` False, colour as RGB uint8.
  ``timestamp_s`` is the host's ``time.monotonic()`` when the frameset arrived; the device clock is in :attr:`stats`.
- :meth:`latest` returns that newest frame if it is fresh enough (StaleDataError otherwise); :meth:`capture` waits for one
  that arrived after the call started.
- When no frame arrives for ``reconnect_after_s`` (cable pulled, USB reset, end of a recording) the thread stops the
  pipeline and restarts it every ``reconnect_interval_s`` until frames flow again; intrinsics are re-read each time.
- Intrinsics and distortion are read from the stream profile. The SDK's plain Brown-Conrady coefficients are OpenCV's
  (k1 k2 p1 p2 k3); for its modified and inverse Brown-Conrady models (colour sensors) OpenCV coefficients are fitted by
  least squares to the SDK's own projection (the fit error is logged).

pyrealsense2 raises ``RuntimeError`` for every failure; those are translated here, once, into :mod:`hal.errors`.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import (
    BackendUnavailableError,
    DeviceInitError,
    DeviceTimeoutError,
    NotConnectedError,
    StaleDataError,
)
from hal.geometry import Pose
from hal.interfaces import DepthCamera
from hal.lifecycle import DeviceLifecycle
from hal.realsense.config import RealSenseConfig
from hal.registry import INSTALL_HINTS
from hal.types import CameraIntrinsics, DepthFrame

log = logging.getLogger(__name__)

LIBUSB_HINT = "install the system library libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0)"


def import_pyrealsense2() -> ModuleType:
    """Import pyrealsense2 or raise BackendUnavailableError with the install hint (the package, or libusb under it)."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        missing_lib = "libusb" in str(exc)
        hint = LIBUSB_HINT if missing_lib else INSTALL_HINTS["pyrealsense2"]
        raise BackendUnavailableError(f"the realsense camera backend cannot import pyrealsense2: {exc}", hint=hint) from exc
    return rs


def fit_opencv_distortion(rs: ModuleType, intr: Any) -> tuple[NDArray[np.float64], float]:
    """OpenCV coefficients (k1 k2 p1 p2 k3) that reproduce the SDK's own projection of a stream's distortion model.

    The SDK's models differ from OpenCV's in the order the terms apply (modified Brown-Conrady) or in direction and by
    SDK version (inverse Brown-Conrady), so no coefficient copy is safe. Instead rays over the whole image are projected
    with the installed SDK (``rs2_project_point_to_pixel``) and OpenCV's model, linear in its coefficients, is fitted to
    them by least squares. Returns the coefficients and the RMS fit error in pixels.
    """
    fx, fy, cx, cy = float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy)
    w, h = int(intr.width), int(intr.height)
    xs, ys = np.meshgrid(np.linspace(-cx / fx, (w - cx) / fx, 24), np.linspace(-cy / fy, (h - cy) / fy, 18))
    xu, yu = xs.ravel(), ys.ravel()
    pix = np.array([rs.rs2_project_point_to_pixel(intr, [float(x), float(y), 1.0]) for x, y in zip(xu, yu, strict=True)])
    xd, yd = (pix[:, 0] - cx) / fx, (pix[:, 1] - cy) / fy
    r2 = xu * xu + yu * yu
    # OpenCV: xd = xu (1 + k1 r2 + k2 r4 + k3 r6) + 2 p1 xu yu + p2 (r2 + 2 xu^2), and the same for y with p1/p2 swapped
    ax = np.stack([xu * r2, xu * r2**2, 2 * xu * yu, r2 + 2 * xu * xu, xu * r2**3], axis=1)
    ay = np.stack([yu * r2, yu * r2**2, r2 + 2 * yu * yu, 2 * xu * yu, yu * r2**3], axis=1)
    A = np.concatenate([ax, ay])
    b = np.concatenate([xd - xu, yd - yu])
    coeffs, *_ = np.linalg.lstsq(A, b, rcond=None)
    err = A @ coeffs - b
    n = len(xu)
    rms_px = float(np.sqrt(np.mean((err[:n] * fx) ** 2 + (err[n:] * fy) ** 2)))
    return coeffs, rms_px


def intrinsics_from_sdk(rs: ModuleType, intr: Any) -> CameraIntrinsics:
    """Convert ``rs.intrinsics`` into OpenCV-convention :class:`CameraIntrinsics`."""
    K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
    coeffs = np.asarray(list(intr.coeffs), dtype=np.float64)[:5]
    model = intr.model
    if model == rs.distortion.none or not np.any(coeffs):
        dist = np.zeros(5)
    elif model == rs.distortion.brown_conrady:  # the SDK's plain Brown-Conrady is OpenCV's model, same order
        dist = coeffs.copy()
    elif model in (rs.distortion.modified_brown_conrady, rs.distortion.inverse_brown_conrady):
        dist, rms_px = fit_opencv_distortion(rs, intr)
        log.info("%s %s fitted to OpenCV %s (rms %.4f px)", model, coeffs.tolist(), dist.tolist(), rms_px)
        if rms_px > 0.5:
            log.warning("OpenCV's distortion model matches this stream only to %.2f px rms", rms_px)
    else:
        raise DeviceInitError(
            f"distortion model {model} has no OpenCV k1 k2 p1 p2 k3 equivalent",
            hint="use a D400-series depth or colour stream",
        )
    return CameraIntrinsics(width=int(intr.width), height=int(intr.height), K=K, dist=dist)


@dataclass
class CameraStats:
    """Counters of the grabber thread, for health checks and logs."""

    frames: int = 0
    reconnects: int = 0
    failed_restarts: int = 0
    device_frame_number: int = -1
    device_timestamp_ms: float = float("nan")
    last_error: str = ""
    started_at_s: float = field(default_factory=time.monotonic)


class RealSenseCamera(DeviceLifecycle, DepthCamera):
    """A D400-series camera, live (``serial``) or played back (``playback_path``)."""

    config_class = RealSenseConfig

    def __init__(self, config: RealSenseConfig) -> None:
        self.config = config
        self._T_world_camera = config.pose()
        self._rs: ModuleType | None = None
        self._pipeline: Any = None
        self._align: Any = None
        self._depth_scale = 0.0
        self._intrinsics: CameraIntrinsics | None = None
        self._device_name = ""
        self._serial = config.serial
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: DepthFrame | None = None
        self._seq = 0
        self._last_frame_at_s = 0.0
        self.stats = CameraStats()

    def __str__(self) -> str:
        if self.config.playback_path:
            name = os.path.basename(self.config.playback_path)
            return f"realsense(playback {name}" + (f", serial {self._serial})" if self._serial else ")")
        return f"realsense({self._device_name or 'D400'} serial {self._serial or 'any'})"

    # ------------------------------------------------------------------ lifecycle

    @property
    def is_connected(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _open(self) -> None:
        self._rs = import_pyrealsense2()
        self._stop.clear()
        self.stats = CameraStats()
        with self._cond:
            self._latest = None
        try:
            self._start_pipeline()
            self._last_frame_at_s = time.monotonic()
            self._thread = threading.Thread(target=self._run, name=f"{self}-grabber", daemon=True)
            self._thread.start()
            self._wait_for_frame(after_seq=-1, not_before_s=0.0, timeout_s=self.config.connect_timeout_s)
        except DeviceTimeoutError as exc:
            raise DeviceInitError(
                f"no frame within connect_timeout_s={self.config.connect_timeout_s}: {self.stats.last_error or exc}",
                device=str(self), hint="check the USB 3 cable and port (rs-enumerate-devices), or raise connect_timeout_s",
            ) from exc
        log.info("%s connected: %dx%d, depth unit %.6f m", self, self.intrinsics.width, self.intrinsics.height,
                 self._depth_scale)

    def _release(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=self.config.frame_timeout_s + 2.0)
            if thread.is_alive():
                log.warning("%s: grabber thread did not stop in time", self)
        self._stop_pipeline()

    # ------------------------------------------------------------------ DepthCamera

    @property
    def intrinsics(self) -> CameraIntrinsics:
        if self._intrinsics is None:
            raise NotConnectedError("intrinsics are read from the device; call connect() first", device=str(self))
        return self._intrinsics

    @property
    def T_world_camera(self) -> Pose:
        return self._T_world_camera.copy()

    @property
    def depth_scale_m(self) -> float:
        """Metres per raw depth count, as the device reports it (0.001 on most D400, 0.0001 on the D405)."""
        return self._depth_scale

    def capture(self, *, timeout_s: float = 1.0) -> DepthFrame:
        self._require_connected()
        t_call = time.monotonic()
        with self._cond:
            seq = self._latest.seq if self._latest is not None else -1
        return self._wait_for_frame(after_seq=seq, not_before_s=t_call, timeout_s=timeout_s)

    def latest(self, *, max_age_s: float | None = None) -> DepthFrame:
        """The newest frame, at most ``max_age_s`` (default ``stale_after_s``) old, else StaleDataError."""
        self._require_connected()
        limit = self.config.stale_after_s if max_age_s is None else max_age_s
        with self._cond:
            frame = self._latest
        if frame is None:
            raise StaleDataError("no frame received yet", device=str(self))
        age = time.monotonic() - frame.timestamp_s
        if age > limit:
            raise StaleDataError(
                f"newest frame is {age:.3f} s old (> {limit} s); reconnects so far: {self.stats.reconnects}"
                + (f"; last error: {self.stats.last_error}" if self.stats.last_error else ""),
                device=str(self),
            )
        return frame

    # ------------------------------------------------------------------ internals

    def _wait_for_frame(self, *, after_seq: int, not_before_s: float, timeout_s: float) -> DepthFrame:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                frame = self._latest
                if frame is not None and frame.seq > after_seq and frame.timestamp_s >= not_before_s:
                    return frame
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set():
                    break
                self._cond.wait(min(remaining, 0.1))
        raise DeviceTimeoutError(
            f"no new frame within {timeout_s} s"
            + (f" (last error: {self.stats.last_error})" if self.stats.last_error else ""),
            device=str(self),
        )

    def _start_pipeline(self) -> None:
        rs = self._rs
        assert rs is not None
        cfg = rs.config()
        c = self.config
        if c.playback_path:
            if not os.path.isfile(c.playback_path):
                raise DeviceInitError(f"recording {c.playback_path!r} does not exist", device=str(self))
            cfg.enable_device_from_file(c.playback_path, c.repeat_playback)
            cfg.enable_stream(rs.stream.depth)
            if c.enable_color:
                cfg.enable_stream(rs.stream.color)
        else:
            # pipeline.start() waits about 15 s for an absent camera, ignoring every timeout we could give it: look first
            present = self._present_serials()
            if not present or (c.serial and c.serial not in present):
                raise DeviceInitError(
                    f"no RealSense camera {('with serial ' + c.serial) if c.serial else ''} is connected; found "
                    f"{present or 'none'}",
                    device=str(self),
                    hint="plug it into a USB 3 port, install the udev rules (docs/hardware.md), check rs-enumerate-devices",
                )
            if c.serial:
                cfg.enable_device(c.serial)
            cfg.enable_stream(rs.stream.depth, c.width_px, c.height_px, rs.format.z16, c.fps)
            if c.enable_color:
                cfg.enable_stream(rs.stream.color, c.width_px, c.height_px, rs.format.rgb8, c.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(cfg)
        except RuntimeError as exc:
            raise DeviceInitError(
                f"could not start the camera: {exc}",
                device=str(self),
                hint="is it plugged into USB 3 and are the udev rules installed (docs/hardware.md)? "
                "A wrong serial or a stream size the camera lacks fails here too",
            ) from exc
        try:
            device = profile.get_device()
            if c.playback_path:
                device.as_playback().set_real_time(c.realtime_playback)
            self._depth_scale = float(device.first_depth_sensor().get_depth_scale())
            if device.supports(rs.camera_info.name):
                self._device_name = device.get_info(rs.camera_info.name)
            if device.supports(rs.camera_info.serial_number):
                self._serial = device.get_info(rs.camera_info.serial_number)
            stream = rs.stream.color if c.align_to_color else rs.stream.depth
            intr = profile.get_stream(stream).as_video_stream_profile().get_intrinsics()
            self._intrinsics = intrinsics_from_sdk(rs, intr)
            self._align = rs.align(rs.stream.color) if c.align_to_color else None
        except RuntimeError as exc:
            self._stop_pipeline(pipeline)
            raise DeviceInitError(f"camera started but its streams could not be read: {exc}", device=str(self)) from exc
        except BaseException:
            self._stop_pipeline(pipeline)
            raise
        if self._depth_scale <= 0:
            self._stop_pipeline(pipeline)
            raise DeviceInitError(f"device reports depth unit {self._depth_scale}", device=str(self))
        self._pipeline = pipeline

    def _present_serials(self) -> list[str]:
        rs = self._rs
        assert rs is not None
        try:
            devices = rs.context().query_devices()
            return [d.get_info(rs.camera_info.serial_number) for d in devices
                    if d.supports(rs.camera_info.serial_number)]
        except RuntimeError as exc:
            raise DeviceInitError(f"could not list RealSense devices: {exc}", device=str(self)) from exc

    def _stop_pipeline(self, pipeline: Any = None) -> None:
        target = pipeline if pipeline is not None else self._pipeline
        if pipeline is None:
            self._pipeline = None
        if target is None:
            return
        try:
            target.stop()
        except RuntimeError as exc:  # already stopped, or the device vanished: nothing left to release
            log.debug("%s: pipeline stop: %s", self, exc)

    def _run(self) -> None:
        timeout_ms = int(self.config.frame_timeout_s * 1000)
        while not self._stop.is_set():
            pipeline = self._pipeline
            if pipeline is None:
                self._restart()
                continue
            try:
                ok, frames = pipeline.try_wait_for_frames(timeout_ms)
            except RuntimeError as exc:  # device lost mid-stream
                ok, frames = False, None
                self.stats.last_error = str(exc)
            if ok:
                try:
                    frame = self._convert(frames)
                except (RuntimeError, ValueError) as exc:
                    self.stats.last_error = f"bad frameset: {exc}"
                    log.warning("%s: dropped a frameset: %s", self, exc)
                    continue
                if frame is not None:
                    with self._cond:
                        self._latest = frame
                        self._cond.notify_all()
                    self._last_frame_at_s = frame.timestamp_s
                continue
            if time.monotonic() - self._last_frame_at_s > self.config.reconnect_after_s:
                log.warning("%s: no frame for %.1f s; restarting the pipeline", self, self.config.reconnect_after_s)
                self._stop_pipeline()

    def _restart(self) -> None:
        if self._stop.wait(self.config.reconnect_interval_s):
            return
        try:
            self._start_pipeline()
        except DeviceInitError as exc:
            self.stats.failed_restarts += 1
            self.stats.last_error = str(exc)
            log.warning("%s: still gone: %s", self, exc)
            return
        self.stats.reconnects += 1
        self._last_frame_at_s = time.monotonic()
        log.warning("%s: reconnected (reconnect %d)", self, self.stats.reconnects)

    def _convert(self, frames: Any) -> DepthFrame | None:
        now = time.monotonic()
        if self._align is not None:
            frames = self._align.process(frames)
        depth = frames.get_depth_frame()
        if not depth:
            return None
        raw = np.asanyarray(depth.get_data())
        intr = self.intrinsics
        if raw.shape != (intr.height, intr.width):
            raise ValueError(f"depth image {raw.shape} does not match the intrinsics {intr.height}x{intr.width}")
        depth_m = raw.astype(np.float32) * np.float32(self._depth_scale)
        valid = (raw > 0) & (depth_m >= self.config.min_depth_m) & (depth_m <= self.config.max_depth_m)
        depth_m[~valid] = 0.0
        rgb = None
        if self.config.enable_color:
            color = frames.get_color_frame()
            if color:
                img = np.asanyarray(color.get_data())
                if img.shape == (intr.height, intr.width, 3):
                    rgb = np.array(img, dtype=np.uint8)
                    if color.get_profile().format() == self._rs.format.bgr8:  # type: ignore[union-attr]
                        rgb = rgb[..., ::-1].copy()
        self.stats.frames += 1
        self.stats.device_frame_number = int(depth.get_frame_number())
        self.stats.device_timestamp_ms = float(depth.get_timestamp())
        self._seq += 1
        return DepthFrame(
            depth_m=depth_m,
            valid=valid,
            timestamp_s=now,
            seq=self._seq,
            intrinsics=intr,
            T_world_camera=self._T_world_camera.copy(),
            rgb=rgb,
        )
