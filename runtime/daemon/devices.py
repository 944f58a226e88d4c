"""The daemon's devices: built from the config through the backend registry, one shared simulated world when any is sim.

:class:`DaemonHal` creates the four devices (opening nothing), connects and reconnects them one by one, and in sim gives the
ground truth (task heat maps, the oracle) and new scenes. :class:`CalibratedCamera` applies the config's camera
intrinsics / extrinsics to every frame of a camera whose own calibration is not the one to use.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from hal.errors import ConfigError, DeviceInitError
from hal.geometry import Pose
from hal.interfaces import Arm, DepthCamera, Device, Gripper, TactileArray
from hal.registry import create
from hal.types import CameraIntrinsics, DepthFrame
from policy.executor import HalBundle
from policy.selection import SimGroundTruth
from runtime.daemon.config import CATEGORIES, DaemonConfig

log = logging.getLogger(__name__)


class CalibratedCamera(DepthCamera):
    """Frames of ``inner`` with the configured intrinsics and/or extrinsics in place of the device's own.

    Extrinsics: a fixed ``T_world_camera`` (eye-to-hand), or for a camera on the wrist (eye-in-hand) ``T_wrist_camera`` with
    ``wrist_pose`` (the arm's measured wrist pose, read when the frame is taken): T_world_camera = T_world_wrist @ T_wrist_camera.
    """

    def __init__(self, inner: DepthCamera, *, T_world_camera: Pose | None = None, intrinsics: CameraIntrinsics | None = None,
                 T_wrist_camera: Pose | None = None, wrist_pose: Callable[[], Pose] | None = None) -> None:
        if (T_wrist_camera is None) != (wrist_pose is None):
            raise ConfigError("hand_eye.T_wrist_camera", "an eye-in-hand camera needs both its wrist pose and the arm")
        if T_wrist_camera is not None and T_world_camera is not None:
            raise ConfigError("camera_override.T_world_camera", "give a fixed camera pose or an eye-in-hand one, not both")
        self.inner = inner
        self._T = None if T_world_camera is None else np.asarray(T_world_camera, dtype=np.float64)
        self._K = intrinsics
        self._T_wc = None if T_wrist_camera is None else np.asarray(T_wrist_camera, dtype=np.float64)
        self._wrist_pose = wrist_pose

    def __str__(self) -> str:
        return str(self.inner)

    def connect(self) -> None:
        self.inner.connect()
        if self._K is not None:
            own = self.inner.intrinsics
            if (own.width, own.height) != (self._K.width, self._K.height):
                self.inner.close()
                raise ConfigError("camera.intrinsics", f"size {self._K.width}x{self._K.height} differs from the camera's "
                                  f"{own.width}x{own.height}")

    def close(self) -> None:
        self.inner.close()

    @property
    def is_connected(self) -> bool:
        return self.inner.is_connected

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._K if self._K is not None else self.inner.intrinsics

    @property
    def T_world_camera(self) -> Pose:
        if self._T_wc is not None:
            assert self._wrist_pose is not None
            return np.asarray(self._wrist_pose(), dtype=np.float64) @ self._T_wc
        return self._T if self._T is not None else self.inner.T_world_camera

    def capture(self, *, timeout_s: float = 1.0) -> DepthFrame:
        T = self.T_world_camera if self._T_wc is not None else self._T  # eye-in-hand: the wrist when the frame is taken
        frame = self.inner.capture(timeout_s=timeout_s)
        changes: dict[str, Any] = {}
        if self._K is not None:
            changes["intrinsics"] = self._K
        if T is not None:
            changes["T_world_camera"] = T
        return dataclasses.replace(frame, **changes) if changes else frame


class DaemonHal:
    """The four devices of the config (plus the simulated world and oracle when used). Not thread-safe: the daemon's worker
    thread is its only user."""

    def __init__(self, config: DaemonConfig) -> None:
        self.config = config
        self.world: Any = None
        self.oracle: Any = None
        self.devices: dict[str, Device] = {}
        self._raw_camera: Device | None = None
        self.sim_seed = config.sim.seed

    def build(self) -> None:
        """Create the device objects (and the sim world with its first scene). Opens nothing on real hardware."""
        cfg = self.config
        deps: dict[str, Any] = {}
        if cfg.uses_sim:
            from hal.sim.oracle import Oracle
            from hal.sim.world import SimWorld

            self.world = SimWorld(cfg.sim.world_config())
            self.world.reset(self.sim_seed)
            self.oracle = Oracle(self.world)
            deps["world"] = self.world
        for cat in CATEGORIES:
            section = dict(cfg.devices[cat])
            kw = deps if section["type"] == "sim" else {}
            dev = create(cat, section, **kw)
            if cat == "camera":
                self._raw_camera = dev
                cal = cfg.camera_override
                T_wc = cfg.T_wrist_camera
                if cal.T_world_camera is not None or cal.intrinsics is not None or T_wc is not None:
                    K = None if cal.intrinsics is None else CameraIntrinsics.from_dict(dict(cal.intrinsics))
                    dev = CalibratedCamera(dev, T_world_camera=cal.pose(), intrinsics=K, T_wrist_camera=T_wc,
                                           wrist_pose=None if T_wc is None else self._wrist_pose)
            self.devices[cat] = dev

    def _wrist_pose(self) -> Pose:
        arm = self.devices["arm"]
        assert isinstance(arm, Arm)
        return arm.wrist_pose()

    def identity(self, name: str) -> str:
        return str(self.devices[name])

    def device_name_of(self, device_identity: str | None) -> str | None:
        """Which device an error's ``device`` string names (None: not one of ours, e.g. the sim world)."""
        if device_identity is None:
            return None
        for name, dev in self.devices.items():
            if str(dev) == device_identity:
                return name
        return None

    def connect(self, name: str) -> None:
        dev = self.devices[name]
        if dev.is_connected:
            return
        dev.connect()

    def reconnect(self, name: str) -> None:
        dev = self.devices[name]
        try:
            dev.close()
        finally:
            dev.connect()

    def is_connected(self, name: str) -> bool:
        return name in self.devices and self.devices[name].is_connected

    @property
    def all_connected(self) -> bool:
        return all(self.is_connected(c) for c in CATEGORIES)

    def bundle(self) -> HalBundle:
        d = self.devices
        g, t, c, a = d["gripper"], d["tactile"], d["camera"], d["arm"]
        assert isinstance(g, Gripper) and isinstance(t, TactileArray) and isinstance(c, DepthCamera) and isinstance(a, Arm)
        return HalBundle(gripper=g, tactile=t, camera=c, arm=a)

    def ground_truth(self) -> SimGroundTruth | None:
        """Task maps (sim camera) and the lift oracle (every device simulated), or None on the robot."""
        if self.world is None or self.config.device_type("camera") != "sim":
            return None
        oracle = self.oracle if self.config.all_sim else None
        return SimGroundTruth(self.world, self._raw_camera, oracle, hold_s=self.config.sim.hold_s)

    def new_scene(self, seed: int) -> dict[str, Any]:
        """Sim: a fresh seeded scene (the devices re-bind through the world's reset hooks)."""
        if self.world is None:
            raise DeviceInitError("new scenes exist only in simulation")
        info = self.world.reset(int(seed))
        return dict(info.to_dict())

    def scene_objects(self) -> list[dict[str, Any]]:
        """Sim: the objects of the scene now, as ObjectInfo fields (object id, family, pose, mass)."""
        if self.world is None:
            return []
        return [{"object_id": o.spec.name, "family": o.spec.family, "T_world_object": o.pose(), "index": o.index,
                 "mass_kg": float(o.spec.mass_kg)} for o in self.world.objects]

    def close_all(self) -> None:
        for name in reversed(CATEGORIES):
            dev = self.devices.get(name)
            if dev is None:
                continue
            try:
                dev.close()
            except Exception:  # closing one device must not keep the others open; logged with its traceback
                log.exception("closing %s failed", name)
        if self.world is not None:
            self.world.close()


__all__ = ["CalibratedCamera", "DaemonHal"]
