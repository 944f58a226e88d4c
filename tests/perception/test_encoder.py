"""The encoder contract: config round trip, channels and shapes, where a contact lands, views, and bad input."""

import json

import cv2
import numpy as np
import pytest

from hal.errors import ConfigError
from hal.types import CameraIntrinsics, DepthFrame
from perception.encoder import ENCODER_CONFIG_VERSION, EncoderConfig, VisuotactileEncoder
from perception.errors import PerceptionInputError
from perception.synthetic import default_intrinsics
from perception.tactile_map import kernel_for_depth, render_tactile_map_reference

N_TAXELS = 30


def _taxels(n_contact=5, z=0.5):
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.1, 0.1, N_TAXELS), rng.uniform(-0.08, 0.08, N_TAXELS), np.full(N_TAXELS, z)])
    N = np.tile([0.0, 0.0, -1.0], (N_TAXELS, 1))
    c = np.zeros(N_TAXELS, bool)
    c[:n_contact] = True
    return P, N, c


def test_config_round_trips_through_json():
    cfg = EncoderConfig(representation="normal", view="crop", task_channel=True, output_height_px=96, output_width_px=96,
                        crop_size_m=0.18, grasp_center_in_wrist_m=(0.0, 0.14, 0.001), depth_normalization="median")
    text = cfg.to_json()
    d = json.loads(text)
    assert d["version"] == ENCODER_CONFIG_VERSION and d["representation"] == "normal"
    back = EncoderConfig.from_json(text)
    assert back == cfg and back.fingerprint() == cfg.fingerprint()
    assert back.grasp_center_in_wrist_m == (0.0, 0.14, 0.001)
    assert EncoderConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.replace(blur_tolerance_m=0.02).fingerprint() != cfg.fingerprint()
    enc = VisuotactileEncoder(back)
    assert enc.channel_names == ("depth", "tactile_normal_x", "tactile_normal_y", "tactile_normal_z", "task")
    assert enc.input_shape == (5, 96, 96) and enc.n_channels == 5


def test_config_rejects_bad_values_unknown_fields_and_other_versions():
    with pytest.raises(ConfigError, match="representation"):
        EncoderConfig(representation="vibration")
    with pytest.raises(ConfigError, match="tactile_scale_per_kpa"):
        EncoderConfig(representation="pressure", tactile_scale_per_kpa=0.0)
    with pytest.raises(ConfigError, match="depth_max_m"):
        EncoderConfig(depth_min_m=1.0, depth_max_m=0.5)
    with pytest.raises(ConfigError, match="did you mean 'blur_tolerance_m'"):
        EncoderConfig.from_dict({"blur_tolerence_m": 0.01})
    with pytest.raises(ConfigError, match="version 2 is not supported"):
        EncoderConfig.from_dict({"version": 2})
    with pytest.raises(ConfigError, match="not valid JSON"):
        EncoderConfig.from_json("{")


@pytest.mark.parametrize(
    ("rep", "n"), [("none", 1), ("constant", 2), ("z", 2), ("thickness", 2), ("normal", 4), ("pressure", 2)]
)
def test_every_representation_has_its_channels(table_frame, rep, n):
    enc = VisuotactileEncoder(EncoderConfig(representation=rep))
    P, N, c = _taxels()
    x = enc.encode(table_frame, P, N, c, pressure_kpa=np.where(c, 4.0, 0.0))  # pressures are ignored but by "pressure"
    assert x.dtype == np.float32 and x.shape == (n, 120, 160) == enc.input_shape
    assert x.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(x[0], (0.5 - 0.2) / 1.3, atol=1e-6)  # channel 0: depth, range-normalised


def test_a_contact_at_a_known_point_lands_on_the_expected_output_pixel(table_frame):
    # (0.1, 0.05, 0.5) m projects to camera pixel (440, 300) = output pixel (110, 75) of the 4x smaller full view
    enc = VisuotactileEncoder(EncoderConfig(representation="constant", blur_tolerance_m=0.002, blur_sigma_m=0.001))
    P = np.array([[0.1, 0.05, 0.5], [0.0, 0.0, 0.5]])
    x, info = enc.encode_with_info(table_frame, P, np.tile([0.0, 0.0, -1.0], (2, 1)), np.array([True, False]))
    assert np.unravel_index(np.argmax(x[1]), x[1].shape) == (75, 110)
    assert info.n_contacts == 1 and info.n_contacts_used == 1
    assert x[1, 60, 80] == 0.0  # the taxel not in contact leaves no trace


