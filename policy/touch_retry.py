"""Touch-guided retry: after the model rejects a closed grasp, the next grasp is corrected by what the taxels felt.

A rejected pinch has touched the object, and the taxels say where, in the wrist frame, better than the depth camera did
(they see past depth noise, a hand-eye error, the object's far side). Three things are read from the contacts, each a
known reason a pinch fails after it closes (Murali et al. 2018 re-grasp on the same signals):

- **Off-centre along the closing axis** (wrist x): the pinch centre should sit midway between the two sides' contacts.
  When the contacts of finger A (+x) and of fingers B/C (-x) are not symmetric about the planned centre, the object is
  not where the camera put it; the correction moves the wrist by the offset of their midpoint.
- **Off-centre across the pads** (wrist z): contacts on one edge of the pads (a thin handle or rim touched by the pad's
  side) move the wrist across, so the next pinch lands on the pads' middle.
- **Too shallow** (wrist y, the approach): contacts only at the fingertips, beyond the planned contact depth, mean the
  pinch held the object by its edge; the correction goes deeper by the overshoot (a few millimetres).

With no contact at all the taxels say nothing useful (a miss, or the object touched outside the cells): the loop falls
back to the next candidate of the ranking, as without touch. The correction is clipped to ``max_shift_m`` so a noisy
reading cannot send the hand far from where the planner validated the approach; the corrected grasp keeps the rejected
one's orientation, and a correction shorter than ``min_shift_m`` is not worth a new grasp (the next candidate is tried).

Pure numpy on the executor's observation; the same for sim and robot.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from hal.config import check_int, check_positive
from hal.errors import ConfigError
from hal.geometry import invert
from perception.planner import GraspCandidate
from policy.executor import GraspObservation

RETRY_MODES = ("next", "touch")


@dataclass(frozen=True, kw_only=True)
class TouchRetryConfig:
    """How a rejected grasp's contacts correct the next one (selection config section ``touch_retry``)."""

    max_shift_m: float = 0.02  # never move the wrist further than this from the rejected grasp (the planner's checks)
    min_shift_m: float = 0.003  # a smaller correction is within the pinch's own tolerance: try the next candidate instead
    depth_gain: float = 1.0  # share of the fingertip overshoot (wrist y) corrected; 0 = never go deeper
    lateral_gain: float = 1.0  # share of the across-pad offset (wrist z) corrected
    closing_gain: float = 1.0  # share of the closing-axis offset (wrist x) corrected
    max_retries: int = 1  # touch-corrected grasps per rejected candidate (a corrected grasp is not corrected again)

    def __post_init__(self) -> None:
        for name in ("max_shift_m", "min_shift_m"):
            check_positive(name, getattr(self, name), allow_zero=True)
        for name in ("depth_gain", "lateral_gain", "closing_gain"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 2.0:
                raise ConfigError(name, f"must be a number in [0, 2], got {v!r}")
        check_int("max_retries", self.max_retries, low=0)
        if self.min_shift_m > self.max_shift_m:
            raise ConfigError("min_shift_m", f"must not exceed max_shift_m ({self.max_shift_m}), got {self.min_shift_m}")


@dataclass(frozen=True)
class TouchCorrection:
    """What the contacts said: the wrist shift (world frame, metres) and its parts in the wrist frame."""

    shift_world_m: NDArray[np.float64]
    shift_wrist_m: NDArray[np.float64]  # (x closing, y approach, z across the pads) before clipping
    n_contacts: int
    sides: tuple[int, int]  # contacts on finger A's side, on fingers B/C's side

    @property
    def norm_m(self) -> float:
        return float(np.linalg.norm(self.shift_world_m))

    def to_dict(self) -> dict[str, object]:
        return {"shift_world_m": np.round(self.shift_world_m, 5).tolist(), "shift_wrist_m": np.round(self.shift_wrist_m, 5).tolist(),
                "n_contacts": self.n_contacts, "sides": list(self.sides)}


def touch_correction(obs: GraspObservation, candidate: GraspCandidate, taxel_fingers: tuple[str, ...],
                     config: TouchRetryConfig) -> TouchCorrection | None:
    """The correction the contacts of ``obs`` ask for, or None when no taxel touched.

    ``taxel_fingers``: the finger ("A", "B", "C") of each taxel, in the layout's order."""
    contact = np.asarray(obs.contact, dtype=bool)
    if contact.shape != (len(taxel_fingers),):
        raise ConfigError("taxel_fingers", f"one finger per taxel: {len(taxel_fingers)} names for {contact.shape[0]} taxels")
    n = int(contact.sum())
    if n == 0:
        return None
    # taxel positions in the wrist frame the grasp was made in (the measured wrist pose)
    T_wrist_camera = invert(obs.T_camera_wrist)
    p_cam = np.asarray(obs.taxel_positions_cam, dtype=np.float64)
    p_wrist = p_cam @ T_wrist_camera[:3, :3].T + T_wrist_camera[:3, 3]
    T_wrist_world = invert(obs.T_world_wrist)
    centre = candidate.grasp_center_world
    assert centre is not None
    c_wrist = T_wrist_world[:3, :3] @ centre + T_wrist_world[:3, 3]  # the planned pinch centre, in the same frame
    fingers = np.asarray(taxel_fingers)
    on_a = contact & (fingers == "A")
    on_bc = contact & (fingers != "A")
    shift = np.zeros(3)
    if on_a.any() and on_bc.any():
        mid_x = 0.5 * (p_wrist[on_a, 0].mean() + p_wrist[on_bc, 0].mean())
        shift[0] = config.closing_gain * (mid_x - c_wrist[0])
    touched = p_wrist[contact]
    shift[2] = config.lateral_gain * (touched[:, 2].mean() - c_wrist[2])
    # wrist +y is the approach: a contact further out than the planned centre (larger y) means the pinch is too shallow
    overshoot = touched[:, 1].max() - c_wrist[1]
    if overshoot > 0:
        shift[1] = config.depth_gain * overshoot
    norm = float(np.linalg.norm(shift))
    clipped = shift if norm <= config.max_shift_m else shift * (config.max_shift_m / norm)
    R = np.asarray(obs.T_world_wrist, dtype=np.float64)[:3, :3]
    return TouchCorrection(shift_world_m=R @ clipped, shift_wrist_m=shift, n_contacts=n,
                           sides=(int(on_a.sum()), int(on_bc.sum())))


def corrected_candidate(candidate: GraspCandidate, correction: TouchCorrection) -> GraspCandidate:
    """``candidate`` moved by the correction (orientation kept), marked as touch-corrected in its planner name."""
    d = correction.shift_world_m
    T = candidate.T_world_wrist.copy()
    T[:3, 3] += d
    centre = candidate.grasp_center_world
    assert centre is not None
    return replace(candidate, T_world_wrist=T, contact_a_world=candidate.contact_a_world + d,
                   contact_bc_world=candidate.contact_bc_world + d, grasp_center_world=centre + d,
                   planner=f"{candidate.planner}+touch" if candidate.planner else "touch")


__all__ = ["RETRY_MODES", "TouchCorrection", "TouchRetryConfig", "corrected_candidate", "touch_correction"]
