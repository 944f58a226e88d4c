"""The RTDE wire format of Universal Robots controllers and the state codes it carries: pure, no I/O.

Source: Universal Robots, "Real-Time Data Exchange (RTDE) Guide" (protocol version 2), as implemented by ur_rtde 1.6.
Every package is ``uint16 size`` (header included) + ``uint8 type`` + payload, big-endian. A client requests protocol version
2, asks for the controller version, sets up an output recipe (frequency + comma-separated variable names; the reply names
each variable's type, or ``NOT_FOUND``) and input recipes, sends START, and then receives DATA packages at that frequency.

Poses on the wire are ``[x, y, z, rx, ry, rz]``: metres and a rotation vector (axis * angle, radians) of the TCP in the base
frame. :func:`pose_to_matrix` and :func:`matrix_to_pose` convert them to and from the 4x4 ``T_base_tcp`` used above the codec.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.errors import FaultInfo, FaultSeverity
from hal.geometry import matrix_to_rotvec, rotvec_to_matrix

PORT_RTDE = 30004
PORT_DASHBOARD = 29999
PORT_SECONDARY = 30002  # URScript accepted, 10 Hz state out
PORT_REALTIME = 30003  # URScript accepted, 125/500 Hz state out
PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")


class PackageType(IntEnum):
    REQUEST_PROTOCOL_VERSION = 86  # 'V'
    GET_URCONTROL_VERSION = 118  # 'v'
    TEXT_MESSAGE = 77  # 'M'
    DATA_PACKAGE = 85  # 'U'
    CONTROL_PACKAGE_SETUP_OUTPUTS = 79  # 'O'
    CONTROL_PACKAGE_SETUP_INPUTS = 73  # 'I'
    CONTROL_PACKAGE_START = 83  # 'S'
    CONTROL_PACKAGE_PAUSE = 80  # 'P'


# RTDE type name -> struct format (big-endian)
TYPE_FORMATS: dict[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

# The controller's variables that this project's arm backend and emulator use, with their RTDE types (RTDE guide table).
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "actual_TCP_pose": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "safety_status_bits": "UINT32",
    "robot_status_bits": "UINT32",
    "runtime_state": "UINT32",
    "speed_scaling": "DOUBLE",
}


class RobotMode(IntEnum):
    """``robot_mode`` (RTDE guide)."""

    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7
    UPDATING_FIRMWARE = 8


class SafetyMode(IntEnum):
    """``safety_mode`` (RTDE guide)."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11
    AUTOMATIC_MODE_SAFEGUARD_STOP = 12
    SYSTEM_THREE_POSITION_ENABLING_STOP = 13


class RuntimeState(IntEnum):
    """``runtime_state``: the state of the program running on the controller."""

    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


# safety_status_bits (RTDE guide): bit index -> meaning
SAFETY_BIT_PROTECTIVE_STOPPED = 2
SAFETY_BIT_EMERGENCY_STOPPED = 7

MOVING_SAFETY_MODES = frozenset({SafetyMode.NORMAL, SafetyMode.REDUCED})

_SAFETY_FAULTS: dict[SafetyMode, tuple[str, FaultSeverity, str]] = {
    SafetyMode.PROTECTIVE_STOP: (
        "protective stop (collision, joint limit or force limit)", FaultSeverity.MAJOR,
        "remove the cause, then unlock the protective stop on the pendant or with URArm.unlock_protective_stop()"),
    SafetyMode.RECOVERY: ("recovery mode: a joint is outside its safety limits", FaultSeverity.MAJOR,
                          "jog the arm back inside its limits from the pendant"),
    SafetyMode.SAFEGUARD_STOP: ("safeguard stop: a safety input (door, light curtain) is open", FaultSeverity.PRIORITY,
                                "close the safeguard; the program resumes when it is reset"),
    SafetyMode.SYSTEM_EMERGENCY_STOP: ("system emergency stop", FaultSeverity.MAJOR,
                                       "release the external e-stop, then power on and release the brakes"),
    SafetyMode.ROBOT_EMERGENCY_STOP: ("robot emergency stop (pendant button)", FaultSeverity.MAJOR,
                                      "release the pendant e-stop, then power on and release the brakes"),
    SafetyMode.VIOLATION: ("safety violation", FaultSeverity.MAJOR, "read the pendant log; restart the safety system"),
    SafetyMode.FAULT: ("safety fault", FaultSeverity.MAJOR, "read the pendant log; restart the safety system"),
    SafetyMode.VALIDATE_JOINT_ID: ("validating joint ids", FaultSeverity.PRIORITY, "wait for the controller"),
    SafetyMode.UNDEFINED_SAFETY_MODE: ("undefined safety mode", FaultSeverity.MAJOR, "restart the controller"),
    SafetyMode.AUTOMATIC_MODE_SAFEGUARD_STOP: ("automatic-mode safeguard stop", FaultSeverity.PRIORITY,
                                               "close the automatic-mode safeguard"),
    SafetyMode.SYSTEM_THREE_POSITION_ENABLING_STOP: ("three-position enabling device released", FaultSeverity.PRIORITY,
                                                     "hold the enabling device in its middle position"),
}


