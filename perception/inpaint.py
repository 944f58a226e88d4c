"""Filling the holes of real depth images before they are encoded or planned on.

Real depth cameras return no value on shiny, dark or steep surfaces and at object edges (the ``valid == False`` pixels of a
:class:`hal.types.DepthFrame`). As GQ-CNN does (Dex-Net's ``DepthImage.inpaint``), each hole pixel is filled with the mean of
its already known 3x3 neighbours, growing inwards from the hole's border one ring per pass until no hole is left. The
passes run on OpenCV box filters, so a hole of radius r costs r passes of two box filters.

:func:`fill_holes` works at the resolution it is given (the encoder calls it on its small output image, where it is cheap);
:func:`inpaint_depth` is GQ-CNN's full-image variant: fill a down-scaled copy, then copy the up-scaled fill into the holes only.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.errors import PerceptionInputError


def fill_holes(
    depth: NDArray[np.float32], known: NDArray[np.bool_], *, max_passes: int | None = None
) -> tuple[NDArray[np.float32], int]:
    """Fill every pixel with ``known == False`` by iterated 3x3 neighbour averaging; returns (filled copy, pixels filled).

    Raises PerceptionInputError when no pixel is known (there is nothing to fill from). ``max_passes`` bounds the passes
    (None: until every hole is filled; then left-over holes keep 0).
    """
    if depth.shape != known.shape:
        raise PerceptionInputError("known", f"shape {known.shape} differs from the depth shape {depth.shape}")
    holes = ~known
    n_holes = int(holes.sum())
    out = np.where(known, depth, 0.0).astype(np.float32)
    if n_holes == 0:
        return out, 0
    if n_holes == out.size:
        raise PerceptionInputError("depth_m", "has no valid pixel to fill the holes from", hint="check the camera (range, exposure)")
    have = known.astype(np.float32)
    passes = 0
    remaining = n_holes
    while remaining and (max_passes is None or passes < max_passes):
        s = cv2.boxFilter(out, -1, (3, 3), normalize=False, borderType=cv2.BORDER_REFLECT)
        n = cv2.boxFilter(have, -1, (3, 3), normalize=False, borderType=cv2.BORDER_REFLECT)
        new = (have == 0) & (n > 0.5)
        out[new] = s[new] / n[new]
        have[new] = 1.0
        remaining -= int(new.sum())
        passes += 1
    return out, n_holes - remaining


def inpaint_depth(
    depth: NDArray[np.float32], valid: NDArray[np.bool_], *, rescale_factor: float = 0.5
) -> tuple[NDArray[np.float32], int]:
    """GQ-CNN's inpainting of a whole depth image: fill a copy scaled by ``rescale_factor`` (nearest), scale the fill back
    up (bilinear) and write it into the invalid pixels only. Returns (inpainted copy, number of pixels that were invalid)."""
    if not 0.0 < rescale_factor <= 1.0:
        raise PerceptionInputError("rescale_factor", f"must be in (0, 1], got {rescale_factor}")
    n_invalid = int((~valid).sum())
    out = np.where(valid, depth, 0.0).astype(np.float32)
    if n_invalid == 0:
        return out, 0
    h, w = depth.shape
    sw, sh = max(1, round(w * rescale_factor)), max(1, round(h * rescale_factor))
    # valid-aware down-scaling: the mean of the valid source pixels under each small pixel (a small pixel with none is a hole)
    num = cv2.resize(out, (sw, sh), interpolation=cv2.INTER_AREA)
    den = cv2.resize(valid.astype(np.float32), (sw, sh), interpolation=cv2.INTER_AREA)
    small_known = den > 1e-6
    small = np.where(small_known, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)
    small, _ = fill_holes(small, small_known)
    up = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    out[~valid] = up[~valid]
    return out, n_invalid
