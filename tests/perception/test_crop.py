"""Crop geometry: centre, metric scale, rotation to the closing axis, no mirroring; the full view's fast path."""

import cv2
import numpy as np
import pytest

from hal.geometry import invert, make_pose, rot_z, transform_points
from perception.crop import crop_view, full_view, resample, resample_depth
from perception.encoder import EncoderConfig, VisuotactileEncoder
from perception.projection import project_points
from perception.synthetic import Scene, box_on_table, default_intrinsics, render_frame
from tests.perception.conftest import top_down_camera

CENTER_IN_WRIST = (0.0, 0.15, 0.0)


def _wrist_top_down(center_world, yaw):
    """Wrist pose approaching straight down (wrist +y = world -z) with the closing axis (wrist x) at ``yaw`` in the table plane."""
    x = rot_z(yaw) @ np.array([1.0, 0.0, 0.0])
    y = np.array([0.0, 0.0, -1.0])
    z = np.cross(x, y)
    R = np.stack([x, y, z], axis=1)
    o = np.asarray(center_world, float) - R @ np.asarray(CENTER_IN_WRIST)
    return make_pose(R, o)


@pytest.mark.parametrize("yaw", [0.0, 0.4, 1.9, -2.6])
def test_crop_centre_scale_and_rotation(yaw):
    intr = default_intrinsics()
    T_wc = top_down_camera(0.5)
    g = np.array([0.03, -0.02, 0.1])
    T_ww = _wrist_top_down(g, yaw)
    T_cw = invert(T_wc) @ T_ww
    view = crop_view(intr, T_cw, grasp_center_in_wrist_m=CENTER_IN_WRIST, crop_size_m=0.16, output_size=(64, 64))
    m_per_px = 0.16 / 64
    axis = T_ww[:3, 0]
    pts_w = np.array([g, g + 0.03 * axis, g - 0.02 * axis])
    uv = project_points(transform_points(invert(T_wc), pts_w), intr).uv
    out = view.image_to_output(uv)
    c = (64 - 1) / 2.0
    np.testing.assert_allclose(out[0], [c, c], atol=1e-6)  # the grasp centre is the crop's centre
    np.testing.assert_allclose(out[1], [c + 0.03 / m_per_px, c], atol=1e-6)  # finger A's side: +x of the crop, at scale
    np.testing.assert_allclose(out[2], [c - 0.02 / m_per_px, c], atol=1e-6)
    assert np.linalg.det(view.M_stage_to_src[:, :2]) > 0  # a rotation and a scale, never a mirror
    np.testing.assert_allclose(view.output_to_image(out[:, 0], out[:, 1]), uv, atol=1e-6)


def test_crop_sees_the_same_pattern_whatever_the_grasp_yaw():
    """Contacts placed relative to the grasp give the same crop for every yaw of the grasp (and of the pattern)."""
    intr = default_intrinsics()
    T_wc = top_down_camera(0.5)
    frame = render_frame(Scene(objects=()), intr, T_wc)
    enc = VisuotactileEncoder(
        EncoderConfig(representation="constant", view="crop", crop_size_m=0.16, output_height_px=48, output_width_px=48,
                      grasp_center_in_wrist_m=CENTER_IN_WRIST)
    )
    g = np.array([0.02, 0.01, 0.0])
    maps = []
    for yaw in (0.0, 0.7, 2.2):
        T_ww = _wrist_top_down(g, yaw)
        a, zax = T_ww[:3, 0], T_ww[:3, 2]
        P_w = np.array([g + 0.03 * a, g - 0.03 * a + 0.01 * zax, g - 0.03 * a - 0.01 * zax])
        P_c = transform_points(invert(T_wc), P_w)
        x = enc.encode(frame, P_c, np.tile([0.0, 0.0, -1.0], (3, 1)), np.ones(3, bool), T_camera_wrist=invert(T_wc) @ T_ww)
        maps.append(x[1])
    right = maps[0][:, 24:]  # finger A's contact is 3 cm along +x of the crop: column 23.5 + 9
    peak = np.unravel_index(np.argmax(right), right.shape)
    assert abs(peak[1] + 24 - (47 / 2 + 0.03 / (0.16 / 48))) <= 1.0 and abs(peak[0] - 47 / 2) <= 1.0
    left = maps[0][:, :24]  # the B and C contacts, 1 cm either side of the axis, 3 cm along -x
    assert left[:, 14].max() > 0.5 and left[:, :5].max() == 0.0
    for m in maps[1:]:
        np.testing.assert_allclose(m, maps[0], atol=0.05)  # equal up to bilinear resampling


def test_crop_depth_and_outside_pixels():
    intr = default_intrinsics()
    T_wc = top_down_camera(0.5)
    frame = render_frame(Scene(objects=(box_on_table(0.0, 0.0, (0.1, 0.1, 0.1)),)), intr, T_wc)
    T_ww = _wrist_top_down((0.0, 0.0, 0.08), 0.3)
    view = crop_view(intr, invert(T_wc) @ T_ww, grasp_center_in_wrist_m=CENTER_IN_WRIST, crop_size_m=0.06, output_size=(32, 32))
    d, known = resample_depth(view, frame.depth_m, frame.valid)
    assert known.all()
    np.testing.assert_allclose(d, 0.4, atol=1e-5)  # the crop is inside the box top, 0.4 m from the camera
    # a crop that hangs over the image border: the outside pixels carry no depth
    T_edge = _wrist_top_down((0.26, 0.0, 0.0), 0.0)
    v2 = crop_view(intr, invert(T_wc) @ T_edge, grasp_center_in_wrist_m=CENTER_IN_WRIST, crop_size_m=0.16, output_size=(32, 32))
    d2, known2 = resample_depth(v2, frame.depth_m, frame.valid)
    assert known2[:, :8].all() and not known2[:, -8:].any()


def test_full_view_canvas_path_equals_resizing_the_whole_map():
    rng = np.random.default_rng(1)
    img = np.zeros((480, 640, 2), np.float32)
    img[96:200, 40:180] = rng.random((104, 140, 2))
    view = full_view((480, 640), (120, 160))
    whole = cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA)
    part = resample(view, img[96:200, 40:180], x0=40, y0=96)
    np.testing.assert_allclose(part, whole, atol=1e-6)
    with pytest.raises(ValueError, match="aligned"):
        resample(view, img[97:200, 40:180], x0=40, y0=97)
    # non-integer factors take the general path and still agree
    v3 = full_view((480, 640), (100, 150))
    np.testing.assert_allclose(
        resample(v3, img[96:200, 40:180], x0=40, y0=96), cv2.resize(img, (150, 100), interpolation=cv2.INTER_AREA), atol=1e-6
    )
