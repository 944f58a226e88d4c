"""The gripper geometry the planner needs, computed from the URDF with :mod:`perception.kinematics` (nothing hand-copied).

- The *pinch profile*: for finger counts 0..``PINCH_PROFILE_MAX_COUNT`` in pinch mode, the gap between finger A's distal pad
  and fingers B/C's distal pads along the closing axis (wrist x), measured between pad centres (the mean of each distal
  strip's taxel frames, which sit on the pad surface), and where that pinch contact sits along the approach axis (wrist +y).
  The gap shrinks monotonically from the fully open gripper (count 0) to 0 (the pads meet); past that the free-motion
  mapping lets the fingers cross, so the profile stops there. ``count_for_width(w)`` is the count at which the free fingers
  would touch an object of width w; ``contact_y_for_width(w)`` is where the pads touch it.
- The *collision points*: points on the surfaces of every collision box of the URDF (palm and all phalanges; ``finger_spacing_m``
  apart on the distal and medial phalanges, twice that on the finger bases and proximal phalanges, ``palm_spacing_m`` on the
  palm), in the wrist frame, with the gripper open in pinch mode (count 0, how the executor approaches); and the boxes'
  corners, open and for the distal and medial phalanges at every count of the profile (the closing sweep). Corners suffice
  against a plane (the table): the lowest point of a box in any direction is one of its corners.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.geometry import make_pose, rpy_to_matrix
from hal.types import GripperMode

PINCH_PROFILE_STEP = 2  # counts between profile samples


@dataclass(frozen=True, eq=False)
class PinchGeometry:
    counts: NDArray[np.float64]  # (M,) finger counts of the profile, increasing from 0
    widths_m: NDArray[np.float64]  # (M,) pad gap along wrist x, decreasing to ~0
    contact_y_m: NDArray[np.float64]  # (M,) pinch contact along wrist +y
    contact_a_wrist_m: NDArray[np.float64]  # (M, 3) finger A's pad centre
    contact_bc_wrist_m: NDArray[np.float64]  # (M, 3) midpoint of fingers B and C's pad centres
    open_points_m: NDArray[np.float64]  # (K, 3) collision-surface points of the open gripper, wrist frame
    open_point_link: NDArray[np.int64]  # (K,) index into link_names
    open_corners_m: NDArray[np.float64]  # (8 B, 3) corners of every collision box of the open gripper (table test)
    sweep_corners_m: NDArray[np.float64]  # (M, 8 Bd, 3) corners of the distal + medial boxes at each profile count
    link_names: tuple[str, ...]
    sweep_box_links: tuple[str, ...]  # (Bd,) the link of each distal / medial box, in the order of sweep_corners_m
    # (K,) the collision box (index into open_corners_m's groups of 8) each open point lies on: the planner's collision test
    # clears a whole box at once when its corners' image footprint is certainly in front of the observed surface
    open_point_box: NDArray[np.int64]
    # finger_points_at's points at every profile sample, per (per_axis, distal_only): built on first use
    _points_profile: dict[Any, tuple[NDArray[np.float64], NDArray[np.bool_]]] = field(default_factory=dict, repr=False)

    def finger_points_at(self, width_m: NDArray[np.float64] | float, *, per_axis: int = 4,
                         distal_only: bool = False) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Points filling the distal (and unless ``distal_only`` the medial) phalanges at the count where the pads' centres
        touch an object of ``width_m``, wrist frame: ``(..., P, 3)``, and ``(P,)`` True for finger A's points;
        ``per_axis`` points along each box edge. Used to find what a closed hand touches (the pinch planner's task
        footprint): at most counts the distal pad is tilted, so it reaches well above and below its centre."""
        w = np.asarray(width_m, dtype=np.float64)
        profile, is_a = self.points_profile(per_axis=per_axis, distal_only=distal_only)
        # linear in the corners, so interpolating the points between profile samples is interpolating the corners
        return self.interpolate_profile(w, profile).reshape(*w.shape, -1, 3), is_a

    def points_profile(self, *, per_axis: int = 4, distal_only: bool = False
                       ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """:meth:`finger_points_at`'s points at every profile sample, ``(M, P, 3)``, and ``(P,)`` True for finger A's."""
        key = (int(per_axis), distal_only)
        if key not in self._points_profile:
            self._points_profile[key] = self._profile_points(*key)
        return self._points_profile[key]

    def interpolate_profile(self, width_m: NDArray[np.float64] | float, profile: NDArray[np.float64]) -> NDArray[np.float64]:
        """``profile`` (M, ...: a value per profile sample) linearly interpolated at the count where the pads touch an object
        of each width: (n, ...) for the n widths. Element by element the same arithmetic whatever the trailing layout, so a
        caller may interpolate only the part (or the arrangement) of the points it needs."""
        xp = self.widths_m[::-1]  # increasing
        wc = np.clip(np.asarray(width_m, dtype=np.float64), xp[0], xp[-1]).reshape(-1)
        j = np.clip(np.searchsorted(xp, wc, side="right") - 1, 0, len(xp) - 2)
        f = ((wc - xp[j]) / np.maximum(xp[j + 1] - xp[j], 1e-12)).reshape(-1, *([1] * (profile.ndim - 1)))
        rev = profile[::-1]
        return np.asarray((1.0 - f) * rev[j] + f * rev[j + 1])

    def _profile_points(self, per_axis: int, distal_only: bool) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        boxes = self._sweep_boxes(distal_only)
        corners = self.sweep_corners_m.reshape(len(self.counts), -1, 8, 3)[:, boxes]  # (M, B, 8, 3)
        t = np.linspace(0.0, 1.0, per_axis)
        a, b, c = (g.ravel() for g in np.meshgrid(t, t, t, indexing="ij"))
        # trilinear weights of the 8 corners, ordered as box_corners: x slowest, z fastest
        wts = np.stack([(a if sx else 1 - a) * (b if sy else 1 - b) * (c if sz else 1 - c)
                        for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)], axis=1)  # (G, 8)
        pts = np.einsum("gk,mbkj->mbgj", wts, corners).reshape(len(self.counts), -1, 3)
        return pts, self.finger_of_points(per_axis=per_axis, distal_only=distal_only) == 0

    def finger_of_points(self, *, per_axis: int = 4, distal_only: bool = False) -> NDArray[np.int64]:
        """(P,) 0, 1 or 2: the finger (A, B, C) of each point of :meth:`finger_points_at` with the same arguments."""
        fingers = np.array(["abc".index(self.sweep_box_links[b][len("finger_")]) for b in self._sweep_boxes(distal_only)],
                           dtype=np.int64)
        return np.repeat(fingers, per_axis ** 3)

    def _sweep_boxes(self, distal_only: bool) -> list[int]:
        """Indices into sweep_box_links of the distal and (unless ``distal_only``) medial boxes."""
        return [b for b, link in enumerate(self.sweep_box_links) if not distal_only or link.endswith("_link_3")]

    @property
    def max_opening_m(self) -> float:
        return float(self.widths_m[0])

    def _interp(self, width_m: NDArray[np.float64] | float, values: NDArray[np.float64]) -> NDArray[np.float64]:
        w = np.clip(np.asarray(width_m, dtype=np.float64), self.widths_m[-1], self.widths_m[0])
        return np.asarray(np.interp(w, self.widths_m[::-1], values[::-1]), dtype=np.float64)

    def count_for_width(self, width_m: NDArray[np.float64] | float) -> NDArray[np.float64]:
        return self._interp(width_m, self.counts)

    def contact_y_for_width(self, width_m: NDArray[np.float64] | float) -> NDArray[np.float64]:
        return self._interp(width_m, self.contact_y_m)

    def contact_center_for_width(self, width_m: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """(..., 3) midpoint of the A and BC pad centres (the grasp centre) in the wrist frame at the touching count."""
        w = np.asarray(width_m, dtype=np.float64)
        mid = 0.5 * (self.contact_a_wrist_m + self.contact_bc_wrist_m)
        return np.stack([self._interp(w, mid[:, k]) for k in range(3)], axis=-1)


def _collision_boxes(urdf: Path) -> dict[str, list[tuple[NDArray[np.float64], NDArray[np.float64]]]]:
    """link name -> [(T_link_box, size (3,))] for the box collision geometry of the URDF."""
    root = ET.parse(urdf).getroot()
    out: dict[str, list[tuple[NDArray[np.float64], NDArray[np.float64]]]] = {}
    for link in root.iter("link"):
        for col in link.iter("collision"):
            box = col.find("geometry/box")
            if box is None:
                continue
            org = col.find("origin")
            xyz = [float(v) for v in (org.get("xyz", "0 0 0") if org is not None else "0 0 0").split()]
            rpy = [float(v) for v in (org.get("rpy", "0 0 0") if org is not None else "0 0 0").split()]
            size = np.array([float(v) for v in box.get("size", "0 0 0").split()])
            out.setdefault(link.get("name", ""), []).append((make_pose(rpy_to_matrix(*rpy), xyz), size))
    return out


def box_corners(size: NDArray[np.float64]) -> NDArray[np.float64]:
    h = np.asarray(size, dtype=np.float64) / 2.0
    return np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


def box_surface_points(size: NDArray[np.float64], spacing_m: float) -> NDArray[np.float64]:
    """Points on the six faces of a box centred at the origin, at most ``spacing_m`` apart (edges and corners included)."""
    n = [max(2, int(math.ceil(s / spacing_m)) + 1) for s in size]
    axes = [np.linspace(-s / 2.0, s / 2.0, k) for s, k in zip(size, n, strict=True)]
    pts = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        gi, gj = np.meshgrid(axes[i], axes[j], indexing="ij")
        for sgn in (-1.0, 1.0):
            p = np.zeros((gi.size, 3))
            p[:, i] = gi.ravel()
            p[:, j] = gj.ravel()
            p[:, k] = sgn * size[k] / 2.0
            pts.append(p)
    return np.unique(np.round(np.concatenate(pts), 9), axis=0)


@functools.lru_cache(maxsize=4)
def pinch_geometry(urdf_path: str | None = None, *, palm_spacing_m: float = 0.01, finger_spacing_m: float = 0.005) -> PinchGeometry:
    """The pinch geometry of the URDF (cached per path and spacing)."""
    from perception.kinematics import GripperKinematics, counts_to_joint_angles

    kin = GripperKinematics(urdf_path)
    names = kin.taxel_names
    idx = {f: [i for i, n in enumerate(names) if n.startswith(f"taxel_{f}_distal_")] for f in "abc"}
    if not all(idx.values()):
        raise ConfigError("layout", "the pinch profile needs distal taxel strips on fingers A, B and C")
    counts = np.arange(0, 256, PINCH_PROFILE_STEP, dtype=np.float64)
    q = counts_to_joint_angles(np.stack([counts, counts, counts, np.zeros_like(counts)], axis=1), GripperMode.PINCH)
    pos, _ = kin.taxel_poses(q)
    a = pos[:, idx["a"]].mean(axis=1)
    bc = 0.5 * (pos[:, idx["b"]].mean(axis=1) + pos[:, idx["c"]].mean(axis=1))
    gap = a[:, 0] - bc[:, 0]
    # keep the monotonically closing part, up to where the pads meet
    stop = int(np.argmax(gap <= 0)) if np.any(gap <= 0) else len(gap)
    keep = slice(0, max(2, stop + 1))
    counts, gap, a, bc, q = counts[keep], gap[keep], a[keep], bc[keep], q[keep]
    if np.any(np.diff(gap) >= 0):
        raise ConfigError("urdf", "the pinch gap does not shrink monotonically with the count; cannot build the profile")
    gap = np.maximum(gap, 0.0)
    boxes = _collision_boxes(kin.urdf_path)
    link_names = tuple(sorted(boxes))
    open_pts: list[NDArray[np.float64]] = []
    open_link: list[NDArray[np.int64]] = []
    open_corners: list[NDArray[np.float64]] = []
    open_box: list[NDArray[np.int64]] = []
    sweep_links = [n for n in link_names if n.endswith("_link_2") or n.endswith("_link_3")]
    for li, link in enumerate(link_names):
        T = kin.link_pose(link, q[0])[0]
        # the distal and medial phalanges come closest to the object: finest; the finger bases and proximal phalanges: twice that
        spacing = palm_spacing_m if link == "palm" else finger_spacing_m if link in sweep_links else 2.0 * finger_spacing_m
        for T_lb, size in boxes[link]:
            p = box_surface_points(size, spacing)
            Tb = T @ T_lb
            open_pts.append(p @ Tb[:3, :3].T + Tb[:3, 3])
            open_link.append(np.full(len(p), li))
            open_box.append(np.full(len(p), len(open_corners)))
            open_corners.append(box_corners(size) @ Tb[:3, :3].T + Tb[:3, 3])
    sweep, sweep_box_links = [], []
    for link in sweep_links:
        T = kin.link_pose(link, q)  # (M, 4, 4)
        for T_lb, size in boxes[link]:
            Tb = T @ T_lb
            sweep.append(np.einsum("mij,kj->mki", Tb[:, :3, :3], box_corners(size)) + Tb[:, None, :3, 3])
            sweep_box_links.append(link)
    return PinchGeometry(
        counts=counts, widths_m=gap, contact_y_m=0.5 * (a[:, 1] + bc[:, 1]), contact_a_wrist_m=a, contact_bc_wrist_m=bc,
        open_points_m=np.concatenate(open_pts), open_point_link=np.concatenate(open_link).astype(np.int64),
        open_corners_m=np.concatenate(open_corners), sweep_corners_m=np.concatenate(sweep, axis=1), link_names=link_names,
        sweep_box_links=tuple(sweep_box_links), open_point_box=np.concatenate(open_box).astype(np.int64),
    )


def oracle_geometry(urdf_path: str | None = None) -> PinchGeometry:
    """The gripper model the sim grasp oracle (:mod:`hal.sim.grasp_oracle`) checks its pinches with: the planners' own,
    sampled densely (1.8 cm on the palm, 6 mm on the fingers) because the oracle tests few grasps."""
    return pinch_geometry(urdf_path, palm_spacing_m=0.018, finger_spacing_m=0.006)
