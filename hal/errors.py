"""The project's error hierarchy: one root, device errors split by the phase in which things went wrong.

Vendor exceptions (pymodbus, python-can, smbus2, sapien, pyrealsense2, ur_rtde) are translated into these exactly once,
at the transport, with ``raise ... from`` so the original traceback is kept. Callers above the HAL catch these only.

    VtgraspError                    the root: every error the project raises on purpose (message, optional device and fix)
    ├── ConfigError                 invalid configuration or argument (field path named); ValueError too. Never a device state
    └── HalError                    a device or backend failed (the upper floors root their own errors at VtgraspError:
        │                           model, checkpoint, dataset, collection, fine-tuning)
        ├── WorkspaceError          a goal outside the arm's workspace: that candidate cannot be reached (skipped, not a fault)
        ├── DeviceInitError         connect failed: port missing, permission, device absent
        │   └── BackendUnavailableError   the backend's Python package is not installed (install hint given)
        ├── DeviceOperationError    a running device failed an operation (bad frame, CRC, exception response)
        │   ├── DeviceTimeoutError  no (valid) answer within the explicit timeout; TimeoutError too
        │   └── StaleDataError      the newest data is older than allowed
        └── DeviceFaultError        the device itself reports a fault code (code, meaning, what to do)
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class VtgraspError(Exception):
    """Root of every error vtgrasp raises on purpose. ``device`` names the device (or part) involved, ``hint`` the fix."""

    def __init__(self, message: str, *, device: str | None = None, hint: str | None = None) -> None:
        self.device = device
        self.hint = hint
        text = f"{device}: {message}" if device else message
        if hint:
            text = f"{text} (fix: {hint})"
        super().__init__(text)


class HalError(VtgraspError):
    """Base of every error raised by a vtgrasp device or backend."""


class ConfigError(VtgraspError, ValueError):
    """A configuration value is invalid. ``field`` names the offending field path, e.g. ``gripper.timeout_s``."""

    def __init__(self, field: str, message: str, *, hint: str | None = None) -> None:
        self.field = field
        super().__init__(f"config field '{field}': {message}", hint=hint)


class WorkspaceError(HalError):
    """The arm refuses a goal outside its workspace (before moving): that candidate cannot be reached from here."""


class DeviceInitError(HalError):
    """The device could not be opened or identified (missing port, permissions, wrong device)."""


class BackendUnavailableError(DeviceInitError):
    """The backend named in the config needs a Python package that is not installed."""


class DeviceOperationError(HalError):
    """A connected device failed an operation: malformed or corrupt reply, exception response, lost link."""


class DeviceTimeoutError(DeviceOperationError, TimeoutError):
    """No valid answer arrived within the explicit timeout."""


class StaleDataError(DeviceOperationError):
    """The newest sample is older than the caller allows; the producer (thread, bus, bridge) has stalled."""


class NotConnectedError(DeviceOperationError):
    """An operation was called on a device that is not connected (call ``connect()`` or use ``with``)."""


class FaultSeverity(str, Enum):
    """How a fault must be handled (Robotiq manuals: priority faults vs major faults)."""

    INFO = "info"  # informational; the device goes on
    PRIORITY = "priority"  # the action is delayed; wait and retry (e.g. activation must complete first)
    MINOR = "minor"  # the device recovers by itself
    MAJOR = "major"  # a reset and re-activation is required; only done when asked


@dataclass(frozen=True)
class FaultInfo:
    """A device fault code with its documented meaning and what the operator should do."""

    code: int
    meaning: str
    severity: FaultSeverity
    action: str

    @property
    def is_fault(self) -> bool:
        return self.code != 0


class DeviceFaultError(HalError):
    """The device reports a fault code. Carries the code, its meaning, its severity and what to do."""

    def __init__(self, fault: FaultInfo, *, device: str | None = None) -> None:
        self.fault = fault
        super().__init__(
            f"device fault 0x{fault.code:02X} ({fault.severity.value}): {fault.meaning}",
            device=device,
            hint=fault.action,
        )

    @property
    def code(self) -> int:
        return self.fault.code
