"""The pinch planner on synthetic depth: solid walls, a thin-walled tube (a rim with a finger inside), a cap drawn by a task
map, distinct candidates, rejection counts, determinism, and the interface every planner shares (task_map keyword)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.types import DepthFrame
from perception.gripper_model import pinch_geometry
from perception.planner import (
    DEFAULT_PLANNER,
    PLANNERS,
    AntipodalPlanner,
    GraspCandidate,
    PinchPlanner,
    PinchPlannerConfig,
    create_planner,
)
from perception.projection import backproject
from perception.synthetic import Box, Cylinder, Scene, default_camera_pose, default_intrinsics, render_frame

MU = 0.5


@pytest.fixture(scope="module")
def planner() -> PinchPlanner:
    return PinchPlanner(PinchPlannerConfig(friction_coefficient=MU))


@pytest.fixture(scope="module")
def dense_gripper_points() -> np.ndarray:
    return pinch_geometry(None, palm_spacing_m=0.003, finger_spacing_m=0.003).open_points_m


def _frame(scene: Scene, elevation_deg: float = 70.0) -> DepthFrame:
    pose = default_camera_pose(distance_m=0.6, elevation_deg=elevation_deg, azimuth_deg=-90.0)
    return render_frame(scene, default_intrinsics(), pose, seed=3)


def _box_sdf(box: Box, p: np.ndarray) -> np.ndarray:
    c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    q = np.abs((np.atleast_2d(p) - np.asarray(box.center_m)) @ R) - np.asarray(box.size_m) / 2
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _cyl_sdf(cyl: Cylinder, p: np.ndarray) -> np.ndarray:
    p = np.atleast_2d(p) - np.asarray(cyl.center_m)
    d = np.stack([np.linalg.norm(p[:, :2], axis=1) - cyl.radius_m, np.abs(p[:, 2]) - cyl.height_m / 2], axis=1)
    return np.minimum(d.max(axis=1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=1)


def _sdf(obj: Box | Cylinder, p: np.ndarray) -> np.ndarray:
    return _box_sdf(obj, p) if isinstance(obj, Box) else _cyl_sdf(obj, p)


# a square tube: 5 mm walls, 17 cm across, 6.5 cm tall (a big bowl's wall without the curve: the executor approaches with the
# fingers fully open, 19 cm apart, so the finger inside needs that room); the antipodal planner's level march sees each wall
# as a sliver narrower than its minimum width and the whole tube as too wide to pinch
TUBE = tuple(
    Box(center_m=(c[0], c[1], 0.0325), size_m=(s[0], s[1], 0.065))
    for c, s in (((0.0825, 0.0), (0.005, 0.17)), ((-0.0825, 0.0), (0.005, 0.17)),
                 ((0.0, 0.0825), (0.16, 0.005)), ((0.0, -0.0825), (0.16, 0.005)))
)


def test_thin_walls_are_pinched_with_a_finger_inside(planner, dense_gripper_points):
    scene = Scene(objects=TUBE)
    frame = _frame(scene, elevation_deg=75.0)
    cands = planner.plan(frame, n_candidates=16, seed=0)
    assert len(cands) >= 12, planner.last_rejections
    thin = [c for c in cands if c.width_m < 0.015]
    assert len(thin) >= 4  # rim pinches, not only grasps across the whole tube
    for c in cands:
        walls = np.array([_sdf(w, c.grasp_center_world)[0] for w in TUBE])
        if c.width_m < 0.015:
            assert walls.min() < 0.001, walls  # the grasp centre lies in a wall: the pads straddle it
        for p in (c.contact_a_world, c.contact_bc_world):
            assert min(_sdf(w, p)[0] for w in TUBE) > -0.003  # contacts on a surface, not deep in a wall
        for back in (0.0, 0.05, 0.10):  # the open gripper hits no wall, inside or outside the tube, nor the table
            pw = dense_gripper_points @ c.T_world_wrist[:3, :3].T + c.T_world_wrist[:3, 3] - back * c.approach_world
            assert min(float(_sdf(w, pw).min()) for w in TUBE) > -0.007
            assert pw[:, 2].min() > 0.0
    assert len(AntipodalPlanner().plan(frame, n_candidates=16, seed=0)) < len(cands)


def test_solid_objects_give_distinct_friction_grasps(planner):
    box = Box(center_m=(0.01, -0.02, 0.05), size_m=(0.06, 0.08, 0.10), yaw_rad=0.3)
    cyl = Cylinder(center_m=(0.0, 0.01, 0.06), radius_m=0.035, height_m=0.12)
    cone = math.atan(MU)
    for obj in (box, cyl):
        cands = planner.plan(_frame(Scene(objects=(obj,))), n_candidates=16, seed=1)
        assert len(cands) == 16
        scores = [c.score for c in cands]
        assert scores == sorted(scores, reverse=True)
        for c in cands:
            for p in (c.contact_a_world, c.contact_bc_world):
                assert abs(_sdf(obj, p)[0]) < 0.005
            # the closing axis inside the friction cone of the true normal at the seen (B/C) contact (numeric gradient)
            e = np.eye(3) * 1e-4
            n = np.array([(_sdf(obj, c.contact_bc_world + e[k]) - _sdf(obj, c.contact_bc_world - e[k]))[0] for k in range(3)])
            n /= np.linalg.norm(n)
            assert math.acos(np.clip(np.dot(c.closing_axis_world, -n), -1, 1)) <= cone + math.radians(8)
            assert c.approach_world[2] < -0.5 and np.linalg.det(c.T_world_wrist[:3, :3]) == pytest.approx(1.0)
        # distinct: no two candidates share both the centre (1 cm) and the closing axis (0.4 rad)
        for i in range(len(cands)):
            for j in range(i):
                near = np.linalg.norm(cands[i].grasp_center_world - cands[j].grasp_center_world) < 0.01
                same = cands[i].closing_axis_world @ cands[j].closing_axis_world > math.cos(0.4)
                assert not (near and same)


def _cap_scene_and_map() -> tuple[DepthFrame, np.ndarray]:
    body = Cylinder(center_m=(0.0, 0.0, 0.06), radius_m=0.035, height_m=0.12)
    cap = Cylinder(center_m=(0.0, 0.0, 0.135), radius_m=0.016, height_m=0.03)
    frame = _frame(Scene(objects=(body, cap)))
    return frame, _map_above(frame, 0.122)  # the cap's pixels: what `open` may take


def _map_above(frame: DepthFrame, z_m: float) -> np.ndarray:
    """1 on the seen pixels higher than ``z_m`` above the table (a top part), 0 elsewhere."""
    pts = backproject(frame.depth_m, frame.intrinsics)
    T = frame.T_world_camera
    z = np.einsum("j,hwj->hw", T[2, :3], pts) + T[2, 3]
    return ((z > z_m) & frame.valid).astype(np.float32)


def test_a_task_map_draws_the_grasps_to_its_regions(planner):
    frame, task_map = _cap_scene_and_map()

    def on_cap(cs: list[GraspCandidate]) -> int:
        return sum(bool(c.contact_a_world[2] > 0.121 and c.contact_bc_world[2] > 0.121) for c in cs)

    blind = planner.plan(frame, n_candidates=16, seed=2)
    drawn = planner.plan(frame, n_candidates=16, seed=2, task_map=task_map)
    assert on_cap(drawn) >= 6 and on_cap(drawn) > on_cap(blind), (on_cap(drawn), on_cap(blind))
    assert planner.plan(frame, n_candidates=16, seed=2, task_map=None)[0].to_dict() == blind[0].to_dict()  # None: task-blind
    with pytest.raises(ConfigError, match="task_map"):
        planner.plan(frame, n_candidates=4, seed=0, task_map=task_map[:10])
    with pytest.raises(ConfigError, match="task_map"):
        planner.plan(frame, n_candidates=4, seed=0, task_map=task_map * 2.0)


def test_rejections_are_counted_and_plans_are_deterministic(planner):
    frame, _ = _cap_scene_and_map()
    a = planner.plan(frame, n_candidates=40, seed=5)
    rej = dict(planner.last_rejections)
    assert {"width", "friction", "table", "collision", "reach", "top"} <= set(rej)
    assert sum(rej.values()) > 0 and all(isinstance(v, int) and v >= 0 for v in rej.values())
    b = planner.plan(frame, n_candidates=40, seed=5)
    assert [x.to_dict() for x in a] == [x.to_dict() for x in b] and planner.last_rejections == rej
    assert [x.to_dict() for x in a] != [x.to_dict() for x in planner.plan(frame, n_candidates=40, seed=6)]
    assert planner.plan(_frame(Scene(objects=())), n_candidates=5, seed=0) == []
    assert planner.last_rejections["no_object"] == 1


def test_every_planner_takes_the_task_map_keyword_and_the_registry_knows_both():
    frame, task_map = _cap_scene_and_map()
    old = AntipodalPlanner()
    assert [c.to_dict() for c in old.plan(frame, n_candidates=8, seed=1, task_map=task_map)] == \
        [c.to_dict() for c in old.plan(frame, n_candidates=8, seed=1)]
    assert sum(old.last_rejections.values()) > 0
    assert DEFAULT_PLANNER == "pinch" and {"pinch", "antipodal"} <= set(PLANNERS)
    p = create_planner({"type": "pinch", "separation_m": 0.02})
    assert isinstance(p, PinchPlanner) and p.config.separation_m == 0.02
    assert create_planner(p.config.to_dict()).config == p.config
    with pytest.raises(ConfigError, match="cloud_fraction"):
        PinchPlannerConfig(cloud_fraction=1.5)


def test_the_task_footprint_reads_what_the_fingers_touch_and_backs_off_onto_a_can_top():
    # a can: an 8 mm top, 1 mm narrower than the body under it; `open` may take the top only. Two contact points on the top
    # are not enough: the tilted 2 cm pad (or the medial phalanx) also reaches the body. With the footprint the planner reads
    # the map over the fingers, and moves a grasp seeded on the top back along its approach until they leave the body: the
    # top taken with the fingertips. (Whether that holds and suits the task in physics is the closed-loop benchmarks' to
    # show: docs/benchmarks.md.)
    body = Cylinder(center_m=(0.0, 0.0, 0.046), radius_m=0.035, height_m=0.092)
    top = Cylinder(center_m=(0.0, 0.0, 0.096), radius_m=0.034, height_m=0.008)
    frame = _frame(Scene(objects=(body, top)))
    task_map = _map_above(frame, 0.0925)
    from policy.selection import task_scores

    def plans(**overrides: object) -> list[GraspCandidate]:
        planner = PinchPlanner(PinchPlannerConfig(friction_coefficient=MU, **overrides))  # type: ignore[arg-type]
        return [c for seed in (4, 5, 6) for c in planner.plan(frame, n_candidates=16, seed=seed, task_map=task_map)]

    fp, no_backoff, old = plans(), plans(task_backoff_m=()), plans(task_footprint=False)
    assert fp and all(0.0 <= c.quality["task"] <= 1.0 for c in fp) and all("task" not in c.quality for c in old)
    # the footprint disagrees with the two contacts: grasps whose contacts read compatible and whose fingers do not
    stripped = [GraspCandidate.from_dict({**c.to_dict(), "quality": {}}) for c in fp]
    at_contacts = task_scores(stripped, frame, task_map)
    assert sum(a >= 0.99 and c.quality["task"] < 0.9 for a, c in zip(at_contacts, fp, strict=True)) >= 3
    # backing off turns grasps whose fingers reached the body into grasps on the top alone
    n_compatible = [sum(t >= 0.99 for t in task_scores(cs, frame, task_map)) for cs in (fp, no_backoff)]
    assert n_compatible[0] >= n_compatible[1] + 5, n_compatible
    # the ranking reads the planner's footprint value where there is one; without a map there is none
    fp = PinchPlanner(PinchPlannerConfig(friction_coefficient=MU)).plan(frame, n_candidates=16, seed=4, task_map=task_map)
    np.testing.assert_allclose(task_scores(fp, frame, task_map), [c.quality["task"] for c in fp])
    assert all("task" not in c.quality for c in PinchPlanner(PinchPlannerConfig(friction_coefficient=MU)).plan(
        frame, n_candidates=4, seed=4))
    with pytest.raises(ConfigError, match="footprint_min_points"):
        PinchPlannerConfig(footprint_min_points=0)


def _reference_collision_free(planner: AntipodalPlanner, scene, frame: DepthFrame, T: np.ndarray,
                              count: np.ndarray) -> tuple[np.ndarray, dict[str, int]]:
    """The collision test the planner's fast one must agree with: every sweep corner at every reached count, every open
    point in every pose and back-off (what the planner did before the box bounds)."""
    cfg, geo = planner.config, planner.geometry
    m = len(T)
    rej = {"table": 0, "collision": 0}
    table_min = scene.table_z_m + cfg.table_clearance_m
    upto = np.searchsorted(geo.counts, count, side="right")
    R, o = T[:, :3, :3], T[:, :3, 3]
    zs = np.einsum("mj,skj->msk", R[:, 2, :], geo.sweep_corners_m).min(axis=2) + o[:, 2:3]
    reach = np.arange(len(geo.counts))[None, :] < np.maximum(upto, 1)[:, None]
    ok = ~np.any(reach & (zs < table_min), axis=1)
    for back in cfg.approach_check_m:
        ok &= np.einsum("mj,kj->mk", R[:, 2, :], geo.open_corners_m).min(axis=1) + o[:, 2] - back * R[:, 2, 1] >= table_min
    rej["table"] = m - int(ok.sum())
    T_cw = np.linalg.inv(frame.T_world_camera)
    K = np.diag([0.5, 0.5, 1.0]) @ frame.intrinsics.K + np.array([[0.0, 0.0, 0.25], [0.0, 0.0, 0.25], [0.0, 0.0, 0.0]])
    h, w = scene.depth_lookup.shape
    depth = scene.depth_lookup.reshape(-1)
    pts = geo.open_points_m.astype(np.float32)
    for back in cfg.approach_check_m:
        idx = np.flatnonzero(ok)
        M = np.einsum("ij,jk,mkl->mil", K, T_cw[:3, :3], T[idx, :3, :3])
        t = np.einsum("ij,mj->mi", K, (T[idx, :3, 3] - back * T[idx, :3, 1]) @ T_cw[:3, :3].T + T_cw[:3, 3]).astype(np.float32)
        hom = np.einsum("kj,mij->kim", pts, M.astype(np.float32)) + t.T[None]
        z = hom[:, 2]
        u, v = hom[:, 0] / np.maximum(z, 1e-3), hom[:, 1] / np.maximum(z, 1e-3)
        inimg = (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        obs = depth[np.clip(v.astype(np.int32) * w + u.astype(np.int32), 0, h * w - 1)]
        bad = np.any(inimg & (z > obs + cfg.collision_margin_m), axis=0)
        rej["collision"] += int(bad.sum())
        ok[idx[bad]] = False
    return ok, rej


def test_the_fast_collision_test_gives_the_full_tests_verdict_on_random_poses(planner):
    # the planner clears whole boxes by a bound (their corners' image footprint in front of the nearest observed surface)
    # and tests the closing sweep's likely-lowest corners first: the verdict must be the point-by-point one's
    from perception.antipodal import _boxes_clear, _points_occluded

    box = Box(center_m=(0.01, -0.02, 0.05), size_m=(0.06, 0.08, 0.10), yaw_rad=0.3)
    cyl = Cylinder(center_m=(0.09, 0.05, 0.04), radius_m=0.03, height_m=0.08)
    frame = _frame(Scene(objects=(box, cyl)))
    scene = planner.scene_model(frame)
    rng = np.random.default_rng(0)
    batch = planner._sample(scene, rng, 600)
    T, count = batch["T"].copy(), batch["count"].copy()
    n = len(T)
    # perturbed poses too: rotated up to 0.6 rad about a random axis, moved up to 4 cm, any touching count
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = rng.uniform(0.0, 0.6, n)
    Kx = np.zeros((n, 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    Kx -= Kx.transpose(0, 2, 1)
    Rp = np.eye(3) + np.sin(ang)[:, None, None] * Kx + (1 - np.cos(ang))[:, None, None] * (Kx @ Kx)
    T2 = T.copy()
    T2[:, :3, :3] = Rp @ T[:, :3, :3]
    T2[:, :3, 3] += rng.uniform(-0.04, 0.04, (n, 3))
    T, count = np.concatenate([T, T2]), np.concatenate([count, rng.uniform(0.0, 140.0, n)])
    planner.last_rejections = planner._new_rejections()
    fast = planner._collision_free(scene, frame, T, count)
    ref, rej = _reference_collision_free(planner, scene, frame, T, count)
    np.testing.assert_array_equal(fast, ref)
    assert {k: planner.last_rejections[k] for k in rej} == rej
    assert 0.1 < fast.mean() < 0.9 and rej["table"] > 0 and rej["collision"] > 0  # both verdicts, both tests, exercised
    # the box bound itself: no point of a box it clears is behind the observed surface
    T_cw = np.linalg.inv(frame.T_world_camera)
    K = np.diag([0.5, 0.5, 1.0]) @ frame.intrinsics.K + np.array([[0.0, 0.0, 0.25], [0.0, 0.0, 0.25], [0.0, 0.0, 0.0]])
    M = np.matmul(K @ T_cw[:3, :3], T[:, :3, :3])
    t = ((T[:, :3, 3] @ T_cw[:3, :3].T + T_cw[:3, 3]) @ K.T).astype(np.float32)
    boxes = planner._boxes
    margin = planner.config.collision_margin_m
    clear, in_image = _boxes_clear(boxes.corners, M, t, scene.depth_min_levels, margin)
    depth = scene.depth_lookup.reshape(-1)
    assert 0.3 < clear.mean() < 1.0
    assert 0.3 < in_image.mean() < 1.0
    for b, pts in enumerate(boxes.points):
        sub = np.flatnonzero(clear[b])
        assert not _points_occluded(pts, M[sub], t[sub], depth, scene.depth_lookup.shape, margin).any()
        # the bounds tests skipped where the bound puts every point in the image: the same verdicts
        sub = np.flatnonzero(in_image[b])
        np.testing.assert_array_equal(
            _points_occluded(pts, M[sub], t[sub], depth, scene.depth_lookup.shape, margin, in_image=True),
            _points_occluded(pts, M[sub], t[sub], depth, scene.depth_lookup.shape, margin))


def test_the_depth_minimum_levels_hold_each_windows_minimum():
    from perception.antipodal import _min_levels

    img = np.random.default_rng(1).uniform(0.3, 1.0, (37, 53)).astype(np.float32)
    levels = _min_levels(img)
    assert len(levels) == 6  # windows up to 32 px: four of them cover any rectangle of the image
    for k in range(len(levels)):
        s = 1 << k
        for v, u in ((0, 0), (5, 17), (36, 52), (30, 40), (20, 50)):
            assert levels[k, v, u] == img[v: v + s, u: u + s].min()


def test_pads_that_straddle_a_thin_object_are_refused_and_counted():
    # in pinch mode B and C's pads sit 17-45 mm either side of the wrist's centre line: a 24 mm rod passes between them
    # (A alone pushes it over), a 60 mm cylinder meets both
    thin = Cylinder(center_m=(0.0, 0.0, 0.06), radius_m=0.012, height_m=0.12)
    wide = Cylinder(center_m=(0.0, 0.0, 0.06), radius_m=0.03, height_m=0.12)
    off = PinchPlanner(PinchPlannerConfig(friction_coefficient=MU, pad_check="off"))
    both = PinchPlanner(PinchPlannerConfig(friction_coefficient=MU, pad_check="both"))
    frame = _frame(Scene(objects=(thin,)))
    unchecked = off.plan(frame, n_candidates=16, seed=4)
    assert len(unchecked) >= 3 and off.last_rejections["pads"] == 0
    scene = off.scene_model(frame)
    met = off.pads_meet(scene, frame, np.stack([c.T_world_wrist for c in unchecked]), np.array([c.width_m for c in unchecked]))
    assert met[:, 0].all() and not (met[:, 1] & met[:, 2]).any(), met  # A meets the rod; B and C never both
    # the true rod agrees: no point of B's or C's distal volume, swept to the centre line, is inside it
    geo = off.geometry
    finger = geo.finger_of_points(per_axis=3, distal_only=True)
    for c in unchecked:
        pts = geo.finger_points_at(np.array([c.width_m]), per_axis=3, distal_only=True)[0][0]
        for f in np.linspace(0.0, 0.5 * c.width_m, 5):
            p = pts.copy()
            p[finger > 0, 0] += f
            world = p @ c.T_world_wrist[:3, :3].T + c.T_world_wrist[:3, 3]
            in_b = _cyl_sdf(thin, world[finger == 1]) < 0
            in_c = _cyl_sdf(thin, world[finger == 2]) < 0
            assert not (in_b.any() and in_c.any())
    checked = both.plan(frame, n_candidates=16, seed=4)
    assert checked == [] and both.last_rejections["pads"] > 0  # no pinch of this gripper holds the rod upright
    frame = _frame(Scene(objects=(wide,)))
    assert len(both.plan(frame, n_candidates=16, seed=4)) == 16
    with pytest.raises(ConfigError, match="pad_check"):
        PinchPlannerConfig(pad_check="two")


def _tube(height_m: float) -> tuple[Box, ...]:
    """A square tube 17 cm across with 5 mm walls (a wide bowl's wall without the curve), ``height_m`` tall."""
    return tuple(
        Box(center_m=(c[0], c[1], height_m / 2), size_m=(s[0], s[1], height_m))
        for c, s in (((0.0825, 0.0), (0.005, 0.17)), ((-0.0825, 0.0), (0.005, 0.17)),
                     ((0.0, 0.0825), (0.16, 0.005)), ((0.0, -0.0825), (0.16, 0.005)))
    )


def test_a_low_rim_short_of_candidates_gets_a_top_band_round_straight_down(dense_gripper_points):
    # 44 mm tall: the closing fingertips sweep 3 cm below the pads, so only a pinch near the rim, straight down, clears the
    # table; the ordinary rounds find few of those
    tube = _tube(0.044)
    frame = _frame(Scene(objects=tube), elevation_deg=75.0)
    without = PinchPlanner(PinchPlannerConfig(friction_coefficient=MU, top_band_below=0)).plan(frame, n_candidates=16, seed=0)
    planner = PinchPlanner(PinchPlannerConfig(friction_coefficient=MU))
    cands = planner.plan(frame, n_candidates=16, seed=0)
    assert len(without) < 8 <= len(cands), planner.last_rejections
    added = [c for c in cands if not any(np.allclose(c.T_world_wrist, w.T_world_wrist) for w in without)]
    assert len(added) >= len(cands) - len(without)
    for c in added:
        assert c.approach_world[2] == pytest.approx(-1.0, abs=1e-6)  # straight down, the closing axis horizontal
        assert abs(c.closing_axis_world[2]) < 1e-6
        for p in (c.contact_a_world, c.contact_bc_world):
            assert 0.044 - 0.012 < p[2] < 0.044  # in the top band, below the rim's edge
        assert min(_sdf(w, c.grasp_center_world)[0] for w in tube) < 0.001  # the pads straddle a wall
        for back in (0.0, 0.05, 0.10):  # the open gripper hits no wall, nor the table
            pw = dense_gripper_points @ c.T_world_wrist[:3, :3].T + c.T_world_wrist[:3, 3] - back * c.approach_world
            assert min(float(_sdf(w, pw).min()) for w in tube) > -0.007
            assert pw[:, 2].min() > 0.0


def test_the_top_band_round_leaves_a_full_plan_as_it_was():
    box = Box(center_m=(0.01, -0.02, 0.05), size_m=(0.06, 0.08, 0.10), yaw_rad=0.3)
    frame = _frame(Scene(objects=(box,)))
    plans = [PinchPlanner(PinchPlannerConfig(friction_coefficient=MU, top_band_below=k)).plan(frame, n_candidates=16, seed=1)
             for k in (0, 8, 16)]
    assert len(plans[0]) == 16
    for other in plans[1:]:
        assert [c.T_world_wrist.tolist() for c in other] == [c.T_world_wrist.tolist() for c in plans[0]]
    with pytest.raises(ConfigError, match="top_band_depth_m"):
        PinchPlannerConfig(top_band_depth_m=(0.01, 0.005))


def test_the_top_band_round_draws_from_the_whole_scene_when_the_tasks_regions_gave_too_few():
    # the task map marks only the lowest 2.5 cm of the tube's walls (as `pour` marks a bowl's body): the rounds spend most of
    # their seeds there, where every pinch sweeps its fingertips into the table; the top-band round seeds the whole scene
    tube = _tube(0.044)
    frame = _frame(Scene(objects=tube), elevation_deg=75.0)
    low = _map_above(frame, 0.005) * (1.0 - _map_above(frame, 0.025))
    cfg = {"friction_coefficient": MU}
    without = PinchPlanner(PinchPlannerConfig(**cfg, top_band_below=0)).plan(frame, n_candidates=16, seed=0, task_map=low)
    planner = PinchPlanner(PinchPlannerConfig(**cfg))
    cands = planner.plan(frame, n_candidates=16, seed=0, task_map=low)
    # drawn as the other rounds draw (80 % on the map's region) the round fills 10 of 16; from the whole scene, all 16
    assert len(without) < 8 and len(cands) == 16, planner.last_rejections
    high = [c for c in cands if min(c.contact_a_world[2], c.contact_bc_world[2]) > 0.044 - 0.012]
    assert len(high) >= 12  # rim pinches, off the map's region: the map still ranks them (quality["task"] is read)
    assert all("task" in c.quality for c in cands)