def safety_fault(mode: int) -> FaultInfo | None:
    """The fault a safety mode means, or None when the arm may move (normal, reduced)."""
    try:
        m = SafetyMode(mode)
    except ValueError:
        return FaultInfo(int(mode), f"unknown safety mode {mode}", FaultSeverity.MAJOR, "check the controller")
    if m in MOVING_SAFETY_MODES:
        return None
    meaning, severity, action = _SAFETY_FAULTS[m]
    return FaultInfo(int(m), meaning, severity, action)


# ---------------------------------------------------------------------------------------------------------- packages


def encode(ptype: int, payload: bytes = b"") -> bytes:
    """One package: header + payload."""
    return HEADER.pack(HEADER.size + len(payload), int(ptype)) + payload


def split_packages(buffer: bytes) -> tuple[list[tuple[int, bytes]], bytes]:
    """Cut complete packages off the front of ``buffer``: ([(type, payload)], rest)."""
    out: list[tuple[int, bytes]] = []
    while len(buffer) >= HEADER.size:
        size, ptype = HEADER.unpack_from(buffer)
        if size < HEADER.size:
            raise ValueError(f"RTDE package size {size} is smaller than its header")
        if len(buffer) < size:
            break
        out.append((ptype, bytes(buffer[HEADER.size:size])))
        buffer = buffer[size:]
    return out, buffer


def encode_setup_outputs(frequency_hz: float, names: Sequence[str]) -> bytes:
    return encode(PackageType.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", frequency_hz) + ",".join(names).encode())


def decode_setup_outputs(payload: bytes) -> tuple[float, list[str]]:
    """(frequency, names). ur_rtde ends the list with a comma: empty names are dropped."""
    (freq,) = struct.unpack_from(">d", payload)
    names = [n for n in payload[8:].decode("ascii").split(",") if n]
    return freq, names


def decode_setup_inputs(payload: bytes) -> list[str]:
    return [n for n in payload.decode("ascii").split(",") if n]


def encode_setup_reply(ptype: int, recipe_id: int, types: Sequence[str]) -> bytes:
    return encode(ptype, struct.pack(">B", recipe_id) + ",".join(types).encode())


def data_format(types: Sequence[str]) -> struct.Struct:
    """The struct of one DATA package body (after the recipe id) for these variable types."""
    try:
        return struct.Struct(">" + "".join(TYPE_FORMATS[t] for t in types))
    except KeyError as exc:
        raise ValueError(f"unknown RTDE type {exc.args[0]!r}") from exc


def encode_data(recipe_id: int, types: Sequence[str], values: Sequence[Any]) -> bytes:
    """A DATA package; vector values are given as sequences."""
    flat: list[Any] = []
    for t, v in zip(types, values, strict=True):
        if t.startswith("VECTOR"):
            flat.extend(v)
        else:
            flat.append(v)
    return encode(PackageType.DATA_PACKAGE, struct.pack(">B", recipe_id) + data_format(types).pack(*flat))


def decode_data(payload: bytes, types: Sequence[str]) -> tuple[int, list[Any]]:
    """(recipe_id, values) of a DATA package; vectors come back as lists."""
    recipe_id = payload[0]
    flat = list(data_format(types).unpack(payload[1:]))
    values: list[Any] = []
    for t in types:
        n = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}.get(t, 1)
        values.append(flat[:n] if n > 1 else flat[0])
        flat = flat[n:]
    return recipe_id, values


# ---------------------------------------------------------------------------------------------------------- poses


def pose_to_matrix(pose: Sequence[float]) -> NDArray[np.float64]:
    """UR pose ``[x, y, z, rx, ry, rz]`` to a 4x4 transform."""
    p = np.asarray(pose, dtype=np.float64).reshape(6)
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(p[3:])
    T[:3, 3] = p[:3]
    return T


def matrix_to_pose(T: ArrayLike) -> list[float]:
    """4x4 transform to a UR pose ``[x, y, z, rx, ry, rz]``."""
    m = np.asarray(T, dtype=np.float64)
    return [float(v) for v in (*m[:3, 3], *matrix_to_rotvec(m[:3, :3]))]