def test_dropped_contacts_are_counted(table_frame):
    enc = VisuotactileEncoder(EncoderConfig(representation="thickness"))
    P = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, -0.3], [3.0, 0.0, 0.5]])
    _, info = enc.encode_with_info(table_frame, P, np.tile([0.0, 0.0, -1.0], (3, 1)), np.ones(3, bool))
    assert (info.n_contacts, info.n_contacts_used, info.n_behind_camera, info.n_outside_image) == (3, 1, 1, 1)


def test_encoder_equals_the_whole_image_reference(table_frame):
    """The canvas-and-blocks fast path gives what filtering the whole image with scipy and resizing it gives."""
    cfg = EncoderConfig(representation="normal", blur_tolerance_m=0.005, blur_sigma_m=0.003)
    enc = VisuotactileEncoder(cfg)
    rng = np.random.default_rng(5)
    P, _, c = _taxels(n_contact=12, z=0.52)
    N = rng.normal(size=(N_TAXELS, 3))
    x = enc.encode(table_frame, P, N, c)
    from perception.projection import project_points

    proj = project_points(P[c], table_frame.intrinsics)
    n = N[c] / np.linalg.norm(N[c], axis=1, keepdims=True)
    vals = (proj.depth_m - 0.5)[:, None] * n
    k = kernel_for_depth(tolerance_m=cfg.blur_tolerance_m, sigma_m=cfg.blur_sigma_m, depth_m=float(np.median(proj.depth_m)),
                         focal_px=600.0, min_radius_px=2)
    full = render_tactile_map_reference(proj.pixel, vals, image_size=(480, 640), kernel=k).astype(np.float32)
    ref = cv2.resize(full, (160, 120), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)
    np.testing.assert_allclose(x[1:], ref, atol=1e-6)


def test_holes_are_inpainted_and_counted(table_frame):
    valid = table_frame.valid.copy()
    valid[100:140, 200:260] = False
    depth = np.where(valid, table_frame.depth_m, 0.0).astype(np.float32)
    f = DepthFrame(depth_m=depth, valid=valid, timestamp_s=0.0, seq=1, intrinsics=table_frame.intrinsics,
                   T_world_camera=table_frame.T_world_camera)
    P, N, c = _taxels(0)
    x, info = VisuotactileEncoder(EncoderConfig(depth_normalization="none")).encode_with_info(f, P, N, c)
    assert info.invalid_px == 40 * 60 and info.inpainted_px == 10 * 15
    np.testing.assert_allclose(x[0], 0.5, atol=1e-6)
    x2 = VisuotactileEncoder(EncoderConfig(depth_normalization="none", inpaint=False)).encode(f, P, N, c)
    assert (x2[0] == 0).sum() == 150


def test_task_channel_and_batch(table_frame):
    enc = VisuotactileEncoder(EncoderConfig(representation="constant", task_channel=True))
    P, N, c = _taxels()
    task = np.zeros((480, 640), np.float32)
    task[:, 320:] = 1.0
    x = enc.encode(table_frame, P, N, c, task_map=task)
    assert x[2, :, :80].max() == 0.0 and x[2, :, 80:].min() == 1.0
    with pytest.raises(PerceptionInputError, match="task_map"):
        enc.encode(table_frame, P, N, c)
    with pytest.raises(PerceptionInputError, match=r"\[0, 1\]"):
        enc.encode(table_frame, P, N, c, task_map=task * 2)
    xb = enc.encode_batch([table_frame, table_frame], np.stack([P, P * 1.01]), np.stack([N, N]), np.stack([c, ~c]),
                          task_maps=[task, task])
    assert xb.shape == (2, 3, 120, 160)
    np.testing.assert_array_equal(xb[0], x)
    np.testing.assert_array_equal(xb[1], enc.encode(table_frame, P * 1.01, N, ~c, task_map=task))


def test_crop_view_needs_the_wrist_pose(table_frame):
    enc = VisuotactileEncoder(EncoderConfig(view="crop"))
    P, N, c = _taxels()
    with pytest.raises(PerceptionInputError, match="T_camera_wrist"):
        enc.encode(table_frame, P, N, c)


# ------------------------------------------------------------------------------------------------- bad input, one error each


def test_depth_of_the_wrong_shape_or_dtype(table_frame):
    intr = table_frame.intrinsics
    with pytest.raises(ValueError, match="depth_m must be float32"):  # hal.types refuses to build such a frame
        DepthFrame(depth_m=np.zeros((480, 640)), valid=table_frame.valid, timestamp_s=0.0, seq=0, intrinsics=intr,
                   T_world_camera=np.eye(4))
    enc = VisuotactileEncoder()
    P, N, c = _taxels()
    for bad in (table_frame.depth_m.astype(np.float64), table_frame.depth_m[:, :320], table_frame.depth_m.astype(np.uint16)):
        f = DepthFrame(depth_m=table_frame.depth_m, valid=table_frame.valid, timestamp_s=0.0, seq=0, intrinsics=intr,
                       T_world_camera=np.eye(4))
        object.__setattr__(f, "depth_m", bad)  # a frame mutated after construction is caught by the encoder itself
        with pytest.raises(PerceptionInputError, match="input 'depth_m': must be float32 with shape"):
            enc.encode(f, P, N, c)
    with pytest.raises(PerceptionInputError, match="DepthFrame"):
        enc.encode(table_frame.depth_m, P, N, c)  # type: ignore[arg-type]


