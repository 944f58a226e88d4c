"""Tactile maps: contact pixels set, then a maximum filter and a Gaussian filter (the paper's Section II).

A tactile map has the camera image's size and C channels (1 for the scalar representations, 3 for normals). Each contact
pixel holds the contact's value; the map is then maximum-filtered over a disk of radius ``radius_px`` (a disk, not a square,
so that the blobs do not depend on how the grasp is turned in the image, which the rotated crop view relies on) and blurred
with a Gaussian of ``sigma_px`` (kernel half-width ``gauss_radius_px``), both with zero outside the image. Both
sizes come from metric tolerances at the contacts' depth (:func:`kernel_for_depth`), so a calibration error or a small object
motion of that many metres is absorbed whatever the distance of the object.

Signed values (thickness and normals can be negative) go through a *signed* maximum filter: the positive and negative parts
are maximum-filtered separately and each pixel keeps the one of larger magnitude, with its sign. With a plain maximum
filter a negative blob would vanish into the zero background. Several contacts on one pixel keep the value of largest
magnitude, as the filter would.

:func:`render_tactile_map` is the fast path. It works only on the canvas around the contacts, which is exact because the map
is zero farther than ``radius_px + gauss_radius_px`` from every contact. Its signed maximum filter is computed by painting the
disk footprint, scaled by the contact's value, at each contact pixel, keeping at every pixel the value of largest magnitude
(ties: the positive one): for a map that is zero except at M pixels that *is* the filter (M <= 30 small array operations,
where OpenCV's dilate with a non-rectangular kernel costs about 0.5 ms per channel on this canvas). The Gaussian is OpenCV's.
:func:`render_tactile_map_reference` is the same definition computed the obvious way (whole image, float64, both signed parts
through ``scipy.ndimage.maximum_filter``, then ``gaussian_filter``); the tests and the benchmark check that both agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.errors import PerceptionInputError


@dataclass(frozen=True)
class BlobKernel:
    """Pixel sizes of the two filters. ``sigma_px == 0`` means no Gaussian (maximum filter only)."""

    radius_px: int
    sigma_px: float
    gauss_radius_px: int

    @property
    def reach_px(self) -> int:
        """How far from a contact pixel the map can be non-zero."""
        return self.radius_px + self.gauss_radius_px


def kernel_for_depth(
    *,
    tolerance_m: float,
    sigma_m: float,
    depth_m: float,
    focal_px: float,
    truncate: float = 3.0,
    min_radius_px: int = 0,
    min_sigma_px: float = 0.0,
) -> BlobKernel:
    """Filter sizes in pixels for metric sizes seen at ``depth_m`` by a camera of focal length ``focal_px``.

    ``radius_px = round(tolerance_m * f / z)``, ``sigma_px = sigma_m * f / z`` and the Gaussian kernel reaches
    ``ceil(truncate * sigma_px)`` pixels. ``min_*`` keep blobs at least that large (the encoder passes half an output pixel so
    that no contact is lost when the map is resampled).
    """
    if not (depth_m > 0 and math.isfinite(depth_m)):
        raise PerceptionInputError("contact depth", f"must be positive and finite, got {depth_m}")
    px_per_m = focal_px / depth_m
    radius = max(int(min_radius_px), int(round(tolerance_m * px_per_m)))
    sigma = max(float(min_sigma_px), sigma_m * px_per_m) if sigma_m > 0 else 0.0
    gr = int(math.ceil(truncate * sigma)) if sigma > 0 else 0
    return BlobKernel(radius_px=radius, sigma_px=sigma, gauss_radius_px=gr)


@dataclass(frozen=True, eq=False)
class TactileMap:
    """A tactile map stored as the canvas around its contacts.

    ``data`` (h, w, C) float32 holds the map on image rows ``y0:y0+h`` and columns ``x0:x0+w``; everywhere else it is 0.
    """

    data: NDArray[np.float32]
    x0: int
    y0: int
    image_height: int
    image_width: int

    @property
    def n_channels(self) -> int:
        return int(self.data.shape[2])

    def full(self) -> NDArray[np.float32]:
        """The whole (H, W, C) map."""
        out = np.zeros((self.image_height, self.image_width, self.n_channels), dtype=np.float32)
        h, w = self.data.shape[:2]
        out[self.y0 : self.y0 + h, self.x0 : self.x0 + w] = self.data
        return out


def disk_footprint(radius_px: int) -> NDArray[np.uint8]:
    """(2r+1, 2r+1) footprint of the maximum filter: the pixels within ``radius_px`` of the centre."""
    r = int(radius_px)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy <= r * r + r).astype(np.uint8)  # + r: the usual rasterisation, keeps the 4 axis tips of radius r


def _check_contacts(pixels: ArrayLike, values: ArrayLike, image_size: tuple[int, int]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    px = np.asarray(pixels)
    vals = np.asarray(values, dtype=np.float64)
    if px.ndim != 2 or px.shape[1] != 2:
        raise PerceptionInputError("pixels", f"must have shape (M, 2) as (column, row), got {px.shape}")
    if vals.ndim != 2 or vals.shape[0] != px.shape[0]:
        raise PerceptionInputError("values", f"must have shape (M, C) with M = {px.shape[0]}, got {vals.shape}")
    if not np.all(np.isfinite(vals)):
        raise PerceptionInputError("values", "contains NaN or infinite values")
    px = px.astype(np.int64)
    h, w = image_size
    if px.size and (px[:, 0].min() < 0 or px[:, 0].max() >= w or px[:, 1].min() < 0 or px[:, 1].max() >= h):
        raise PerceptionInputError("pixels", f"must lie inside the {w}x{h} image (drop the others when projecting)")
    return px, vals


def _planes(vals: NDArray[np.float64]) -> list[tuple[int, float]]:
    """The (channel, sign) planes to maximum-filter: a channel's positive part if any value is > 0, its negative part if
    any is < 0 (a channel with only zeros keeps its positive plane so that it exists)."""
    planes: list[tuple[int, float]] = []
    for k in range(vals.shape[1]):
        col = vals[:, k]
        has_neg = bool(np.any(col < 0))
        if np.any(col > 0) or not has_neg:
            planes.append((k, 1.0))
        if has_neg:
            planes.append((k, -1.0))
    return planes


def _seed(
    px: NDArray[np.int64], vals: NDArray[np.float64], planes: list[tuple[int, float]], shape: tuple[int, int], x0: int, y0: int
) -> NDArray[np.float32]:
    """(h, w, P) canvas of the planes' (non-negative) parts at the contact pixels."""
    canvas = np.zeros((shape[0], shape[1], len(planes)), dtype=np.float32)
    rows = px[:, 1] - y0
    cols = px[:, 0] - x0
    for j, (k, sign) in enumerate(planes):
        np.maximum.at(canvas[:, :, j], (rows, cols), np.maximum(sign * vals[:, k], 0.0).astype(np.float32))
    return canvas


