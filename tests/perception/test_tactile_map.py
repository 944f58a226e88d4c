import numpy as np
import pytest

from perception.errors import PerceptionInputError
from perception.tactile_map import BlobKernel, disk_footprint, kernel_for_depth, render_tactile_map, render_tactile_map_reference


@pytest.mark.parametrize("channels", [1, 3])
def test_fast_path_matches_scipy_reference(channels):
    rng = np.random.default_rng(channels)
    px = np.concatenate([rng.integers(0, 320, (25, 1)), rng.integers(0, 240, (25, 1))], axis=1)
    px[:3] = [[0, 0], [319, 239], [2, 237]]  # contacts at the image border: the zero border must agree too
    vals = rng.normal(size=(25, channels))  # signed values
    k = BlobKernel(radius_px=7, sigma_px=3.0, gauss_radius_px=9)
    fast = render_tactile_map(px, vals, image_size=(240, 320), kernel=k)
    ref = render_tactile_map_reference(px, vals, image_size=(240, 320), kernel=k)
    np.testing.assert_allclose(fast.full(), ref, atol=1e-5)


def test_maximum_filter_then_gaussian_shape():
    k = BlobKernel(radius_px=3, sigma_px=0.0, gauss_radius_px=0)
    m = render_tactile_map([[100, 50]], [[2.0]], image_size=(120, 160), kernel=k).full()[..., 0]
    # maximum filter only: a disk of radius 3 of value 2 (37 pixels with the +r rasterisation)
    foot = disk_footprint(3)
    assert foot.sum() == 37 and foot[3].all() and foot[:, 3].all() and not foot[0, 0]
    np.testing.assert_array_equal(m[47:54, 97:104], 2.0 * foot)
    assert m.sum() == pytest.approx(2.0 * 37)
    kg = BlobKernel(radius_px=3, sigma_px=1.5, gauss_radius_px=5)
    g = render_tactile_map([[100, 50]], [[2.0]], image_size=(120, 160), kernel=kg).full()[..., 0]
    assert g.sum() == pytest.approx(2.0 * 37, rel=1e-4)  # the normalised Gaussian keeps the mass (far from the border)
    assert g[50, 100] == g.max() and g[50, 100] < 2.0
    assert g[50, 110] == 0.0  # beyond radius + Gaussian reach


def test_signed_maximum_keeps_negative_blobs_and_the_larger_magnitude():
    k = BlobKernel(radius_px=2, sigma_px=0.0, gauss_radius_px=0)
    m = render_tactile_map([[10, 10], [30, 10], [32, 10]], [[-0.5], [0.2], [-0.3]], image_size=(20, 40), kernel=k).full()[..., 0]
    assert m[10, 10] == pytest.approx(-0.5)  # a lone negative contact survives the maximum filter
    assert m[10, 28] == pytest.approx(0.2)  # only the positive contact reaches here
    assert m[10, 31] == pytest.approx(-0.3)  # both reach: the larger magnitude wins, with its sign
    assert m[10, 34] == pytest.approx(-0.3)
    tie = render_tactile_map([[10, 10], [12, 10]], [[-0.4], [0.4]], image_size=(20, 40), kernel=k).full()[..., 0]
    assert tie[10, 11] == pytest.approx(0.4)  # equal magnitudes: the positive value, as the reference's pos >= neg rule
    ref = render_tactile_map_reference([[10, 10], [12, 10]], [[-0.4], [0.4]], image_size=(20, 40), kernel=k)[..., 0]
    np.testing.assert_allclose(tie, ref, atol=1e-7)


def test_kernel_sizes_follow_metric_tolerance_at_depth():
    near = kernel_for_depth(tolerance_m=0.01, sigma_m=0.005, depth_m=0.5, focal_px=600.0)
    far = kernel_for_depth(tolerance_m=0.01, sigma_m=0.005, depth_m=1.0, focal_px=600.0)
    assert near.radius_px == 12 and far.radius_px == 6  # 1 cm is 12 px at 0.5 m and 6 px at 1 m with f = 600 px
    assert near.sigma_px == pytest.approx(6.0) and far.sigma_px == pytest.approx(3.0)
    assert near.gauss_radius_px == 18
    assert kernel_for_depth(tolerance_m=0.0, sigma_m=0.0, depth_m=1.0, focal_px=600.0, min_radius_px=2).radius_px == 2


def test_no_contact_and_bad_input():
    k = BlobKernel(radius_px=2, sigma_px=1.0, gauss_radius_px=3)
    empty = render_tactile_map(np.zeros((0, 2), int), np.zeros((0, 3)), image_size=(20, 30), kernel=k)
    assert empty.full().shape == (20, 30, 3) and not empty.full().any()
    with pytest.raises(PerceptionInputError, match="inside"):
        render_tactile_map([[30, 0]], [[1.0]], image_size=(20, 30), kernel=k)
    with pytest.raises(PerceptionInputError, match="NaN"):
        render_tactile_map([[3, 0]], [[np.nan]], image_size=(20, 30), kernel=k)
