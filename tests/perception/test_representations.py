"""Each representation's channel values on hand-built cases: a flat table 0.5 m below a downward-looking camera."""

import numpy as np
import pytest

from perception.encoder import EncoderConfig, VisuotactileEncoder
from perception.representations import contact_values, rotate_image_plane


def _encode(frame, rep, P, N, **kw):
    # no Gaussian, so a blob is a plateau of the exact contact value; output pixel = 4 x 4 camera pixels
    cfg = EncoderConfig(representation=rep, blur_sigma_m=0.0, blur_tolerance_m=0.01, **kw)
    enc = VisuotactileEncoder(cfg)
    x, info = enc.encode_with_info(frame, np.asarray(P, float), np.asarray(N, float), np.ones(len(P), bool))
    return x, info, enc


def test_contact_values_by_hand():
    zt = np.array([0.52, 0.49])
    zc = np.array([0.50, 0.50])
    n = np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]])
    assert contact_values("constant", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n, constant_peak=2.0).tolist() == [[2.0], [2.0]]
    np.testing.assert_allclose(contact_values("z", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n), [[0.52], [0.49]])
    np.testing.assert_allclose(contact_values("thickness", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n), [[0.02], [-0.01]])
    np.testing.assert_allclose(
        contact_values("normal", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n, scale_per_m=10.0),
        [[0.0, 0.0, 0.2], [-0.06, -0.08, 0.0]],
    )
    assert contact_values("none", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n).shape == (2, 0)
    np.testing.assert_allclose(
        contact_values("pressure", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n, pressure_kpa=np.array([5.0, 12.0])),
        [[0.5], [1.2]],  # kPa above baseline x 0.1 per kPa
    )
    # a contact never writes a negative pressure (noise around the threshold); a NaN (invalid cell) writes nothing
    np.testing.assert_allclose(
        contact_values("pressure", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n, pressure_kpa=np.array([-0.2, np.nan]),
                       scale_per_kpa=1.0),
        [[0.0], [0.0]],
    )
    with pytest.raises(ValueError, match="one pressure per contact"):
        contact_values("pressure", taxel_depth_m=zt, camera_depth_m=zc, normals_cam=n)


def test_thickness_sign_behind_and_in_front_of_the_surface(table_frame):
    # pixel (440, 300) and (200, 180) at 0.5 m; one taxel 2 cm behind the table surface, one 1 cm in front of it
    P = [[0.1 * 0.52 / 0.5, 0.05 * 0.52 / 0.5, 0.52], [-0.1 * 0.49 / 0.5, -0.05 * 0.49 / 0.5, 0.49]]
    x, info, enc = _encode(table_frame, "thickness", P, [[0, 0, -1.0]] * 2)
    assert enc.channel_names == ("depth", "tactile_thickness")
    assert info.n_contacts_used == 2
    t = x[1]
    assert t[75, 110] == pytest.approx(0.02, abs=1e-5)  # behind the visible surface: positive
    assert t[45, 50] == pytest.approx(-0.01, abs=1e-5)  # in front of it: negative
    assert t.max() == pytest.approx(0.02, abs=1e-5) and t.min() == pytest.approx(-0.01, abs=1e-5)


def test_z_and_constant(table_frame):
    P = [[0.1 * 0.52 / 0.5, 0.05 * 0.52 / 0.5, 0.52]]
    xz, _, _ = _encode(table_frame, "z", P, [[0, 0, -1.0]])
    assert xz[1, 75, 110] == pytest.approx(0.52, abs=1e-5)
    xc, _, _ = _encode(table_frame, "constant", P, [[0, 0, -1.0]], constant_peak=3.0)
    assert xc[1, 75, 110] == pytest.approx(3.0)
    assert xc[1, 10, 10] == 0.0


def test_normal_direction_is_thickness_times_normal(table_frame):
    n = np.array([0.6, 0.0, -0.8])
    P = [[0.1 * 0.53 / 0.5, 0.05 * 0.53 / 0.5, 0.53]]  # 3 cm behind the surface
    x, _, enc = _encode(table_frame, "normal", P, [n * 5.0])  # normals are normalised by the encoder
    assert enc.n_channels == 4
    np.testing.assert_allclose(x[1:, 75, 110], 0.03 * n, atol=1e-5)
    # a taxel in front of the surface flips the vector: -|d| n
    P2 = [[0.1 * 0.48 / 0.5, 0.05 * 0.48 / 0.5, 0.48]]
    x2, _, _ = _encode(table_frame, "normal", P2, [n])
    np.testing.assert_allclose(x2[1:, 75, 110], -0.02 * n, atol=1e-5)


def test_pressure_is_each_contacts_kpa_where_it_lands(table_frame):
    # two contacts on the table, pressed with 3 and 9 kPa: each blob is a plateau of its own pressure
    P = np.array([[0.1 * 0.5 / 0.5, 0.05, 0.5], [-0.1, -0.05, 0.5]])
    cfg = EncoderConfig(representation="pressure", blur_sigma_m=0.0, blur_tolerance_m=0.01)
    x = VisuotactileEncoder(cfg).encode(table_frame, P, np.tile([0.0, 0.0, -1.0], (2, 1)), np.ones(2, bool),
                                        pressure_kpa=np.array([3.0, 9.0]))
    assert x[1, 75, 110] == pytest.approx(0.3, abs=1e-6)
    assert x[1, 45, 50] == pytest.approx(0.9, abs=1e-6)
    assert x[1, 10, 10] == 0.0


def test_rotate_image_plane():
    v = np.array([[1.0, 0.0, 0.5]])
    np.testing.assert_allclose(rotate_image_plane(v, np.pi / 2), [[0.0, -1.0, 0.5]], atol=1e-12)
