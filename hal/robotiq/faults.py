"""Robotiq fault tables, one per model: the same gFLT code means different things on the 3F and the 2F (0x0E: scissor
interference vs overcurrent), so a code is only ever looked up together with its model.

Severities follow the manuals' grouping: *priority* faults delay the action (wait, or do what the action needs first),
*minor* faults clear by themselves, *major* faults need a reset and re-activation, which the driver only does on request.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from hal.errors import FaultInfo, FaultSeverity
from hal.types import NO_FAULT

P, MI, MA = FaultSeverity.PRIORITY, FaultSeverity.MINOR, FaultSeverity.MAJOR

_RESET_ACTIVATE = "reset, then activate again (activate(force=True); `vtgrasp robotiq activate --force-activate`)"

# 3-Finger gFLT (3F manual, table of gFLT; severities as the manual groups them).
FAULTS_3F: Mapping[int, FaultInfo] = MappingProxyType({
    0x00: NO_FAULT,
    0x05: FaultInfo(0x05, "action delayed: the (re)activation must complete first", P, "wait for activation to complete"),
    0x06: FaultInfo(0x06, "action delayed: the mode change must complete first", P, "wait for the mode change to complete"),
    0x07: FaultInfo(0x07, "the activation bit must be set before any action", P, "activate the gripper first"),
    0x09: FaultInfo(0x09, "the communication chip is not ready (may be booting)", MI, "wait a few seconds and retry"),
    0x0A: FaultInfo(0x0A, "mode change fault: interference detected on the scissor for less than 20 s", MI,
                    "remove what blocks fingers B and C; the gripper retries by itself"),
    0x0B: FaultInfo(0x0B, "automatic release in progress", MI, "wait for the release to finish, then reset and activate"),
    0x0D: FaultInfo(0x0D, "activation fault: interference or other error during activation", MA,
                    f"check that nothing blocks the fingers, then {_RESET_ACTIVATE}"),
    0x0E: FaultInfo(0x0E, "mode change fault: interference detected on the scissor for more than 20 s", MA,
                    f"remove what blocks fingers B and C, then {_RESET_ACTIVATE}"),
    0x0F: FaultInfo(0x0F, "automatic release completed", MA, _RESET_ACTIVATE),
})

# 2F-85 / 2F-140 gFLT (low nibble of status byte 2; 2F manual).
FAULTS_2F: Mapping[int, FaultInfo] = MappingProxyType({
    0x00: NO_FAULT,
    0x05: FaultInfo(0x05, "action delayed: the activation must complete first", P, "wait for activation to complete"),
    0x07: FaultInfo(0x07, "the activation bit must be set before any action", P, "activate the gripper first"),
    0x08: FaultInfo(0x08, "maximum operating temperature exceeded (>= 85 C internally)", MI,
                    "let the gripper cool down below 80 C"),
    0x09: FaultInfo(0x09, "no communication during at least 1 second", MI, "check the cable; poll the gripper continuously"),
    0x0A: FaultInfo(0x0A, "under minimum operating voltage", MA, f"check the 24 V supply, then {_RESET_ACTIVATE}"),
    0x0B: FaultInfo(0x0B, "automatic release in progress", MA, "wait for the release to finish, then reset and activate"),
    0x0C: FaultInfo(0x0C, "internal fault", MA, "contact Robotiq support"),
    0x0D: FaultInfo(0x0D, "activation fault", MA, f"check that nothing blocks the fingers, then {_RESET_ACTIVATE}"),
    0x0E: FaultInfo(0x0E, "overcurrent triggered", MA, f"check for a jam, then {_RESET_ACTIVATE}"),
    0x0F: FaultInfo(0x0F, "automatic release completed", MA, _RESET_ACTIVATE),
})

# 2F controller faults kFLT (high nibble of status byte 2; 2F manual).
CONTROLLER_FAULTS_2F: Mapping[int, tuple[str, FaultSeverity, str]] = MappingProxyType({
    0x04: ("controller: no 24 V supply", MA, "check the power supply"),
    0x05: ("controller: no device detected", MA, "check the gripper's cable to the controller"),
    0x09: ("controller: communication not ready", MI, "wait a few seconds and retry"),
    0x0C: ("controller: emergency stop", MA, "release the emergency stop, then reset and activate"),
    0x0E: ("controller: overcurrent", MA, "check for a jam, then reset and activate"),
})

FAULT_TABLES: Mapping[str, Mapping[int, FaultInfo]] = MappingProxyType({"3f": FAULTS_3F, "2f": FAULTS_2F})

_SEVERITY_ORDER = {FaultSeverity.INFO: 0, FaultSeverity.MINOR: 1, FaultSeverity.PRIORITY: 2, FaultSeverity.MAJOR: 3}


def _unknown(model: str, code: int) -> FaultInfo:
    # A code the manual does not list: treat as major, so nothing is done silently on an unexplained fault.
    return FaultInfo(code, f"unknown {model.upper()} fault code 0x{code:02X} (not in the manual's table)", MA,
                     f"check the gripper's firmware version and manual, then {_RESET_ACTIVATE}")


def fault_info(model: str, code: int) -> FaultInfo:
    """The fault that status byte 2 reports. ``code`` is the whole byte: on the 3F it is gFLT; on the 2F it is
    ``kFLT << 4 | gFLT`` (the returned ``FaultInfo.code`` keeps the whole byte, so it equals gFLT when kFLT is 0)."""
    if model == "3f":
        return FAULTS_3F.get(code) or _unknown(model, code)
    if model != "2f":
        raise ValueError(f"unknown Robotiq model {model!r}")
    g, k = code & 0x0F, code >> 4
    gripper = FAULTS_2F.get(g) or _unknown(model, g)
    if k == 0:
        return gripper
    meaning, severity, action = CONTROLLER_FAULTS_2F.get(
        k, (f"controller: unknown kFLT 0x{k:X}", MA, "check the controller; reset and activate"))
    if g:
        meaning = f"{gripper.meaning}; {meaning}"
        action = f"{gripper.action}; {action}"
        if _SEVERITY_ORDER[gripper.severity] > _SEVERITY_ORDER[severity]:
            severity = gripper.severity
    return FaultInfo(code, meaning, severity, action)
