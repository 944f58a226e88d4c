import numpy as np
import pytest

from perception.gripper_model import pinch_geometry
from perception.kinematics import GripperKinematics


@pytest.fixture(scope="module")
def geo():
    return pinch_geometry()


def test_pinch_profile_closes_monotonically_from_the_open_gripper(geo):
    assert geo.counts[0] == 0 and np.all(np.diff(geo.counts) > 0)
    assert np.all(np.diff(geo.widths_m) < 0)
    assert 0.15 < geo.max_opening_m < 0.25  # fully open pinch, pad to pad
    assert geo.widths_m[-1] == pytest.approx(0.0, abs=0.01)
    for w in (0.02, 0.06, 0.12):
        c = float(geo.count_for_width(w))
        assert float(np.interp(c, geo.counts, geo.widths_m)) == pytest.approx(w, abs=1e-3)
    # the pinch contact sits ahead of the palm along the approach axis, on the closing axis between the fingers
    assert np.all((geo.contact_y_m > 0.1) & (geo.contact_y_m < 0.2))
    np.testing.assert_allclose(geo.contact_center_for_width(0.06)[[0, 2]], 0.0, atol=2e-3)


def test_profile_agrees_with_the_kinematics(geo):
    kin = GripperKinematics()
    pos, _ = kin.taxels_from_counts([60, 60, 60, 0], "pinch")
    names = kin.taxel_names
    a = np.mean([pos[0, i] for i, n in enumerate(names) if n.startswith("taxel_a_distal_")], axis=0)
    b = np.mean([pos[0, i] for i, n in enumerate(names) if n.startswith("taxel_b_distal_")], axis=0)
    c = np.mean([pos[0, i] for i, n in enumerate(names) if n.startswith("taxel_c_distal_")], axis=0)
    k = int(np.flatnonzero(geo.counts == 60)[0])
    np.testing.assert_allclose(geo.contact_a_wrist_m[k], a, atol=1e-9)
    np.testing.assert_allclose(geo.contact_bc_wrist_m[k], (b + c) / 2, atol=1e-9)
    assert geo.widths_m[k] == pytest.approx(a[0] - (b[0] + c[0]) / 2)


def test_collision_points_cover_every_link(geo):
    assert set(geo.link_names) >= {"palm", "finger_a_link_3", "finger_b_link_3", "finger_c_link_3"}
    assert set(np.unique(geo.open_point_link)) == set(range(len(geo.link_names)))
    palm = geo.open_points_m[geo.open_point_link == geo.link_names.index("palm")]
    # the URDF's palm box: size 0.13 x 0.06 x 0.11 centred at (0, -0.01, 0)
    np.testing.assert_allclose(palm.min(axis=0), [-0.065, -0.04, -0.055], atol=1e-9)
    np.testing.assert_allclose(palm.max(axis=0), [0.065, 0.02, 0.055], atol=1e-9)
    assert geo.sweep_corners_m.shape[0] == len(geo.counts)


def test_encoder_crop_centre_default_is_the_pinch_contact(geo):
    from perception.encoder import DEFAULT_GRASP_CENTER_IN_WRIST_M

    y = DEFAULT_GRASP_CENTER_IN_WRIST_M[1]
    assert geo.contact_y_m.min() <= y <= geo.contact_y_m.max()
    assert abs(y - float(geo.contact_y_for_width(0.06))) < 0.003


def test_finger_points_fill_the_distal_and_medial_phalanges_at_the_touching_count():
    geo = pinch_geometry()
    pts, is_a = geo.finger_points_at(np.array([0.03, 0.07]), per_axis=3)
    assert pts.shape == (2, 6 * 27, 3) and int(is_a.sum()) == 2 * 27  # A's distal and medial boxes; B's and C's
    distal, is_a_d = geo.finger_points_at(0.05, distal_only=True)
    assert distal.shape == (3 * 64, 3) and int(is_a_d.sum()) == 64
    for k, w in enumerate((0.03, 0.07)):
        mid = np.interp(w, geo.widths_m[::-1], 0.5 * (geo.contact_a_wrist_m[::-1, 0] + geo.contact_bc_wrist_m[::-1, 0]))
        x = pts[k, :, 0] - mid
        assert np.all(x[is_a] > 0) and np.all(x[~is_a] < 0)  # A on +x: the closing axis points from B/C to A
        # the pads' centres are where the profile says they touch
        a_c = np.interp(w, geo.widths_m[::-1], geo.contact_a_wrist_m[::-1, 0])
        assert pts[k, is_a, 0].min() < a_c < pts[k, is_a, 0].max()
    assert np.abs(pts[1, :, 0]).mean() > np.abs(pts[0, :, 0]).mean()  # a wider grasp: fingers farther from the centre


def test_finger_of_points_names_each_finger_and_b_and_c_straddle_the_centre_line():
    geo = pinch_geometry()
    pts, is_a = geo.finger_points_at(np.array([0.02, 0.05]), per_axis=5, distal_only=True)
    finger = geo.finger_of_points(per_axis=5, distal_only=True)
    assert finger.shape == (3 * 125,) and np.array_equal(finger == 0, is_a)
    for k in range(2):
        z = pts[k, :, 2]
        # pinch mode: A's pad on the centre line, B's and C's beside it, a gap of more than 3 cm between them
        assert np.abs(z[finger == 0]).max() < 0.012
        assert z[finger == 1].min() > 0.015 and z[finger == 2].max() < -0.015
    # the interpolated points are the trilinear fill of the interpolated corners (a width between profile samples)
    w = 0.5 * (geo.widths_m[10] + geo.widths_m[11])
    corners = np.stack([np.interp(w, geo.widths_m[::-1], geo.sweep_corners_m[::-1, j, c])
                        for j in range(geo.sweep_corners_m.shape[1]) for c in range(3)]).reshape(-1, 8, 3)
    distal = [b for b, link in enumerate(geo.sweep_box_links) if link.endswith("_link_3")]
    got = geo.finger_points_at(w, per_axis=2, distal_only=True)[0].reshape(len(distal), 8, 3)
    assert np.allclose(got, corners[distal], atol=1e-12)  # per_axis 2: exactly the corners


def test_interpolating_a_rearranged_profile_gives_the_same_points_rearranged(geo):
    # the pad check interpolates the pads' points coordinate-major and pad by pad: every value must be the one
    # finger_points_at gives, bit for bit, or the planner's choices would change with the layout
    w = np.array([0.013, 0.05, geo.widths_m[7], 0.3])  # between samples, on one, beyond the widest (clipped)
    pts, _ = geo.finger_points_at(w, per_axis=5, distal_only=True)  # (4, P, 3)
    profile, _ = geo.points_profile(per_axis=5, distal_only=True)  # (M, P, 3)
    order = np.random.default_rng(0).permutation(profile.shape[1])
    got = geo.interpolate_profile(w, np.ascontiguousarray(profile[:, order].transpose(0, 2, 1)))  # (4, 3, P)
    assert got.shape == (4, 3, profile.shape[1])
    assert np.array_equal(got, pts[:, order].transpose(0, 2, 1))
    assert np.array_equal(geo.interpolate_profile(0.05, profile)[0], pts[1])
