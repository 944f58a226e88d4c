import numpy as np
import pytest

from perception.errors import PerceptionInputError
from perception.inpaint import fill_holes, inpaint_depth


def test_fill_holes_recovers_a_plane_and_counts():
    yy, xx = np.mgrid[0:60, 0:80].astype(np.float32)
    plane = (0.5 + 0.001 * xx).astype(np.float32)
    known = np.ones_like(plane, dtype=bool)
    known[20:30, 30:45] = False  # a 10 x 15 hole
    known[0:3, 0:3] = False  # a hole at the corner
    filled, n = fill_holes(np.where(known, plane, 0.0).astype(np.float32), known)
    assert n == 150 + 9
    assert np.all(filled > 0)
    np.testing.assert_allclose(filled[known], plane[known])
    # neighbour averaging of a linear ramp stays within the ramp's range over the hole
    assert np.abs(filled[20:30, 30:45] - plane[20:30, 30:45]).max() < 0.01


def test_fill_holes_refuses_an_image_without_valid_pixels():
    with pytest.raises(PerceptionInputError, match="no valid pixel"):
        fill_holes(np.zeros((5, 5), np.float32), np.zeros((5, 5), bool))


def test_inpaint_depth_changes_only_invalid_pixels():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.4, 0.6, (48, 64)).astype(np.float32)
    valid = rng.random((48, 64)) > 0.1
    out, n = inpaint_depth(np.where(valid, depth, 0.0).astype(np.float32), valid, rescale_factor=0.5)
    assert n == int((~valid).sum())
    np.testing.assert_array_equal(out[valid], depth[valid])
    assert out[~valid].min() >= 0.4 and out[~valid].max() <= 0.6
