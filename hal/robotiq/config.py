"""Configuration of the Robotiq Modbus RTU driver (``gripper.type: robotiq``)."""

from __future__ import annotations

from dataclasses import dataclass

from hal.config import check_choice, check_int, check_positive, check_range
from hal.errors import ConfigError
from hal.robotiq.registers import DEFAULT_BAUDRATE, DEFAULT_SLAVE_ID, MODELS
from hal.types import GripperMode

RECEIVE_MODES = ("select", "pymodbus")
STATUS_READS = ("holding", "input")


def _check_count(name: str, value: int) -> None:
    check_int(name, value, low=0, high=255)


@dataclass(frozen=True, kw_only=True)
class RobotiqConfig:
    """One Robotiq gripper on one serial port. Several grippers: one config each (own port, or one RS-485 bus with
    distinct ``slave_id`` values; see docs/robotiq.md)."""

    # Serial device, e.g. /dev/serial/by-id/usb-FTDI_...-if00-port0 (stable across reboots) or /dev/ttyUSB0.
    port: str
    # "3f" (3-Finger Adaptive Gripper) or "2f" (2F-85 / 2F-140 / Hand-E): the register map and fault table differ.
    model: str = "3f"
    # Modbus unit id; 9 is the factory default of both models.
    slave_id: int = DEFAULT_SLAVE_ID
    # Robotiq grippers ship at 115200 8N1.
    baudrate: int = DEFAULT_BAUDRATE
    # Longest wait for one reply, per attempt. A status reply takes ~2.5 ms at 115200 baud; pymodbus's default (3 s)
    # would stall a control loop, so this is explicit and small.
    timeout_s: float = 0.1
    # Extra attempts after a failed one (no reply, bad CRC, short frame, busy exception). A transaction therefore
    # never takes longer than about (retries + 1) * timeout_s before it raises.
    retries: int = 2
    # Background status polling rate; 0 = no thread (status() then reads the bus). The gripper updates at 200 Hz.
    poll_hz: float = 0.0
    # Limits the driver clips every command to (0..255 gripper counts); each clip is logged and returned by command().
    position_min: int = 0
    position_max: int = 255
    speed_min: int = 0
    speed_max: int = 255
    force_min: int = 0
    force_max: int = 255
    # Mode the gripper is activated in (3F). A later set_mode() changes it.
    activation_mode: GripperMode = GripperMode.BASIC
    # Speed and force used by set_mode(), stop() and auto-release, which move fingers without a caller's values.
    default_speed: int = 255
    default_force: int = 150
    # 2F only: direction of the automatic release (True = open).
    auto_release_open: bool = True
    # How status is read: FC03 "holding" (documented for both models) or FC04 "input" (2F manual's example; 2F only).
    status_read: str = "holding"
    # Interval between status reads while waiting for activation or motion without a polling thread.
    wait_poll_s: float = 0.005
    # After a command, statuses are only trusted once the gripper echoes it (or this long has passed): the gripper
    # picks up a command at its next 200 Hz cycle, so the first status after a write can still show the previous goal.
    command_settle_s: float = 0.02
    # Ask the kernel for low latency on USB serial adapters (FTDI latency timer 16 ms -> 1 ms), as the vendor SDK does.
    low_latency: bool = True
    # "select" waits for reply bytes with select() (woken by the first byte); "pymodbus" keeps pymodbus's own receive
    # loop, which polls every 1 ms and waits one extra poll for the frame to settle (kept for comparison and fallback).
    receive_mode: str = "select"
    # Optional label for logs and errors when several grippers run in one process (e.g. "left").
    name: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port:
            raise ConfigError("port", "must name a serial device, e.g. /dev/ttyUSB0", hint="ls /dev/serial/by-id/")
        check_choice("model", self.model, MODELS)
        check_int("slave_id", self.slave_id, low=1, high=247)
        check_int("baudrate", self.baudrate, low=1)
        check_range("timeout_s", self.timeout_s, 0.001, 10.0)
        check_int("retries", self.retries, low=0, high=10)
        check_range("poll_hz", self.poll_hz, 0.0, 500.0)
        for lo, hi in (("position_min", "position_max"), ("speed_min", "speed_max"), ("force_min", "force_max")):
            _check_count(lo, getattr(self, lo))
            _check_count(hi, getattr(self, hi))
            if getattr(self, lo) > getattr(self, hi):
                raise ConfigError(lo, f"must be <= {hi} ({getattr(self, lo)} > {getattr(self, hi)})")
        _check_count("default_speed", self.default_speed)
        _check_count("default_force", self.default_force)
        if not isinstance(self.activation_mode, GripperMode):
            raise ConfigError("activation_mode", f"must be a GripperMode, got {self.activation_mode!r}")
        if self.model == "2f" and self.activation_mode != GripperMode.BASIC:
            raise ConfigError("activation_mode", "the 2F has only the basic mode")
        check_choice("status_read", self.status_read, STATUS_READS)
        if self.model == "3f" and self.status_read == "input":
            raise ConfigError("status_read", "FC04 (input registers) is not documented for the 3F over RTU; use 'holding'")
        check_positive("wait_poll_s", self.wait_poll_s)
        check_positive("command_settle_s", self.command_settle_s, allow_zero=True)
        check_choice("receive_mode", self.receive_mode, RECEIVE_MODES)
        if not isinstance(self.name, str):
            raise ConfigError("name", f"must be a string, got {self.name!r}")

    @property
    def transaction_limit_s(self) -> float:
        """Upper bound of one bus transaction before it raises: every attempt waits at most ``timeout_s``."""
        return (self.retries + 1) * self.timeout_s