def _max_filter_sparse(
    px: NDArray[np.int64], vals: NDArray[np.float64], shape: tuple[int, int], x0: int, y0: int, radius: int
) -> NDArray[np.float32]:
    """The signed disk maximum filter of the (h, w, C) canvas with the contacts, painted contact by contact: each pixel of a
    contact's disk takes the contact's value where its magnitude beats what is there (ties: the positive value), which is
    the signed maximum filter of the module text (the tests check it against scipy's maximum_filter of both parts)."""
    h, w = shape
    canvas = np.zeros((h, w, vals.shape[1]), dtype=np.float32)
    fp = disk_footprint(radius).astype(np.float32)[:, :, None]
    v32 = vals.astype(np.float32)
    for (u, v), val in zip(px, v32, strict=True):
        r0, c0 = int(v) - y0 - radius, int(u) - x0 - radius
        ra, ca = max(0, r0), max(0, c0)
        rb, cb = min(h, r0 + 2 * radius + 1), min(w, c0 + 2 * radius + 1)
        region = canvas[ra:rb, ca:cb]
        new = fp[ra - r0 : rb - r0, ca - c0 : cb - c0] * val
        an, ar = np.abs(new), np.abs(region)
        np.copyto(region, new, where=(an > ar) | ((an == ar) & (new > region)))
    return canvas


