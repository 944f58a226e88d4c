"""Robotiq 3-Finger encoder counts -> joint angles: the published free-motion mapping (pure, no vendor library).

From the vendor's joint-state publisher, after an Indiana University technical report (see ../shared/reference/hardware-facts.md):
joint_1 = (70/148) deg * p up to p = 140, then 70 deg; joint_2 = 0 up to 140, then 0.9 deg * (p - 140), capped at 90 deg;
joint_3 = -0.5 deg * p up to 140, then -55 deg. Scissor count s: s <= 15 gives +11 deg, linear down to -11 deg at 240, then -11 deg;
finger C's palm joint is the negative of finger B's. The 3F is underactuated: under contact the real phalanges deviate from this
mapping, which is only the model of the *free* finger.

It lives in ``hal`` because both the SAPIEN gripper (which drives its joints toward these angles) and the kinematics in
``perception`` (which turns reported counts into taxel poses) need the one copy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.errors import ConfigError
from hal.types import GripperMode

JOINT_NAMES: tuple[str, ...] = (
    "finger_a_joint_1", "finger_a_joint_2", "finger_a_joint_3",
    "finger_b_joint_scissor", "finger_b_joint_1", "finger_b_joint_2", "finger_b_joint_3",
    "finger_c_joint_scissor", "finger_c_joint_1", "finger_c_joint_2", "finger_c_joint_3",
)  # Pinocchio's depth-first order of the URDF, which is also the order of q everywhere in vtgrasp

# Published free-motion mapping (degrees per count and break points)
_J1_DEG_PER_COUNT = 70.0 / 148.0
_BREAK_COUNT = 140
_J1_AFTER_DEG = 70.0
_J2_DEG_PER_COUNT = 0.9
_J2_MAX_DEG = 90.0
_J3_DEG_PER_COUNT = -0.5
_J3_AFTER_DEG = -55.0
_SCISSOR_LOW_COUNT, _SCISSOR_HIGH_COUNT = 15, 240
_SCISSOR_MAX_DEG = 11.0
PINCH_SCISSOR_RAD = 0.1919  # palm joints in pinch mode: finger B -0.1919, finger C +0.1919
PINCH_MAX_COUNT = 177  # in pinch mode the fingers stop at count 177


def _check_counts(counts: ArrayLike) -> NDArray[np.float64]:
    c = np.asarray(counts, dtype=np.float64)
    if c.ndim == 1:
        c = c[None, :]
    if c.ndim != 2 or c.shape[1] != 4:
        raise ConfigError("counts", f"expected [A, B, C, S] counts of shape (4,) or (B, 4), got {np.shape(counts)}")
    if not np.all(np.isfinite(c)) or np.any(c < 0) or np.any(c > 255):
        bad = c[~(np.isfinite(c) & (c >= 0) & (c <= 255))]
        raise ConfigError("counts", f"gripper counts must be in 0..255, got {bad[:4].tolist()}")
    return c


def finger_angles_deg(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Published free-motion mapping of one finger count (array) to (joint_1, joint_2, joint_3) in degrees."""
    low = p <= _BREAK_COUNT
    j1 = np.where(low, _J1_DEG_PER_COUNT * p, _J1_AFTER_DEG)
    j2 = np.where(low, 0.0, np.minimum(_J2_DEG_PER_COUNT * (p - _BREAK_COUNT), _J2_MAX_DEG))
    j3 = np.where(low, _J3_DEG_PER_COUNT * p, _J3_AFTER_DEG)
    return j1, j2, j3


def scissor_angle_deg(s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Published mapping of the scissor count to finger B's palm joint in degrees (finger C's is its negative)."""
    span = _SCISSOR_HIGH_COUNT - _SCISSOR_LOW_COUNT
    lin = _SCISSOR_MAX_DEG - 2 * _SCISSOR_MAX_DEG * (s - _SCISSOR_LOW_COUNT) / span
    return np.where(s <= _SCISSOR_LOW_COUNT, _SCISSOR_MAX_DEG, np.where(s > _SCISSOR_HIGH_COUNT, -_SCISSOR_MAX_DEG, lin))


def counts_to_joint_angles(counts: ArrayLike, mode: GripperMode | str = GripperMode.PINCH) -> NDArray[np.float64]:
    """Gripper counts [A, B, C, S] (shape (4,) or (B, 4)) in ``mode`` -> (B, 11) joint angles in ``JOINT_NAMES`` order.

    The palm (scissor) joints follow the mode, as on the real gripper: pinch -0.1919 / +0.1919 rad (B / C), wide +0.1919 / -0.1919
    (fingers spread), basic 0 (fingers parallel), scissor mode from the S count with the published mapping. In pinch mode the
    finger counts are capped at 177, where the real fingers stop.
    """
    if isinstance(mode, str):
        try:
            mode = GripperMode[mode.upper()]
        except KeyError:
            raise ConfigError("mode", f"must be one of {[m.name.lower() for m in GripperMode]}, got {mode!r}") from None
    c = _check_counts(counts)
    fingers = c[:, :3]
    if mode == GripperMode.PINCH:
        fingers = np.minimum(fingers, PINCH_MAX_COUNT)
    j1, j2, j3 = (np.deg2rad(a) for a in finger_angles_deg(fingers))
    n = c.shape[0]
    if mode == GripperMode.PINCH:
        sb = np.full(n, -PINCH_SCISSOR_RAD)
    elif mode == GripperMode.WIDE:
        sb = np.full(n, PINCH_SCISSOR_RAD)
    elif mode == GripperMode.BASIC:
        sb = np.zeros(n)
    else:
        sb = np.deg2rad(scissor_angle_deg(c[:, 3]))
    q = np.empty((n, len(JOINT_NAMES)))
    q[:, 0:3] = np.stack([j1[:, 0], j2[:, 0], j3[:, 0]], axis=1)
    q[:, 3] = sb
    q[:, 4:7] = np.stack([j1[:, 1], j2[:, 1], j3[:, 1]], axis=1)
    q[:, 7] = -sb
    q[:, 8:11] = np.stack([j1[:, 2], j2[:, 2], j3[:, 2]], axis=1)
    return q
