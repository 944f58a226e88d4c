"""A minimal URScript motion client: ``movel`` and ``stopl`` as text lines to the controller's script port.

It offers the subset of ur_rtde's ``RTDEControlInterface`` methods that :class:`hal.ur.arm.URArm` calls (``moveL``,
``stopL``, ``isConnected``, ``reconnect``, ``disconnect``), with the same names and arguments, so the arm drives either.
Motion is asynchronous by nature here: the controller starts the line as a new program and this client returns; the arm
watches the pose over RTDE. Works with a real controller (e-Series: in remote control) and with :mod:`hal.ur.emulator`.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Sequence

from hal.errors import DeviceInitError, DeviceOperationError
from hal.ur.rtde import PORT_REALTIME

log = logging.getLogger(__name__)


def movel_line(pose: Sequence[float], speed_m_s: float, acceleration_m_s2: float) -> str:
    """The URScript line of a linear tool move to ``pose`` ([x, y, z, rx, ry, rz], metres and rotation vector)."""
    if len(pose) != 6:
        raise ValueError(f"a UR pose has 6 values, got {len(pose)}")
    p = ", ".join(f"{float(v):.6f}" for v in pose)
    return f"movel(p[{p}], a={acceleration_m_s2:.4f}, v={speed_m_s:.4f})\n"


def stopl_line(deceleration_m_s2: float) -> str:
    return f"stopl({deceleration_m_s2:.4f})\n"


class URScriptControl:
    """Sends URScript lines over TCP; every socket operation has an explicit timeout."""

    def __init__(self, host: str, *, port: int = PORT_REALTIME, timeout_s: float = 2.0) -> None:
        self.host = host
        self.port = port
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self.reconnect()

    def __str__(self) -> str:
        return f"urscript({self.host}:{self.port})"

    def reconnect(self) -> bool:
        self.disconnect()
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as exc:
            raise DeviceInitError(f"cannot reach the script port: {exc}", device=str(self),
                                  hint="check the controller's address and that it is powered on") from exc
        self._sock.settimeout(self.timeout_s)
        return True

    def isConnected(self) -> bool:  # noqa: N802 - ur_rtde's method names
        return self._sock is not None

    def disconnect(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.close()
            except OSError as exc:
                log.debug("%s: close: %s", self, exc)

    def _send(self, line: str) -> None:
        if self._sock is None:
            raise DeviceOperationError("script connection is closed", device=str(self))
        try:
            self._sock.sendall(line.encode("ascii"))
        except OSError as exc:
            self.disconnect()
            raise DeviceOperationError(f"sending URScript failed: {exc}", device=str(self)) from exc

    def moveL(self, pose: Sequence[float], speed: float = 0.25, acceleration: float = 1.2,  # noqa: N802
              asynchronous: bool = True) -> bool:
        if not asynchronous:
            raise ValueError("URScriptControl only starts moves; wait on the RTDE pose (URArm does)")
        self._send(movel_line(pose, speed, acceleration))
        return True

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:  # noqa: N802
        self._send(stopl_line(a))
