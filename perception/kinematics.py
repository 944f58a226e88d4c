"""Forward kinematics of the Robotiq 3-Finger gripper with TakkTile taxels, on Pinocchio.

Two steps turn a gripper state into taxel poses:

1. :func:`counts_to_joint_angles` (from :mod:`hal.gripper_mapping`, shared with the SAPIEN gripper): encoder counts
   [A, B, C, S] (0..255) and the mode -> the 11 joint angles, with the free-motion
   mapping published in the vendor's joint-state publisher (from an Indiana University technical report, see
   ``../shared/reference/hardware-facts.md``). The 3F is underactuated; under contact the real phalanges deviate from this mapping,
   which is why the mapping is only the model of the *free* finger.
2. :class:`GripperKinematics`: joint angles (+ wrist pose) -> the position and normal of every taxel frame of the URDF.
   The model (joint placements, axes, parents, frame placements) comes from Pinocchio's URDF parser; the evaluation is the same
   product of transforms Pinocchio computes, vectorised with numpy over batches of states and over taxels, because a Python loop of
   per-state Pinocchio calls spends most of its time crossing into C++ 30 times per state. ``taxel_poses_pinocchio`` is that per-state
   Pinocchio path, kept as the reference the tests compare against.

Frames: the URDF root ``palm`` is the wrist frame of the project; approach = palm +y, closing axis = palm x (finger A at +x).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.errors import ConfigError
from hal.gripper_mapping import (
    JOINT_NAMES,
    PINCH_MAX_COUNT,
    PINCH_SCISSOR_RAD,
    counts_to_joint_angles,
    finger_angles_deg,
    scissor_angle_deg,
)
from hal.layout import TaxelLayout, description_path, load_layout
from hal.types import GripperMode

APPROACH_AXIS_WRIST = np.array([0.0, 1.0, 0.0])
CLOSING_AXIS_WRIST = np.array([1.0, 0.0, 0.0])  # from fingers B/C toward finger A
TOOL_OFFSET_M = 0.0875  # the URDF's `tool` frame along the approach axis


def _axis_angle_matrices(axis: NDArray[np.float64], angles: NDArray[np.float64]) -> NDArray[np.float64]:
    """(B, 3, 3) rotations about a fixed unit axis (Rodrigues), vectorised over angles."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s = np.sin(angles)[:, None, None]
    c = np.cos(angles)[:, None, None]
    return np.eye(3)[None] + s * K[None] + (1.0 - c) * (K @ K)[None]


@dataclass(frozen=True)
class _Joint:
    parent: int  # index into the joint list (0 = universe/palm)
    placement: NDArray[np.float64]  # 4x4 T_parent_joint at q = 0
    axis: NDArray[np.float64]
    q_index: int


