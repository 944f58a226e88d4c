"""vtgrasp hardware abstraction layer: device interfaces, typed values, errors and the backend registry.

Importing ``hal`` imports no vendor library (pymodbus, python-can, sapien, ...); each backend is imported when a config asks
for it (:func:`hal.registry.create`).
"""

from hal.errors import (
    BackendUnavailableError,
    ConfigError,
    DeviceFaultError,
    DeviceInitError,
    DeviceOperationError,
    DeviceTimeoutError,
    FaultInfo,
    FaultSeverity,
    HalError,
    NotConnectedError,
    StaleDataError,
    VtgraspError,
    WorkspaceError,
)
from hal.interfaces import Arm, DepthCamera, Device, Gripper, TactileArray
from hal.layout import TaxelLayout, load_layout
from hal.registry import create
from hal.types import (
    ActivationState,
    CameraIntrinsics,
    DepthFrame,
    FingerCommand,
    FingerStatus,
    GripperCommand,
    GripperMode,
    GripperStatus,
    MotionState,
    ObjectDetection,
    TactileFrame,
)

__all__ = [
    "ActivationState", "Arm", "BackendUnavailableError", "CameraIntrinsics", "ConfigError", "DepthCamera", "DepthFrame",
    "Device", "DeviceFaultError", "DeviceInitError", "DeviceOperationError", "DeviceTimeoutError", "FaultInfo",
    "FaultSeverity", "FingerCommand", "FingerStatus", "Gripper", "GripperCommand", "GripperMode", "GripperStatus",
    "HalError", "MotionState", "NotConnectedError", "ObjectDetection", "StaleDataError", "TactileArray", "TactileFrame",
    "TaxelLayout", "VtgraspError", "WorkspaceError", "create", "load_layout",
]
