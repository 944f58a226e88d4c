"""Shared synthetic scenes for the perception tests (analytic ray casting, no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from hal.geometry import look_at
from hal.types import DepthFrame
from perception.synthetic import Scene, box_on_table, cylinder_on_table, default_intrinsics, render_frame


def top_down_camera(height_m: float = 0.5) -> np.ndarray:
    """Camera straight above the world origin looking down; image x = world x, image y = world -y."""
    return look_at((0.0, 0.0, height_m), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0))


@pytest.fixture(scope="session")
def table_frame() -> DepthFrame:
    """A bare table 0.5 m below a downward-looking camera (depth 0.5 everywhere)."""
    return render_frame(Scene(objects=()), default_intrinsics(), top_down_camera(0.5))


@pytest.fixture(scope="session")
def box_scene() -> Scene:
    return Scene(objects=(box_on_table(0.0, 0.0, (0.06, 0.08, 0.10), yaw_rad=0.3),))


@pytest.fixture(scope="session")
def cylinder_scene() -> Scene:
    return Scene(objects=(cylinder_on_table(0.0, 0.0, 0.035, 0.12),))
