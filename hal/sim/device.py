"""The connect / close lifecycle every simulated device shares: attach to the world's step and reset hooks, detach on close.

A sim device is a view on a shared :class:`~hal.sim.world.SimWorld`; "connecting" means registering its reset hook (and, for devices
with a controller, its per-step control hook) so it follows the world from scene to scene. Written once here; each device says only
what differs (its control period, what to do right after connecting, what to drop on close).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hal.lifecycle import DeviceLifecycle

if TYPE_CHECKING:
    from hal.sim.world import SimWorld


class SimDeviceLifecycle(DeviceLifecycle):
    """Mixin placed before the HAL interface in the bases (``class SimArm(SimDeviceLifecycle, Arm)``); the rules of
    :class:`hal.lifecycle.DeviceLifecycle` (idempotent, nothing left open on failure) hold as for the real drivers."""

    world: SimWorld
    _connected: bool = False

    def _control_period_steps(self) -> int | None:
        """Physics steps between calls of ``_control``; None for devices without a controller."""
        return None

    def _control(self) -> None:
        raise NotImplementedError

    def _on_reset(self) -> None:
        raise NotImplementedError

    def _check_can_connect(self) -> None:
        """Raise DeviceInitError when this world cannot host the device."""

    def _on_connect(self) -> None:
        """Runs after the hooks are attached; a failure here closes the device again."""

    def _on_disconnect(self) -> None:
        """Runs after the hooks are detached."""

    def _open(self) -> None:
        self._check_can_connect()
        self.world.require_scene()
        period = self._control_period_steps()
        if period is not None:
            self.world.add_hook(self._control, every_steps=period)
        self.world.add_reset_hook(self._on_reset)
        self._connected = True
        self._on_connect()

    def _release(self) -> None:
        if not self._connected:
            return
        if self._control_period_steps() is not None:
            self.world.remove_hook(self._control)
        self.world.remove_reset_hook(self._on_reset)
        self._connected = False
        self._on_disconnect()

    @property
    def is_connected(self) -> bool:
        return self._connected
