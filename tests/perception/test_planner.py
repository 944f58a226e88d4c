"""The antipodal pinch planner on synthetic depth of a box and a cylinder, checked against the analytic geometry."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.types import DepthFrame
from perception.errors import PerceptionInputError
from perception.gripper_model import box_surface_points, pinch_geometry
from perception.planner import (
    AntipodalPlanner,
    AntipodalPlannerConfig,
    GraspCandidate,
    GraspPlanner,
    create_planner,
    resolve_planner,
)
from perception.projection import project_points
from perception.synthetic import Box, Cylinder, Scene, default_camera_pose, default_intrinsics, render_frame

MU = 0.5
N_CANDIDATES = 60


@pytest.fixture(scope="module")
def planner() -> AntipodalPlanner:
    return AntipodalPlanner(AntipodalPlannerConfig(friction_coefficient=MU))


@pytest.fixture(scope="module")
def dense_gripper_points() -> np.ndarray:
    """Collision points 3 mm apart (the planner itself uses 8 mm): the independent check is finer than the planner."""
    return pinch_geometry(None, palm_spacing_m=0.003, finger_spacing_m=0.003).open_points_m


def _frame(scene: Scene, elevation_deg: float = 70.0, azimuth_deg: float = -90.0, holes: float = 0.0) -> DepthFrame:
    pose = default_camera_pose(distance_m=0.6, elevation_deg=elevation_deg, azimuth_deg=azimuth_deg)
    return render_frame(scene, default_intrinsics(), pose, hole_fraction=holes, seed=3)


def _box_local(box: Box, p: np.ndarray) -> np.ndarray:
    c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (np.atleast_2d(p) - np.asarray(box.center_m)) @ R


def _surface_distance_and_normal(obj: Box | Cylinder, p: np.ndarray) -> tuple[float, np.ndarray]:
    """Distance of p from the object's side walls and the true outward wall normal there (horizontal)."""
    if isinstance(obj, Cylinder):
        r = p[:2] - np.asarray(obj.center_m[:2])
        return abs(float(np.linalg.norm(r)) - obj.radius_m), np.array([*(r / np.linalg.norm(r)), 0.0])
    loc = _box_local(obj, p)[0]
    half = np.asarray(obj.size_m) / 2
    k = int(np.argmin(np.abs(np.abs(loc[:2]) - half[:2])))  # nearest side wall
    n_loc = np.zeros(3)
    n_loc[k] = np.sign(loc[k])
    c, s = math.cos(obj.yaw_rad), math.sin(obj.yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return abs(abs(loc[k]) - half[k]), R @ n_loc


# The planner checks the open gripper's surface points (6 mm apart) against the depth image with a 3 mm margin for depth noise,
# so an object edge can reach at most margin + spacing / 2 into a finger between the points: the analytic check allows that.
TOLERANCE_M = 0.003 + 0.003 + 0.001


def _inside(obj: Box | Cylinder, pts: np.ndarray, shrink: float = TOLERANCE_M) -> np.ndarray:
    """Points deeper than ``shrink`` inside the object."""
    if isinstance(obj, Cylinder):
        z0 = obj.center_m[2] - obj.height_m / 2
        r = np.linalg.norm(pts[:, :2] - np.asarray(obj.center_m[:2]), axis=1)
        return (r < obj.radius_m - shrink) & (pts[:, 2] > z0 + shrink) & (pts[:, 2] < z0 + obj.height_m - shrink)
    return np.all(np.abs(_box_local(obj, pts)) < np.asarray(obj.size_m) / 2 - shrink, axis=1)


SCENES = {
    "box": Scene(objects=(Box(center_m=(0.01, -0.02, 0.05), size_m=(0.06, 0.08, 0.10), yaw_rad=0.3),)),
    "cylinder": Scene(objects=(Cylinder(center_m=(0.0, 0.01, 0.06), radius_m=0.035, height_m=0.12),)),
    "long box": Scene(objects=(Box(center_m=(0.0, 0.0, 0.03), size_m=(0.05, 0.12, 0.06), yaw_rad=-0.7),)),
    "box with depth holes": Scene(objects=(Box(center_m=(0.01, -0.02, 0.05), size_m=(0.06, 0.08, 0.10), yaw_rad=0.3),)),
}


def _with_hole_on_top(frame: DepthFrame, obj: Box, size_px: int = 20) -> DepthFrame:
    """Random holes plus a size_px square hole in the middle of the box's top face (as shiny or dark patches give)."""
    top = np.array([obj.center_m[0], obj.center_m[1], obj.center_m[2] + obj.size_m[2] / 2])
    T_cw = np.linalg.inv(frame.T_world_camera)
    u, v = project_points((T_cw[:3, :3] @ top + T_cw[:3, 3])[None], frame.intrinsics).pixel[0]
    valid = frame.valid.copy()
    valid[v - size_px // 2 : v + size_px // 2, u - size_px // 2 : u + size_px // 2] = False
    return DepthFrame(depth_m=np.where(valid, frame.depth_m, 0.0).astype(np.float32), valid=valid, timestamp_s=0.0, seq=0,
                      intrinsics=frame.intrinsics, T_world_camera=frame.T_world_camera)


@pytest.mark.parametrize("name", list(SCENES))
def test_candidates_straddle_the_object_pass_the_friction_test_and_do_not_collide(name, planner, dense_gripper_points):
    scene = SCENES[name]
    obj = scene.objects[0]
    frame = _with_hole_on_top(_frame(scene, holes=0.03), obj) if "holes" in name else _frame(scene)
    cands = planner.plan(frame, n_candidates=N_CANDIDATES, seed=0)
    assert len(cands) == N_CANDIDATES
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True) and 0.0 <= scores[-1] and scores[0] <= 1.0
    centre = np.asarray(obj.center_m)
    top = obj.center_m[2] + (obj.size_m[2] if isinstance(obj, Box) else obj.height_m) / 2
    cone = math.atan(MU)
    for c in cands:
        axis = c.closing_axis_world
        # the contacts sit on opposite walls, the object's axis between them, at a height between the table and the top
        assert np.dot(centre - c.contact_bc_world, axis) > 0.005 and np.dot(c.contact_a_world - centre, axis) > 0.005
        for p in (c.contact_a_world, c.contact_bc_world):
            dist, _ = _surface_distance_and_normal(obj, p)
            assert dist < 0.004, (name, p, dist)
            assert 0.01 < p[2] < top
        assert c.width_m == pytest.approx(np.linalg.norm(c.contact_a_world - c.contact_bc_world), abs=1e-9)
        assert c.width_m <= planner.max_width_m
        # friction test against the TRUE wall normals (the planner estimated its own from the cloud): 3 degrees of slack
        _, n_bc = _surface_distance_and_normal(obj, c.contact_bc_world)
        _, n_a = _surface_distance_and_normal(obj, c.contact_a_world)
        assert math.acos(np.clip(np.dot(axis, -n_bc), -1, 1)) <= cone + math.radians(3)
        assert math.acos(np.clip(np.dot(-axis, -n_a), -1, 1)) <= cone + math.radians(3)
        # the wrist frame follows the convention: approach = wrist +y, closing axis = wrist x, right-handed
        T = c.T_world_wrist
        np.testing.assert_allclose(T[:3, 0], axis, atol=1e-9)
        np.testing.assert_allclose(T[:3, 1], c.approach_world, atol=1e-9)
        assert c.approach_world[2] < -0.5  # from top-down to angled, never from below
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
        # no collision of the open gripper with the object or the table, at the goal and on the way in
        for back in (0.0, 0.05, 0.10):
            pw = dense_gripper_points @ T[:3, :3].T + T[:3, 3] - back * c.approach_world
            assert not np.any(_inside(obj, pw)), (name, back, c.score)
            assert pw[:, 2].min() > scene.table_z_m
    # a box offers two grasp widths, along each side: both are found
    if name.startswith("box"):
        widths = np.array([c.width_m for c in cands])
        assert np.any(np.abs(widths - 0.06) < 0.005) and np.any(np.abs(widths - 0.08) < 0.006)
    if name == "cylinder":
        assert np.all(np.abs(np.array([c.width_m for c in cands]) - 0.07) < 0.006)


def test_collision_check_rejects_grasps_that_would_hit_a_neighbour(dense_gripper_points):
    """A box next to a tall, long wall 5 cm away along x, top-down grasps only: closing along x would put a finger (the open
    pads are ~19 cm apart) into the wall, so every grasp of the box closes along y; none collides with anything."""
    planner = AntipodalPlanner(AntipodalPlannerConfig(friction_coefficient=MU, max_tilt_rad=0.0))
    target = Box(center_m=(0.0, 0.0, 0.04), size_m=(0.04, 0.08, 0.08))
    wall = Box(center_m=(0.09, 0.0, 0.10), size_m=(0.04, 0.30, 0.20))
    scene = Scene(objects=(target, wall))
    cands = planner.plan(_frame(scene, elevation_deg=85.0), n_candidates=200, seed=1)
    on_target = [c for c in cands if np.all(np.abs(c.grasp_center_world[:2]) < [0.02, 0.04])]  # most grasps are on the wall
    assert len(on_target) >= 3
    for c in on_target:
        assert abs(c.closing_axis_world[0]) < 0.5, c.closing_axis_world
    for c in cands[::4]:
        for back in (0.0, 0.10):
            pw = dense_gripper_points @ c.T_world_wrist[:3, :3].T + c.T_world_wrist[:3, 3] - back * c.approach_world
            assert not any(np.any(_inside(o, pw)) for o in scene.objects)


def test_deterministic_for_a_seed(planner):
    frame = _frame(SCENES["box"])
    a = planner.plan(frame, n_candidates=20, seed=7)
    b = planner.plan(frame, n_candidates=20, seed=7)
    c = planner.plan(frame, n_candidates=20, seed=8)
    assert [x.to_dict() for x in a] == [x.to_dict() for x in b]
    assert [x.to_dict() for x in a] != [x.to_dict() for x in c]


def test_bad_frames_give_one_clear_error(planner):
    frame = _frame(SCENES["box"])
    empty = DepthFrame(depth_m=np.zeros_like(frame.depth_m), valid=np.zeros_like(frame.valid), timestamp_s=0.0, seq=0,
                       intrinsics=frame.intrinsics, T_world_camera=frame.T_world_camera)
    with pytest.raises(PerceptionInputError, match="no valid pixel"):
        planner.plan(empty, n_candidates=5, seed=0)
    bad = DepthFrame(depth_m=frame.depth_m, valid=frame.valid, timestamp_s=0.0, seq=0, intrinsics=frame.intrinsics,
                     T_world_camera=np.eye(4))
    object.__setattr__(bad, "T_world_camera", np.full((4, 4), np.nan))
    with pytest.raises(ConfigError, match="T_world_camera"):
        planner.plan(bad, n_candidates=5, seed=0)


def test_empty_table_and_zero_candidates(planner):
    frame = _frame(Scene(objects=()))
    assert planner.plan(frame, n_candidates=10, seed=0) == []
    assert planner.plan(_frame(SCENES["box"]), n_candidates=0, seed=0) == []
    with pytest.raises(ConfigError, match="n_candidates"):
        planner.plan(frame, n_candidates=-1, seed=0)


def test_table_height_is_estimated_or_given():
    scene = Scene(objects=SCENES["cylinder"].objects, table_z_m=0.0)
    frame = _frame(scene)
    est = AntipodalPlanner().scene_model(frame)
    assert est is not None and abs(est.table_z_m) < 0.002
    given = AntipodalPlanner(AntipodalPlannerConfig(table_z_m=0.0)).scene_model(frame)
    assert given is not None and given.table_z_m == 0.0
    assert len(given.radii_m) == 2 and given.radii_m[1] == pytest.approx(0.035, abs=0.004)


def test_candidate_round_trip_and_validation(planner):
    c = planner.plan(_frame(SCENES["cylinder"]), n_candidates=1, seed=0)[0]
    back = GraspCandidate.from_dict(c.to_dict())
    assert back.to_dict() == c.to_dict()
    assert set(c.quality) == {"friction", "centering", "width", "approach"}
    with pytest.raises(ConfigError, match="score"):
        GraspCandidate(T_world_wrist=np.eye(4), score=1.5, width_m=0.05, contact_a_world=[0, 0, 0], contact_bc_world=[0, 0, 0],
                       approach_world=[0, 1, 0], closing_axis_world=[1, 0, 0])
    with pytest.raises(ConfigError, match="T_world_wrist"):
        GraspCandidate(T_world_wrist=np.full((4, 4), np.nan), score=0.5, width_m=0.05, contact_a_world=[0, 0, 0],
                       contact_bc_world=[0, 0, 0], approach_world=[0, 1, 0], closing_axis_world=[1, 0, 0])


@dataclass(frozen=True, kw_only=True)
class FixedPlannerConfig:
    height_m: float = 0.3


class FixedPlanner(GraspPlanner):
    """A user's own planner, plugged in by config as 'tests.perception.test_planner:FixedPlanner'."""

    config_class = FixedPlannerConfig
    name = "fixed"

    def plan(self, frame: DepthFrame, *, n_candidates: int, seed: int) -> list[GraspCandidate]:
        T = np.eye(4)
        T[2, 3] = self.config.height_m
        return [GraspCandidate(T_world_wrist=T, score=0.5, width_m=0.0, contact_a_world=[0, 0, 0], contact_bc_world=[0, 0, 0],
                               approach_world=[0, 1, 0], closing_axis_world=[1, 0, 0], planner=self.name)][:n_candidates]


def test_planners_are_chosen_by_config():
    p = create_planner({"type": "antipodal", "friction_coefficient": 0.4, "max_tilt_rad": 0.2})
    assert isinstance(p, AntipodalPlanner) and p.config.friction_coefficient == 0.4
    assert p.config.to_dict()["type"] == "antipodal"
    assert create_planner(p.config.to_dict()).config == p.config
    own = create_planner({"type": "tests.perception.test_planner:FixedPlanner", "height_m": 0.25})
    assert isinstance(own, FixedPlanner) and own.plan(_frame(Scene()), n_candidates=1, seed=0)[0].T_world_wrist[2, 3] == 0.25
    with pytest.raises(ConfigError, match="unknown planner"):
        create_planner({"type": "gpd"})
    with pytest.raises(ConfigError, match="did you mean"):
        create_planner({"type": "antipodal", "friction_coeficient": 0.4})
    with pytest.raises(ConfigError, match="is required"):
        create_planner({"friction_coefficient": 0.4})
    with pytest.raises(ConfigError, match="not a GraspPlanner"):
        resolve_planner("perception.planner:GraspCandidate")
    with pytest.raises(ConfigError, match="friction_coefficient"):
        AntipodalPlannerConfig(friction_coefficient=-1.0)


def test_box_surface_points_cover_the_faces():
    pts = box_surface_points(np.array([0.02, 0.01, 0.04]), 0.005)
    half = np.array([0.01, 0.005, 0.02])
    assert np.all(np.abs(pts) <= half + 1e-12)
    on_face = np.any(np.isclose(np.abs(pts), half), axis=1)
    assert on_face.all()
    assert len(pts) > 50