def test_all_invalid_depth(table_frame):
    f = DepthFrame(depth_m=np.zeros((480, 640), np.float32), valid=np.zeros((480, 640), bool), timestamp_s=0.0, seq=0,
                   intrinsics=table_frame.intrinsics, T_world_camera=np.eye(4))
    P, N, c = _taxels()
    with pytest.raises(PerceptionInputError, match="no valid pixel"):
        VisuotactileEncoder().encode(f, P, N, c)
    nan = DepthFrame(depth_m=np.full((480, 640), np.nan, np.float32), valid=np.ones((480, 640), bool), timestamp_s=0.0, seq=0,
                     intrinsics=table_frame.intrinsics, T_world_camera=np.eye(4))
    with pytest.raises(PerceptionInputError, match="no valid pixel"):
        VisuotactileEncoder().encode(nan, P, N, c)


def test_K_that_is_not_3x3(table_frame):
    with pytest.raises(ConfigError, match="must be 3x3"):
        CameraIntrinsics(width=640, height=480, K=np.eye(3)[:, :2] @ np.ones((2, 4)))
    intr = default_intrinsics()
    object.__setattr__(intr, "K", np.hstack([intr.K, np.zeros((3, 1))]))
    f = DepthFrame(depth_m=table_frame.depth_m, valid=table_frame.valid, timestamp_s=0.0, seq=0, intrinsics=default_intrinsics(),
                   T_world_camera=np.eye(4))
    object.__setattr__(f, "intrinsics", intr)
    P, N, c = _taxels()
    with pytest.raises(ConfigError, match="3x3"):
        VisuotactileEncoder().encode(f, P, N, c)


def test_nan_taxel_poses(table_frame):
    enc = VisuotactileEncoder()
    P, N, c = _taxels()
    Pn = P.copy()
    Pn[7, 1] = np.nan
    with pytest.raises(PerceptionInputError, match=r"taxel_positions_cam.*NaN.*rows \[7\]"):
        enc.encode(table_frame, Pn, N, c)
    Nn = N.copy()
    Nn[3] = np.inf
    with pytest.raises(PerceptionInputError, match="taxel_normals_cam"):
        enc.encode(table_frame, P, Nn, c)
    with pytest.raises(PerceptionInputError, match="contact"):
        enc.encode(table_frame, P, N, c.astype(int))
    with pytest.raises(PerceptionInputError, match=r"\(N, 3\)"):
        enc.encode(table_frame, P[:, :2], N, c)


def test_the_pressure_representation_needs_a_pressure_per_taxel(table_frame):
    enc = VisuotactileEncoder(EncoderConfig(representation="pressure", blur_sigma_m=0.0))  # plateaus of the exact value
    assert enc.channel_names == ("depth", "tactile_pressure")
    P, N, c = _taxels()
    kpa = np.where(c, 6.0, np.nan)  # cells not in contact may be invalid (NaN): only contacts are read
    x = enc.encode(table_frame, P, N, c, pressure_kpa=kpa)
    assert x[1].max() == pytest.approx(0.6, rel=1e-5)  # 6 kPa at the default 0.1 per kPa
    with pytest.raises(PerceptionInputError, match="pressure_kpa") as exc:
        enc.encode(table_frame, P, N, c)
    assert "delta_kpa" in str(exc.value.hint)
    with pytest.raises(PerceptionInputError, match=r"shape \(30,\)"):
        enc.encode(table_frame, P, N, c, pressure_kpa=kpa[:10])
    with pytest.raises(PerceptionInputError, match="no finite pressure"):
        enc.encode(table_frame, P, N, c, pressure_kpa=np.full(N_TAXELS, np.nan))
    xb = enc.encode_batch([table_frame, table_frame], np.stack([P, P]), np.stack([N, N]), np.stack([c, c]),
                          pressure_kpa=np.stack([kpa, 2 * kpa]))
    np.testing.assert_array_equal(xb[0], x)
    assert xb[1, 1].max() == pytest.approx(1.2, rel=1e-5)
    # the constant representation ignores pressures altogether
    xc = VisuotactileEncoder(EncoderConfig(representation="constant", blur_sigma_m=0.0)).encode(table_frame, P, N, c)
    assert xc[1].max() == pytest.approx(1.0)