def _merge_signed(dilated: NDArray[Any], planes: list[tuple[int, float]], c: int) -> NDArray[Any]:
    """Back to C signed channels: where a channel has both parts, the larger magnitude wins, with its sign."""
    out = np.empty((*dilated.shape[:2], c), dtype=dilated.dtype)
    j = 0
    for k in range(c):
        if j + 1 < len(planes) and planes[j + 1][0] == k:  # both parts
            pos, neg = dilated[:, :, j], dilated[:, :, j + 1]
            out[:, :, k] = np.where(pos >= neg, pos, -neg)
            j += 2
        else:
            out[:, :, k] = planes[j][1] * dilated[:, :, j]
            j += 1
    return out


def render_tactile_map(
    pixels: ArrayLike,
    values: ArrayLike,
    *,
    image_size: tuple[int, int],
    kernel: BlobKernel,
    align: tuple[int, int] = (1, 1),
) -> TactileMap:
    """Tactile map of the (H, W) image with contacts at ``pixels`` (M, 2) as (column, row) holding ``values`` (M, C).

    The canvas spans the contacts' bounding box grown by the kernel reach, clipped to the image; ``align`` = (ax, ay) grows it
    further so that its corners fall on multiples of (ax, ay) (the encoder's integer-factor area resampling needs that).
    With no contact the canvas is empty (0 x 0).
    """
    h_img, w_img = image_size
    px, vals = _check_contacts(pixels, values, image_size)
    c = vals.shape[1]
    if len(px) == 0:
        return TactileMap(np.zeros((0, 0, c), dtype=np.float32), 0, 0, h_img, w_img)
    reach = kernel.reach_px
    ax, ay = align
    x0 = max(0, int(px[:, 0].min()) - reach) // ax * ax
    y0 = max(0, int(px[:, 1].min()) - reach) // ay * ay
    x1 = min(w_img, -(-(int(px[:, 0].max()) + reach + 1) // ax) * ax)
    y1 = min(h_img, -(-(int(px[:, 1].max()) + reach + 1) // ay) * ay)
    out = _max_filter_sparse(px, vals, (y1 - y0, x1 - x0), x0, y0, max(0, kernel.radius_px))
    if kernel.sigma_px > 0:
        k = 2 * kernel.gauss_radius_px + 1
        out = np.asarray(
            cv2.GaussianBlur(out, (k, k), sigmaX=kernel.sigma_px, sigmaY=kernel.sigma_px, borderType=cv2.BORDER_CONSTANT),
            dtype=np.float32,
        ).reshape(out.shape)
    return TactileMap(np.ascontiguousarray(out, dtype=np.float32), x0, y0, h_img, w_img)


def render_tactile_map_reference(
    pixels: ArrayLike, values: ArrayLike, *, image_size: tuple[int, int], kernel: BlobKernel
) -> NDArray[np.float64]:
    """The same map computed on the whole image with ``scipy.ndimage`` (float64); the reference of tests and benchmark."""
    from scipy import ndimage  # imported here: the fast path does not need scipy

    px, vals = _check_contacts(pixels, values, image_size)
    c = vals.shape[1]
    # straightforward on purpose: the whole image, float64, the library filters (the same signed planes as the fast path)
    if len(px) == 0:
        return np.zeros((*image_size, c))
    planes = _planes(vals)
    seed = _seed(px, vals, planes, image_size, 0, 0).astype(np.float64)
    if kernel.radius_px > 0:
        foot = disk_footprint(kernel.radius_px).astype(bool)[:, :, None]
        seed = ndimage.maximum_filter(seed, footprint=foot, mode="constant", cval=0.0)
    out = _merge_signed(seed, planes, c).astype(np.float64)
    if kernel.sigma_px > 0:
        out = ndimage.gaussian_filter(
            out, sigma=kernel.sigma_px, radius=kernel.gauss_radius_px, mode="constant", cval=0.0, axes=(0, 1)
        )
    return np.asarray(out, dtype=np.float64)