class GripperKinematics:
    """Taxel poses of the gripper from joint angles (or counts), batched, in the wrist frame or any frame given by T_frame_wrist."""

    def __init__(self, urdf_path: str | Path | None = None, layout: TaxelLayout | None = None) -> None:
        self.layout = layout if layout is not None else load_layout()
        # each taxel layout names the URDF that carries its frames (hal/layout.py); the default layout's is robotiq_3f_wide.urdf
        path = Path(urdf_path) if urdf_path is not None else description_path(self.layout.urdf)
        if not path.is_file():
            raise ConfigError("urdf", f"gripper URDF not found: {path}", hint="pass the path of robotiq_3f.urdf")
        import pinocchio as pin  # a core dependency; imported here so `import perception` stays light

        self._pin = pin
        self.urdf_path = path
        try:
            self.model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            raise ConfigError("urdf", f"Pinocchio could not parse {path}: {exc}") from exc
        self.data = self.model.createData()
        names = tuple(self.model.names[i] for i in range(1, self.model.njoints))
        if names != JOINT_NAMES:
            raise ConfigError("urdf", f"unexpected joints {names}; vtgrasp expects {JOINT_NAMES}")
        self.joint_names = JOINT_NAMES
        self._joints: list[_Joint] = []
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            short = jm.shortname()
            if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
                axis = np.eye(3)["XYZ".index(short[-1])]
            elif short == "JointModelRevoluteUnaligned":
                axis = np.asarray(jm.extract().axis, dtype=np.float64)
            else:
                raise ConfigError("urdf", f"joint {self.model.names[j]} is {short}; only revolute joints are supported")
            self._joints.append(
                _Joint(parent=int(self.model.parents[j]), placement=self.model.jointPlacements[j].homogeneous.copy(),
                       axis=axis, q_index=int(self.model.idx_qs[j]))
            )
        self.taxel_names = tuple(self.layout.names())
        fids = []
        for name in self.taxel_names:
            if not self.model.existFrame(name, pin.FrameType.BODY):
                raise ConfigError("layout", f"taxel frame {name!r} of layout {self.layout.layout_id} is not in {path.name}")
            fids.append(self.model.getFrameId(name, pin.FrameType.BODY))
        self._frame_ids = fids
        self._taxel_parent = np.array([self.model.frames[f].parentJoint for f in fids])
        self._taxel_placement = np.stack([self.model.frames[f].placement.homogeneous for f in fids])  # (N, 4, 4)
        self.lower = np.asarray(self.model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.asarray(self.model.upperPositionLimit, dtype=np.float64)

    @property
    def n_taxels(self) -> int:
        return len(self.taxel_names)

    def _check_q(self, q: ArrayLike) -> NDArray[np.float64]:
        qa = np.asarray(q, dtype=np.float64)
        if qa.ndim == 1:
            qa = qa[None, :]
        if qa.ndim != 2 or qa.shape[1] != len(JOINT_NAMES):
            raise ConfigError("q", f"expected joint angles of shape ({len(JOINT_NAMES)},) or (B, {len(JOINT_NAMES)}), got {np.shape(q)}")
        if not np.all(np.isfinite(qa)):
            raise ConfigError("q", "joint angles contain NaN or infinite values")
        return qa

    @staticmethod
    def _check_frame(T_frame_wrist: ArrayLike | None, batch: int) -> NDArray[np.float64] | None:
        if T_frame_wrist is None:
            return None
        T = np.asarray(T_frame_wrist, dtype=np.float64)
        if T.shape == (4, 4):
            T = T[None]
        if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] not in (1, batch):
            raise ConfigError("T_frame_wrist", f"expected a 4x4 pose or ({batch}, 4, 4) poses, got {np.shape(T_frame_wrist)}")
        if not np.all(np.isfinite(T)):
            raise ConfigError("T_frame_wrist", "wrist pose contains NaN or infinite values")
        return T

    def joint_poses(self, q: ArrayLike) -> NDArray[np.float64]:
        """(B, 12, 4, 4): T_wrist_joint for the universe (identity) and each of the 11 joints, after their rotation."""
        qa = self._check_q(q)
        B = qa.shape[0]
        out = np.empty((B, len(self._joints) + 1, 4, 4))
        out[:, 0] = np.eye(4)
        local = np.zeros((B, 4, 4))
        local[:, 3, 3] = 1.0
        for j, jt in enumerate(self._joints, start=1):
            local[:, :3, :3] = _axis_angle_matrices(jt.axis, qa[:, jt.q_index])
            out[:, j] = out[:, jt.parent] @ (jt.placement @ local)
        return out

    def taxel_poses(
        self, q: ArrayLike, T_frame_wrist: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions (B, N, 3) and normals (B, N, 3) of every taxel for joint angles q, in the wrist frame or in ``frame``."""
        joints = self.joint_poses(q)
        B = joints.shape[0]
        T = np.einsum("bnij,njk->bnik", joints[:, self._taxel_parent], self._taxel_placement)  # (B, N, 4, 4)
        Tf = self._check_frame(T_frame_wrist, B)
        if Tf is not None:
            T = np.einsum("bij,bnjk->bnik", np.broadcast_to(Tf, (B, 4, 4)), T)
        return T[..., :3, 3].copy(), T[..., :3, 2].copy()

    def taxel_transforms(self, q: ArrayLike) -> NDArray[np.float64]:
        """(B, N, 4, 4) T_wrist_taxel."""
        joints = self.joint_poses(q)
        return np.einsum("bnij,njk->bnik", joints[:, self._taxel_parent], self._taxel_placement)

    def taxels_from_counts(
        self, counts: ArrayLike, mode: GripperMode | str = GripperMode.PINCH, T_frame_wrist: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.taxel_poses(counts_to_joint_angles(counts, mode), T_frame_wrist)

    def link_pose(self, name: str, q: ArrayLike) -> NDArray[np.float64]:
        """(B, 4, 4) T_wrist_<name> for any frame of the URDF (link, joint or taxel)."""
        if not self.model.existFrame(name):
            raise ConfigError("frame", f"no frame {name!r} in {self.urdf_path.name}")
        fid = self.model.getFrameId(name)
        frame = self.model.frames[fid]
        joints = self.joint_poses(q)
        return joints[:, frame.parentJoint] @ frame.placement.homogeneous

    def taxel_poses_pinocchio(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The reference path: Pinocchio's own framesForwardKinematics per state (slower; used by tests and benchmarks)."""
        qa = self._check_q(q)
        pin = self._pin
        pos = np.empty((qa.shape[0], self.n_taxels, 3))
        nrm = np.empty_like(pos)
        for b in range(qa.shape[0]):
            pin.framesForwardKinematics(self.model, self.data, qa[b])
            for i, fid in enumerate(self._frame_ids):
                M = self.data.oMf[fid]
                pos[b, i] = M.translation
                nrm[b, i] = M.rotation[:, 2]
        return pos, nrm


def fingertip_gap_m(kin: GripperKinematics, count: int, mode: GripperMode = GripperMode.PINCH) -> float:
    """Distance along the closing axis between finger A's and finger B's distal tip taxels at ``count`` (for planner geometry)."""
    pos, _ = kin.taxels_from_counts([count, count, count, 0], mode)
    names = kin.taxel_names
    a = pos[0, names.index(_last_cell(kin.layout, "a_distal"))]
    b = pos[0, names.index(_last_cell(kin.layout, "b_distal"))]
    return float(abs(a[0] - b[0]))


def _last_cell(layout: TaxelLayout, strip: str) -> str:
    cells = [t.name for t in layout.taxels if t.strip == strip]
    if not cells:
        raise ConfigError("layout", f"no strip {strip!r} in layout {layout.layout_id}")
    return cells[-1]


__all__ = [
    "APPROACH_AXIS_WRIST", "CLOSING_AXIS_WRIST", "GripperKinematics", "JOINT_NAMES", "PINCH_MAX_COUNT", "PINCH_SCISSOR_RAD",
    "TOOL_OFFSET_M", "counts_to_joint_angles", "finger_angles_deg", "fingertip_gap_m", "scissor_angle_deg",
]
