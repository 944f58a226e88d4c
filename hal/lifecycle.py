"""The connect / close lifecycle every device shares, written once (python-can's ``BusABC`` writes its public calls once
in the same way and leaves drivers the protected hooks).

The rules of :class:`hal.interfaces.Device` that this base enforces, so no driver can forget one:

- ``connect()`` is idempotent: a connected device returns at once.
- A failed ``connect()`` leaves nothing open: whatever ``_open()`` raised, ``_release()`` runs before the error propagates.
- ``close()`` is idempotent and safe after a failed connect: ``_release()`` must tolerate a device opened halfway or not at
  all, and being called twice.
- Every operation on a closed device raises one :class:`~hal.errors.NotConnectedError` that names the device and the fix
  (``_require_connected()``).

A driver implements ``_open()`` (raise :class:`~hal.errors.DeviceInitError` with a hint when the device is absent or does not
answer), ``_release()`` and ``is_connected``, and places this class before the HAL interface in its bases
(``class RobotiqGripper(DeviceLifecycle, Gripper)``).
"""

from __future__ import annotations

from hal.errors import NotConnectedError


class DeviceLifecycle:
    """Mixin: ``connect`` / ``close`` / ``_require_connected`` on top of a driver's ``_open`` / ``_release``."""

    @property
    def is_connected(self) -> bool:
        raise NotImplementedError

    def _open(self) -> None:
        """Open the transport and check that the device answers; set whatever ``is_connected`` reads last."""
        raise NotImplementedError

    def _release(self) -> None:
        """Release everything ``_open`` may have opened (in any state, any number of times)."""
        raise NotImplementedError

    def connect(self) -> None:
        if self.is_connected:
            return
        try:
            self._open()
        except BaseException:
            self._release()
            raise

    def close(self) -> None:
        self._release()

    def _require_connected(self) -> None:
        if not self.is_connected:
            raise NotConnectedError("not connected", device=str(self), hint="call connect() or use `with`")


__all__ = ["DeviceLifecycle"]
