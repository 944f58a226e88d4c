"""Pictures like the paper's Fig. 2: each tactile channel as a heat map over the RGB or depth image, then all overlaid.

Images are OpenCV BGR uint8 (H, W, 3). Heat maps are transparent where the channel is 0 and opaque (``alpha_max``) at the
channel's largest magnitude, so the scene stays visible around the blobs. Signed channels (thickness, normals) use a
diverging colour: red for positive values, blue for negative ones; unsigned channels use the ``inferno`` colour map.
The "all channels" overlay gives each channel its own hue (x red, y green, z blue for normals), as Fig. 2 overlays the three.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from hal.geometry import invert
from hal.types import CameraIntrinsics
from perception.errors import PerceptionInputError
from perception.planner import GraspCandidate
from perception.projection import project_points

Image = NDArray[np.uint8]
CHANNEL_HUES_BGR = ((0, 0, 255), (0, 200, 0), (255, 0, 0), (0, 200, 255), (255, 0, 255))


def depth_to_bgr(depth_m: NDArray[np.floating], valid: NDArray[np.bool_] | None = None) -> Image:
    """Grey depth picture: near = bright, far = dark, invalid pixels black (range from the valid pixels' 1st..99th percentile)."""
    d = np.asarray(depth_m, dtype=np.float32)
    ok = (d > 0) & np.isfinite(d) if valid is None else (valid & np.isfinite(d))
    if not ok.any():
        return np.zeros((*d.shape, 3), np.uint8)
    lo, hi = np.percentile(d[ok], [1, 99])
    g = np.clip((hi - d) / max(float(hi - lo), 1e-6), 0.0, 1.0)
    g = np.where(ok, 40 + 215 * g, 0).astype(np.uint8)
    return np.repeat(g[:, :, None], 3, axis=2)


def rgb_to_bgr(rgb: NDArray[np.uint8]) -> Image:
    return np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8)[:, :, ::-1])


def _blend(base: Image, color: NDArray[np.float32], alpha: NDArray[np.float32]) -> Image:
    out = base.astype(np.float32) * (1.0 - alpha[:, :, None]) + color * alpha[:, :, None]
    return np.clip(out, 0, 255).astype(np.uint8)


def heat_overlay(base: Image, channel: NDArray[np.floating], *, alpha_max: float = 0.75, scale: float | None = None) -> Image:
    """One channel over ``base`` (same H, W). ``scale``: the magnitude shown fully opaque (default: the channel's max |value|)."""
    c = np.asarray(channel, dtype=np.float32)
    if c.shape != base.shape[:2]:
        raise PerceptionInputError("channel", f"has shape {c.shape}, the picture is {base.shape[:2]}")
    m = float(np.abs(c).max()) if scale is None else float(scale)
    if m <= 0:
        return base.copy()
    a = np.clip(np.abs(c) / m, 0.0, 1.0)
    if c.min() < 0:  # signed: diverging red / blue
        color = np.where((c >= 0)[:, :, None], np.array([40, 40, 255], np.float32), np.array([255, 80, 40], np.float32))
    else:
        color = cv2.applyColorMap((a * 255).astype(np.uint8), cv2.COLORMAP_INFERNO).astype(np.float32)
    return _blend(base, color, (alpha_max * a).astype(np.float32))


def overlay_all(base: Image, channels: NDArray[np.floating], *, alpha_max: float = 0.75) -> Image:
    """Every channel over ``base`` at once, each in its own hue."""
    out = base.copy()
    for k, ch in enumerate(np.asarray(channels, dtype=np.float32)):
        m = float(np.abs(ch).max())
        if m <= 0:
            continue
        a = np.clip(np.abs(ch) / m, 0.0, 1.0)
        color = np.broadcast_to(np.array(CHANNEL_HUES_BGR[k % len(CHANNEL_HUES_BGR)], np.float32), (*ch.shape, 3))
        out = _blend(out, color, (alpha_max * a).astype(np.float32))
    return out


def _label(img: Image, text: str) -> Image:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (min(out.shape[1], 10 + 9 * len(text)), 22), (0, 0, 0), thickness=-1)
    cv2.putText(out, text, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def tactile_figure(base: Image, channels: NDArray[np.floating], names: Sequence[str], *, tile_width: int = 480) -> Image:
    """A row of tiles: the base picture, each channel over it, and (with more than one channel) all of them overlaid."""
    ch = np.asarray(channels, dtype=np.float32)
    if ch.ndim != 3 or ch.shape[1:] != base.shape[:2] or len(names) != len(ch):
        raise PerceptionInputError("channels", f"must be (C, H, W) = (len(names), {base.shape[0]}, {base.shape[1]}), got {ch.shape}")
    tiles = [_label(base, "scene")]
    for name, c in zip(names, ch, strict=True):
        m = float(np.abs(c).max())
        tiles.append(_label(heat_overlay(base, c), f"{name} (max |v| {m:.3g})"))
    if len(ch) > 1:
        tiles.append(_label(overlay_all(base, ch), "all overlaid"))
    h = int(round(base.shape[0] * tile_width / base.shape[1]))
    return np.concatenate([cv2.resize(t, (tile_width, h), interpolation=cv2.INTER_AREA) for t in tiles], axis=1)


def draw_candidates(
    base: Image, candidates: Sequence[GraspCandidate], intrinsics: CameraIntrinsics, T_world_camera: NDArray[np.float64]
) -> Image:
    """Grasp candidates over the picture: the closing line between the contacts (green = best .. red = worst), finger A's
    contact as a filled dot, the B/C contact as a ring."""
    out = base.copy()
    T_cw = invert(T_world_camera)
    n = len(candidates)
    for i, c in enumerate(reversed(candidates)):  # best drawn last, on top
        t = 1.0 - (n - 1 - i) / max(n - 1, 1)
        color = (0, int(255 * t), int(255 * (1 - t)))
        pts = np.stack([c.contact_a_world, c.contact_bc_world])
        proj = project_points(pts @ T_cw[:3, :3].T + T_cw[:3, 3], intrinsics)
        if not proj.in_image.all():
            continue
        (ua, va), (ub, vb) = (tuple(int(x) for x in p) for p in proj.pixel)
        cv2.line(out, (ua, va), (ub, vb), color, 1, cv2.LINE_AA)
        cv2.circle(out, (ua, va), 3, color, -1, cv2.LINE_AA)
        cv2.circle(out, (ub, vb), 3, color, 1, cv2.LINE_AA)
    return out


def write_png(path: str | Path, image: Image) -> Path:
    """Write a BGR uint8 picture as PNG; raises OSError when OpenCV cannot write it."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), image):
        raise OSError(f"could not write the PNG {p}")
    return p
