"""Typed values that cross the HAL: gripper commands and status, tactile frames, depth frames, camera intrinsics.

Conventions (the same for every backend, sim or real):
- SI units in names: ``*_s`` seconds, ``*_m`` metres, ``*_kpa`` kilopascal, ``*_c`` degrees Celsius.
- Timestamps are ``time.monotonic()`` seconds on the host that read the data (sim: simulated seconds since the world reset).
- Gripper positions, speeds and forces stay in the Robotiq 0..255 register scale, because that is what the gripper accepts and
  what the published count-to-angle mapping of the kinematics takes; everything else (angles, poses) is SI.
- Poses are 4x4 ``T_a_b`` matrices (see :mod:`hal.geometry`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError, FaultInfo, FaultSeverity

FINGERS_3F = ("A", "B", "C")  # A: the middle finger, opposite B and C (Robotiq manual lettering)
SCISSOR = "S"
NO_FAULT = FaultInfo(0, "no fault", FaultSeverity.INFO, "none")


class GripperMode(IntEnum):
    """Grasping mode (rMOD / gMOD of the 3-Finger gripper). The 2F has only BASIC."""

    BASIC = 0
    PINCH = 1
    WIDE = 2
    SCISSOR = 3


class ActivationState(IntEnum):
    """Activation / mode-change progress (3F gIMC; the 2F's gSTA maps onto RESET, ACTIVATING and READY)."""

    RESET = 0  # reset, or automatic release
    ACTIVATING = 1
    MODE_CHANGING = 2
    READY = 3  # activation and mode change complete


class MotionState(IntEnum):
    """Motion status of the fingers (3F gSTA; derived from gOBJ on the 2F)."""

    MOVING = 0
    SOME_STOPPED = 1  # one or two fingers stopped before the requested position
    ALL_STOPPED = 2  # all fingers stopped before the requested position (e.g. on an object)
    AT_TARGET = 3  # all fingers at the requested position


class ObjectDetection(IntEnum):
    """Per-finger object status (gDTx on the 3F, gOBJ on the 2F)."""

    MOVING = 0
    CONTACT_OPENING = 1
    CONTACT_CLOSING = 2
    AT_TARGET = 3  # at the requested position, no object (2F: or object lost)


def _check_count(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) <= 255:
        raise ConfigError(name, f"must be an integer count in 0..255, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class FingerCommand:
    """Requested position (0 open .. 255 closed), speed (0 slowest .. 255) and force (0 weakest .. 255) of one finger."""

    position: int
    speed: int = 255
    force: int = 150

    def __post_init__(self) -> None:
        for name in ("position", "speed", "force"):
            _check_count(name, getattr(self, name))


@dataclass(frozen=True, kw_only=True)
class GripperCommand:
    """One full command to the gripper.

    ``fingers`` drives all fingers together unless ``finger_b`` / ``finger_c`` are given (individual control, rICF); then
    ``fingers`` drives finger A. ``scissor`` given means individual scissor control (rICS). The 2F uses ``fingers`` only.
    """

    fingers: FingerCommand
    mode: GripperMode = GripperMode.BASIC
    activate: bool = True  # rACT: False resets the gripper
    go: bool = True  # rGTO: move to the requested position
    auto_release: bool = False  # rATR: emergency auto-release (opens the fingers, then a reset is needed)
    finger_b: FingerCommand | None = None
    finger_c: FingerCommand | None = None
    scissor: FingerCommand | None = None

    def __post_init__(self) -> None:
        if (self.finger_b is None) != (self.finger_c is None):
            raise ConfigError("finger_b/finger_c", "individual finger control needs both finger_b and finger_c")

    @property
    def individual_fingers(self) -> bool:
        return self.finger_b is not None

    @property
    def individual_scissor(self) -> bool:
        return self.scissor is not None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["mode"] = self.mode.name.lower()
        return d


@dataclass(frozen=True, kw_only=True)
class FingerStatus:
    """Status of one finger (or the scissor axis): requested echo, actual position, raw current, object detection."""

    requested: int
    position: int
    current_raw: int  # raw gCU count; the manuals disagree on its scale (x10 mA vs x0.1 mA), so no SI value is claimed
    object: ObjectDetection


@dataclass(frozen=True, kw_only=True)
class GripperStatus:
    """Decoded status of a gripper at one instant.

    ``fingers`` holds "A", "B", "C" and "S" (scissor) on the 3F, and "A" alone on the 2F.
    """

    model: str
    activated: bool
    mode: GripperMode
    go: bool
    activation: ActivationState
    motion: MotionState
    fingers: dict[str, FingerStatus]
    fault: FaultInfo = NO_FAULT
    timestamp_s: float = 0.0

    @property
    def ready(self) -> bool:
        """Activated and no activation or mode change in progress."""
        return self.activated and self.activation == ActivationState.READY

    @property
    def object_detected(self) -> bool:
        """At least one finger stopped by contact while closing."""
        return any(f.object == ObjectDetection.CONTACT_CLOSING for k, f in self.fingers.items() if k != SCISSOR)

    @property
    def moving(self) -> bool:
        return self.go and self.motion == MotionState.MOVING

    def counts(self) -> tuple[int, int, int, int]:
        """(A, B, C, S) actual positions; the 2F repeats A for B and C and reports S = 0."""
        a = self.fingers["A"].position
        b = self.fingers.get("B", self.fingers["A"]).position
        c = self.fingers.get("C", self.fingers["A"]).position
        s = self.fingers[SCISSOR].position if SCISSOR in self.fingers else 0
        return a, b, c, s

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "activated": self.activated,
            "ready": self.ready,
            "mode": self.mode.name.lower(),
            "go": self.go,
            "activation": self.activation.name.lower(),
            "motion": self.motion.name.lower(),
            "object_detected": self.object_detected,
            "fingers": {
                k: {
                    "requested": f.requested,
                    "position": f.position,
                    "current_raw": f.current_raw,
                    "object": f.object.name.lower(),
                }
                for k, f in self.fingers.items()
            },
            "fault": {
                "code": self.fault.code,
                "meaning": self.fault.meaning,
                "severity": self.fault.severity.value,
                "action": self.fault.action,
            },
            "timestamp_s": self.timestamp_s,
        }


@dataclass(frozen=True, kw_only=True, eq=False)
class TactileFrame:
    """One sample of every taxel, in the layout's cell order (index i = ``layout.taxels[i]``).

    ``pressure_kpa`` is the compensated absolute pressure; ``delta_kpa`` is the pressure above the tared, drift-tracked
    baseline, which is what contact detection and the encoder use. Cells with ``valid == False`` (dead, missing, saturated,
    not yet seen) carry NaN pressures and never report contact: a missing cell is never read as zero pressure. A cell pressed
    past the top of its range stays valid and in contact, its pressure clipped at the top of the range (a lower bound).
    """

    seq: int
    timestamp_s: float
    layout_id: str
    padc: NDArray[np.uint16]
    tadc: NDArray[np.uint16]
    pressure_kpa: NDArray[np.float32]
    delta_kpa: NDArray[np.float32]
    temperature_c: NDArray[np.float32]
    contact: NDArray[np.bool_]
    valid: NDArray[np.bool_]
    dropped_before: int = 0  # frames lost on the link just before this one (sequence gap)

    def __post_init__(self) -> None:
        n = len(self.padc)
        for name in ("tadc", "pressure_kpa", "delta_kpa", "temperature_c", "contact", "valid"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"TactileFrame.{name} has shape {getattr(self, name).shape}, expected ({n},)")

    @property
    def n_taxels(self) -> int:
        return len(self.padc)

    def to_dict(self) -> dict[str, Any]:
        def f(a: NDArray[Any]) -> list[float | None]:
            return [None if not math.isfinite(float(x)) else round(float(x), 4) for x in a]

        return {
            "seq": self.seq,
            "timestamp_s": self.timestamp_s,
            "layout_id": self.layout_id,
            "padc": self.padc.astype(int).tolist(),
            "tadc": self.tadc.astype(int).tolist(),
            "pressure_kpa": f(self.pressure_kpa),
            "delta_kpa": f(self.delta_kpa),
            "temperature_c": f(self.temperature_c),
            "contact": self.contact.astype(bool).tolist(),
            "valid": self.valid.astype(bool).tolist(),
            "dropped_before": self.dropped_before,
        }


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraIntrinsics:
    """Pinhole intrinsics in OpenCV convention: K (3x3, pixels), distortion (OpenCV order k1 k2 p1 p2 k3), image size."""

    width: int
    height: int
    K: NDArray[np.float64]
    dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ConfigError("K", f"camera matrix must be 3x3, got shape {K.shape}")
        if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise ConfigError("K", "camera matrix must be finite with fx, fy > 0 and last row [0, 0, 1]")
        if self.width <= 0 or self.height <= 0:
            raise ConfigError("width/height", f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=np.float64).reshape(-1))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @classmethod
    def from_fov(cls, width: int, height: int, fovy_rad: float) -> CameraIntrinsics:
        fy = height / 2.0 / math.tan(fovy_rad / 2.0)
        K = np.array([[fy, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])
        return cls(width=width, height=height, K=K)

    def to_dict(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "K": self.K.tolist(), "dist": self.dist.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraIntrinsics:
        return cls(width=int(d["width"]), height=int(d["height"]), K=np.asarray(d["K"]), dist=np.asarray(d.get("dist", [0] * 5)))


@dataclass(frozen=True, kw_only=True, eq=False)
class DepthFrame:
    """A depth image in float32 metres along the camera's optical axis (z of the OpenCV camera frame).

    Invalid pixels (no return, beyond range, holes) have ``valid == False`` and ``depth_m == 0``.
    ``T_world_camera`` is the camera's pose when the frame was taken; ``rgb`` (H x W x 3 uint8) when the camera has colour.
    """

    depth_m: NDArray[np.float32]
    valid: NDArray[np.bool_]
    timestamp_s: float
    seq: int
    intrinsics: CameraIntrinsics
    T_world_camera: NDArray[np.float64]
    rgb: NDArray[np.uint8] | None = None

    def __post_init__(self) -> None:
        shape = (self.intrinsics.height, self.intrinsics.width)
        if self.depth_m.shape != shape or self.depth_m.dtype != np.float32:
            raise ValueError(f"depth_m must be float32 {shape}, got {self.depth_m.dtype} {self.depth_m.shape}")
        if self.valid.shape != shape or self.valid.dtype != np.bool_:
            raise ValueError(f"valid must be bool {shape}, got {self.valid.dtype} {self.valid.shape}")
        if self.rgb is not None and self.rgb.shape != (*shape, 3):
            raise ValueError(f"rgb must be {(*shape, 3)}, got {self.rgb.shape}")
