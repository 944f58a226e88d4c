"""Tactile representations: which value each contact writes into the tactile map (the paper's Section II and Fig. 6).

- ``none``: no tactile channel (the depth-only baseline).
- ``constant``: a blob of constant peak at every contact (``constant_peak``), as in the paper's Fig. 6.
- ``z``: the raw camera depth ``z_T`` of the contact (the taxel's z in the OpenCV camera frame).
- ``thickness``: ``d = z_T - z_C``, the taxel's depth minus the camera depth at the taxel's pixel. The depth frame is the
  one taken before the grasp (the gripper is not in it), so ``d > 0`` for a taxel behind the visible surface (on the far side
  of the object: d is then about the object's thickness there) and ``d ~ 0`` (or slightly negative) for a taxel on the
  visible surface.
- ``normal``: the taxel's unit normal scaled by the thickness, ``d * n`` (3 channels: x, y, z of the OpenCV camera frame;
  in the crop view x and y are turned into the crop's axes, see :mod:`perception.crop`).
- ``pressure`` (beyond the paper's four): how hard each contact presses, the taxel's pressure above its tared baseline
  (``TactileFrame.delta_kpa``, kPa, what the barometer measures; force on the cell is about proportional to it, see
  :class:`hal.sim.config.SimTactileConfig`). Location alone cannot tell a firm pinch from a grazing one; the magnitude can.
  An overloaded cell reads the top of its range (a lower bound), so very firm contacts saturate rather than mislead.

Metric values are multiplied by ``scale_per_m`` (a channel value of 1 = 1 m at the default 1.0), pressures by
``scale_per_kpa`` (a channel value of 1 = 10 kPa at the default 0.1: about a TakkTile cell's headroom above ambient).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

REPRESENTATIONS: dict[str, tuple[str, ...]] = {
    "none": (),
    "constant": ("tactile_constant",),
    "z": ("tactile_z",),
    "thickness": ("tactile_thickness",),
    "normal": ("tactile_normal_x", "tactile_normal_y", "tactile_normal_z"),
    "pressure": ("tactile_pressure",),
}

# representations whose value needs the camera depth at the contact pixel
NEEDS_CAMERA_DEPTH = frozenset({"thickness", "normal"})
# representations whose value needs each taxel's pressure (the tactile frame's delta_kpa), not only its contact flag
NEEDS_PRESSURE = frozenset({"pressure"})


def channel_names(representation: str) -> tuple[str, ...]:
    return REPRESENTATIONS[representation]


def contact_values(
    representation: str,
    *,
    taxel_depth_m: NDArray[np.float64],
    camera_depth_m: NDArray[np.float64],
    normals_cam: NDArray[np.float64],
    constant_peak: float = 1.0,
    scale_per_m: float = 1.0,
    pressure_kpa: NDArray[np.float64] | None = None,
    scale_per_kpa: float = 0.1,
) -> NDArray[np.float64]:
    """(M, C) values of M contacts. ``camera_depth_m`` is only read for thickness and normal; ``normals_cam`` (M, 3) unit;
    ``pressure_kpa`` (M,) only for pressure (required there: a contact's pressure above its baseline, kPa)."""
    m = len(taxel_depth_m)
    if representation == "none":
        return np.zeros((m, 0))
    if representation == "constant":
        return np.full((m, 1), float(constant_peak))
    if representation == "pressure":
        if pressure_kpa is None or len(pressure_kpa) != m:
            raise ValueError(f"the pressure representation needs one pressure per contact ({m}), got "
                             f"{None if pressure_kpa is None else len(pressure_kpa)}")
        p = np.asarray(pressure_kpa, dtype=np.float64)
        # a contact reads a positive delta by definition (contact_on_kpa); never let noise write a negative pressure
        return (scale_per_kpa * np.clip(np.nan_to_num(p, nan=0.0), 0.0, None))[:, None]
    if representation == "z":
        return (scale_per_m * taxel_depth_m)[:, None]
    thickness = scale_per_m * (taxel_depth_m - camera_depth_m)
    if representation == "thickness":
        return thickness[:, None]
    if representation == "normal":
        return thickness[:, None] * normals_cam
    raise KeyError(f"unknown representation {representation!r}; known: {sorted(REPRESENTATIONS)}")


def sample_depth(
    depth_m: NDArray[np.float32], valid: NDArray[np.bool_], pixels: NDArray[np.int64], *, radius_px: int
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Camera depth at each (column, row) pixel: the pixel's own value when valid, else the valid pixel nearest to it within
    ``radius_px`` (a hole in the depth image under a contact is filled within the blur tolerance, not from afar).
    Returns (depth (M,), found (M,)); depth is NaN where nothing valid lies within the radius."""
    h, w = depth_m.shape
    out = np.full(len(pixels), np.nan)
    found = np.zeros(len(pixels), dtype=bool)
    for i, (u, v) in enumerate(pixels):
        if valid[v, u]:
            out[i] = depth_m[v, u]
            found[i] = True
            continue
        r = max(1, radius_px)
        y0, y1, x0, x1 = max(0, v - r), min(h, v + r + 1), max(0, u - r), min(w, u + r + 1)
        win = valid[y0:y1, x0:x1]
        if not win.any():
            continue
        ys, xs = np.nonzero(win)
        d2 = (ys + y0 - v) ** 2 + (xs + x0 - u) ** 2
        j = int(np.argmin(d2))
        out[i] = depth_m[ys[j] + y0, xs[j] + x0]
        found[i] = True
    return out, found


def rotate_image_plane(values: NDArray[np.float64], angle_rad: float) -> NDArray[np.float64]:
    """Express the x, y components of (M, 3) normal values in axes turned by ``angle_rad`` in the image plane (the crop's
    axes: x along the grasp axis); z is unchanged."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    out = values.copy()
    out[:, 0] = c * values[:, 0] + s * values[:, 1]
    out[:, 1] = -s * values[:, 0] + c * values[:, 1]
    return out
