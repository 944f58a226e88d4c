import cv2
import numpy as np
import pytest

from hal.errors import ConfigError
from hal.types import CameraIntrinsics
from perception.errors import PerceptionInputError
from perception.projection import backproject, project_points
from perception.synthetic import default_intrinsics


def _intr(dist=()):
    K = np.array([[612.0, 0.0, 318.5], [0.0, 608.0, 241.25], [0.0, 0.0, 1.0]])
    return CameraIntrinsics(width=640, height=480, K=K, dist=np.asarray(dist, dtype=np.float64))


@pytest.mark.parametrize(
    "dist",
    [
        (),
        (0.08, -0.2, 0.001, -0.002),
        (0.1, -0.25, 0.0015, 0.001, 0.08),
        (0.1, -0.25, 0.0015, 0.001, 0.08, 0.02, -0.01, 0.005),
        (0.1, -0.25, 0.0015, 0.001, 0.08, 0.02, -0.01, 0.005, 0.001, -0.002, 0.0015, 0.0005),
    ],
)
def test_matches_cv2_project_points(dist):
    rng = np.random.default_rng(3)
    P = np.column_stack([rng.uniform(-0.25, 0.25, 200), rng.uniform(-0.2, 0.2, 200), rng.uniform(0.3, 1.2, 200)])
    intr = _intr(dist)
    ours = project_points(P, intr)
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), intr.K, np.asarray(dist, dtype=np.float64))
    np.testing.assert_allclose(ours.uv, ref.reshape(-1, 2), atol=1e-6)


def test_known_point_lands_on_expected_pixel():
    intr = default_intrinsics()  # fx = fy = 600, cx = 320, cy = 240
    # 0.1 m right and 0.05 m down at 0.5 m: u = 320 + 600 * 0.2 = 440, v = 240 + 600 * 0.1 = 300
    proj = project_points([[0.1, 0.05, 0.5]], intr)
    np.testing.assert_allclose(proj.uv[0], [440.0, 300.0])
    assert proj.pixel[0].tolist() == [440, 300]
    assert proj.in_image[0]
    # pixel centres are integers: 0.49 px off still rounds to the same pixel, 0.51 to the next
    p = project_points([[0.1 + 0.49 / 1200, 0.05, 0.5], [0.1 + 0.51 / 1200, 0.05, 0.5]], intr)
    assert p.pixel[:, 0].tolist() == [440, 441]


def test_behind_and_outside_are_dropped_and_counted():
    intr = default_intrinsics()
    P = [[0.0, 0.0, 0.5], [0.0, 0.0, -0.5], [0.0, 0.0, 0.0], [2.0, 0.0, 0.5], [0.0, -2.0, 0.5], [-0.2666, 0.0, 0.5]]
    proj = project_points(P, intr)
    assert proj.in_image.tolist() == [True, False, False, False, False, True]
    assert proj.n_behind == 2
    assert proj.n_outside == 2
    assert proj.n_in_image == 2
    assert np.all(np.isnan(proj.uv[1]))


def test_bad_points_and_distortion():
    intr = default_intrinsics()
    with pytest.raises(PerceptionInputError, match="NaN"):
        project_points([[0.0, np.nan, 0.5]], intr)
    with pytest.raises(PerceptionInputError, match=r"\(N, 3\)"):
        project_points(np.zeros((4, 2)), intr)
    with pytest.raises(ConfigError, match="distortion"):
        project_points([[0.0, 0.0, 0.5]], _intr(dist=(0.1, 0.2, 0.0)))


def test_backproject_inverts_projection():
    intr = default_intrinsics()
    depth = np.full((480, 640), 0.7, dtype=np.float32)
    pts = backproject(depth, intr)
    proj = project_points(pts.reshape(-1, 3)[::997], intr)
    v, u = np.divmod(np.arange(480 * 640)[::997], 640)
    np.testing.assert_allclose(proj.uv, np.stack([u, v], axis=1), atol=1e-6)
