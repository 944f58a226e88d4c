"""The device contracts every backend implements, sim or real. One small interface per category.

Lifecycle (all devices): ``connect()`` opens the device and cleans up after itself on any failure; ``close()`` is idempotent;
devices are context managers (``with dev: ...`` connects and closes); ``str(dev)`` is the identity used in logs and errors
(port, slave id, bus). Every blocking call takes an explicit ``timeout_s``; none relies on a library default.

Errors come from :mod:`hal.errors` only. Optional capabilities raise ``NotImplementedError``.
Implementations document only where they differ from these docstrings.
"""

from __future__ import annotations

import abc
from types import TracebackType
from typing import TypeVar

import numpy as np

from hal.geometry import Pose, as_pose
from hal.layout import TaxelLayout
from hal.types import (
    CameraIntrinsics,
    DepthFrame,
    FingerCommand,
    GripperCommand,
    GripperMode,
    GripperStatus,
    TactileFrame,
)

_D = TypeVar("_D", bound="Device")


class Device(abc.ABC):
    """Connect / close lifecycle shared by every device."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the device. Raises DeviceInitError (or BackendUnavailableError) and leaves nothing open on failure."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device. Safe to call more than once and after a failed connect."""

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool:
        """True between a successful ``connect()`` and ``close()``."""

    def __enter__(self: _D) -> _D:
        self.connect()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class Gripper(Device):
    """A Robotiq-style adaptive gripper (3-Finger or 2F), in the 0..255 register scale of the vendor.

    ``command`` is the one primitive that moves fingers; ``move``, ``open`` and ``grasp`` are written once here on top of it.
    (``close()`` is the Device lifecycle method: it releases the port and never moves the fingers.)
    """

    @abc.abstractmethod
    def activate(self, *, force: bool = False, timeout_s: float = 10.0) -> GripperStatus:
        """Make the gripper ready. If it is already active and not faulted, nothing is sent (so a restarted driver never
        re-activates a gripper holding an object) unless ``force`` is True. Waits for the activation to complete."""

    @abc.abstractmethod
    def reset(self, *, timeout_s: float = 2.0) -> GripperStatus:
        """Clear rACT (deactivate). Needed after a major fault before ``activate(force=True)``."""

    @abc.abstractmethod
    def set_mode(self, mode: GripperMode, *, timeout_s: float = 5.0) -> GripperStatus:
        """Change the grasping mode and wait until the mode change completes (3F gIMC == 3)."""

    @abc.abstractmethod
    def command(self, cmd: GripperCommand) -> GripperCommand:
        """Send a command without waiting for motion. Returns the command actually sent (after clipping to the limits
        configured for this gripper; clipping is logged)."""

    @abc.abstractmethod
    def status(self, *, max_age_s: float | None = None) -> GripperStatus:
        """The latest status. With a polling thread this returns its newest sample; ``max_age_s`` raises StaleDataError
        when that sample is older. Without one, it reads the device (a bus round trip)."""

    @abc.abstractmethod
    def wait_for_motion(self, *, timeout_s: float) -> GripperStatus:
        """Block until the fingers stop (at target or on an object), or raise DeviceTimeoutError."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop the fingers where they are (clear rGTO)."""

    def auto_release(self, *, timeout_s: float = 5.0) -> GripperStatus:
        """Emergency release (rATR). Optional capability."""
        raise NotImplementedError(f"{self} does not support auto-release")

    @property
    @abc.abstractmethod
    def mode(self) -> GripperMode:
        """The mode the gripper is in (from the last status)."""

    def move(
        self,
        position: int,
        *,
        speed: int = 255,
        force: int = 150,
        mode: GripperMode | None = None,
        wait: bool = True,
        timeout_s: float = 5.0,
    ) -> GripperStatus:
        """Move all fingers to ``position`` (0 open .. 255 closed) in ``mode`` (default: the current mode)."""
        cmd = GripperCommand(
            fingers=FingerCommand(position=position, speed=speed, force=force),
            mode=self.mode if mode is None else mode,
        )
        self.command(cmd)
        if not wait:
            return self.status()
        return self.wait_for_motion(timeout_s=timeout_s)

    def open(self, *, speed: int = 255, force: int = 150, timeout_s: float = 5.0) -> GripperStatus:
        return self.move(0, speed=speed, force=force, timeout_s=timeout_s)

    def grasp(self, *, speed: int = 255, force: int = 150, timeout_s: float = 5.0) -> GripperStatus:
        """Close all fingers fully (they stop on an object: ``status.object_detected``)."""
        return self.move(255, speed=speed, force=force, timeout_s=timeout_s)


class TactileArray(Device):
    """An array of pressure taxels laid out as ``layout`` says, sim or real (TakkTile)."""

    @property
    @abc.abstractmethod
    def layout(self) -> TaxelLayout:
        """Which taxel is where; frames index their arrays in ``layout.taxels`` order."""

    @abc.abstractmethod
    def read(self, *, timeout_s: float = 0.1) -> TactileFrame:
        """The next frame newer than the last one returned, or DeviceTimeoutError after ``timeout_s``."""

    @abc.abstractmethod
    def tare(self, *, n_frames: int = 100, timeout_s: float = 5.0) -> None:
        """Take the baseline as the median of ``n_frames`` frames with nothing touching the pads."""

    def latest(self, *, max_age_s: float = 0.05) -> TactileFrame:
        """The newest frame, which must be at most ``max_age_s`` old (StaleDataError otherwise). Optional capability."""
        raise NotImplementedError(f"{self} keeps no latest frame; use read()")


class DepthCamera(Device):
    """A depth camera (with optional colour). Frames are float32 metres in the OpenCV camera frame."""

    @property
    @abc.abstractmethod
    def intrinsics(self) -> CameraIntrinsics:
        """K and distortion of the depth stream (after alignment, if the backend aligns)."""

    @property
    @abc.abstractmethod
    def T_world_camera(self) -> Pose:
        """The camera's pose in the world (robot base) frame, from config or hand-eye calibration."""

    @abc.abstractmethod
    def capture(self, *, timeout_s: float = 1.0) -> DepthFrame:
        """A fresh frame taken after this call started, or DeviceTimeoutError."""


class Arm(Device):
    """Moves the wrist: the gripper's root frame ("wrist") to poses ``T_world_wrist`` in the world (robot base) frame."""

    @abc.abstractmethod
    def wrist_pose(self) -> Pose:
        """The measured T_world_wrist now."""

    @abc.abstractmethod
    def move_to(self, T_world_wrist: Pose, *, speed_m_s: float = 0.25, timeout_s: float = 10.0) -> Pose:
        """Move the wrist to the goal along a collision-free path (straight line in sim); returns the pose reached.
        Goals outside the configured workspace raise WorkspaceError (or are clipped where the backend says so)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop motion now."""

    def lift(self, height_m: float, *, speed_m_s: float = 0.25, timeout_s: float = 10.0) -> Pose:
        """Move the wrist straight up (world +z) by ``height_m`` keeping its orientation."""
        T = as_pose(self.wrist_pose(), name="wrist_pose").copy()
        T[:3, 3] += np.array([0.0, 0.0, height_m])
        return self.move_to(T, speed_m_s=speed_m_s, timeout_s=timeout_s)
