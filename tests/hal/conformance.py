"""Interface conformance checks that every backend's test suite reuses (sim, emulated hardware, real hardware opt-in).

Each ``check_*`` takes a connected device and asserts the contract of :mod:`hal.interfaces` and the typed values of
:mod:`hal.types`: types, dtypes, shapes, units (ranges that only SI values can have), lifecycle and timeouts.
"""

from __future__ import annotations

import math
import time

import numpy as np

from hal import (
    Arm,
    CameraIntrinsics,
    DepthCamera,
    DepthFrame,
    Device,
    Gripper,
    GripperMode,
    GripperStatus,
    TactileArray,
    TactileFrame,
)
from hal.geometry import as_pose
from hal.types import FINGERS_3F


def check_lifecycle(device: Device) -> None:
    """connect/close are idempotent-safe, the device has an identity string, and is a context manager."""
    assert str(device), "a device must have a non-empty identity for logs and errors"
    assert device.is_connected
    device.close()
    assert not device.is_connected
    device.close()  # idempotent
    with device:
        assert device.is_connected
    assert not device.is_connected
    device.connect()
    assert device.is_connected


def check_gripper_status(status: GripperStatus, *, model: str | None = None) -> None:
    assert isinstance(status, GripperStatus)
    if model is not None:
        assert status.model == model
    keys = set(status.fingers)
    assert keys in ({"A"}, {*FINGERS_3F, "S"}), keys
    for f in status.fingers.values():
        assert 0 <= f.position <= 255 and 0 <= f.requested <= 255 and 0 <= f.current_raw <= 255
    assert isinstance(status.mode, GripperMode)
    assert math.isfinite(status.timestamp_s) and status.timestamp_s >= 0
    d = status.to_dict()
    assert set(d["fingers"]) == keys and "fault" in d


def check_gripper(gripper: Gripper, *, timeout_s: float = 10.0) -> None:
    """Activate, change to pinch, close, open: each returns a decoded status and finishes within its timeout."""
    assert isinstance(gripper, Gripper)
    st = gripper.activate(timeout_s=timeout_s)
    check_gripper_status(st)
    assert st.ready
    again = gripper.activate(timeout_s=timeout_s)  # already active: a no-op, still ready
    assert again.ready
    if set(st.fingers) != {"A"}:
        st = gripper.set_mode(GripperMode.PINCH, timeout_s=timeout_s)
        assert st.mode == GripperMode.PINCH and st.ready
    t0 = time.monotonic()
    closed = gripper.grasp(timeout_s=timeout_s)
    check_gripper_status(closed)
    assert not closed.moving
    opened = gripper.open(timeout_s=timeout_s)
    assert opened.fingers["A"].position < closed.fingers["A"].position or closed.fingers["A"].position == 0
    assert time.monotonic() - t0 < 4 * timeout_s


def check_tactile_frame(frame: TactileFrame, n_taxels: int) -> None:
    assert isinstance(frame, TactileFrame)
    assert frame.n_taxels == n_taxels
    assert frame.padc.dtype == np.uint16 and frame.tadc.dtype == np.uint16
    assert int(frame.padc.max(initial=0)) < 1024 and int(frame.tadc.max(initial=0)) < 1024  # 10-bit ADC values
    for name in ("pressure_kpa", "delta_kpa", "temperature_c"):
        assert getattr(frame, name).dtype == np.float32, name
    assert frame.contact.dtype == np.bool_ and frame.valid.dtype == np.bool_
    p = frame.pressure_kpa[frame.valid]
    assert np.all((p > 40.0) & (p < 120.0)), "MPL115A2 measures 50..115 kPa absolute"
    t = frame.temperature_c[frame.valid]
    assert np.all((t > -40.0) & (t < 105.0))
    assert not np.any(frame.contact & ~frame.valid), "an invalid cell never reports contact"
    assert math.isfinite(frame.timestamp_s)


def check_tactile(array: TactileArray, *, timeout_s: float = 1.0) -> None:
    assert isinstance(array, TactileArray)
    layout = array.layout
    a = array.read(timeout_s=timeout_s)
    b = array.read(timeout_s=timeout_s)
    check_tactile_frame(a, layout.n_taxels)
    check_tactile_frame(b, layout.n_taxels)
    assert a.layout_id == layout.layout_id
    assert b.seq > a.seq and b.timestamp_s >= a.timestamp_s, "read() returns a newer frame each call"


def check_depth_frame(frame: DepthFrame) -> None:
    assert isinstance(frame, DepthFrame)
    assert isinstance(frame.intrinsics, CameraIntrinsics)
    h, w = frame.intrinsics.height, frame.intrinsics.width
    assert frame.depth_m.shape == (h, w) and frame.depth_m.dtype == np.float32
    assert frame.valid.shape == (h, w) and frame.valid.dtype == np.bool_
    assert np.all(frame.depth_m[~frame.valid] == 0.0), "invalid pixels are 0 with valid False"
    d = frame.depth_m[frame.valid]
    assert d.size > 0 and np.all(np.isfinite(d)) and np.all((d > 0.05) & (d < 20.0)), "metres, not millimetres"
    as_pose(frame.T_world_camera)


def check_camera(camera: DepthCamera, *, timeout_s: float = 5.0) -> None:
    assert isinstance(camera, DepthCamera)
    K = camera.intrinsics
    assert K.K.shape == (3, 3)
    as_pose(camera.T_world_camera)
    f1 = camera.capture(timeout_s=timeout_s)
    f2 = camera.capture(timeout_s=timeout_s)
    check_depth_frame(f1)
    assert f2.seq > f1.seq and f2.timestamp_s >= f1.timestamp_s


def check_arm(arm: Arm, *, timeout_s: float = 10.0) -> None:
    assert isinstance(arm, Arm)
    T0 = as_pose(arm.wrist_pose())
    goal = T0.copy()
    goal[:3, 3] += [0.02, -0.01, 0.03]
    reached = arm.move_to(goal, speed_m_s=0.2, timeout_s=timeout_s)
    assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) < 0.01
    lifted = arm.lift(0.05, speed_m_s=0.2, timeout_s=timeout_s)
    assert abs(lifted[2, 3] - reached[2, 3] - 0.05) < 0.01
    assert np.allclose(lifted[:3, :3], reached[:3, :3], atol=0.05)
