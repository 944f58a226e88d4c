"""Gripper description and Pinocchio kinematics: URDF loads everywhere, FK agrees with Pinocchio and SAPIEN, mapping = table."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hal.errors import ConfigError
from hal.layout import description_path, load_layout
from hal.types import GripperMode
from perception.kinematics import (
    JOINT_NAMES,
    GripperKinematics,
    counts_to_joint_angles,
    finger_angles_deg,
    scissor_angle_deg,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def kin() -> GripperKinematics:
    return GripperKinematics()


def test_committed_urdf_is_the_generated_one() -> None:
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_gripper_urdf.py"), "--check"])
    assert out.returncode == 0, "hal/description/robotiq_3f.urdf is stale: run scripts/gen_gripper_urdf.py"


@pytest.mark.parametrize(
    ("count", "j1", "j2", "j3"),
    [
        (0, 0.0, 0.0, 0.0),
        (74, 70 / 148 * 74, 0.0, -37.0),
        (140, 70 / 148 * 140, 0.0, -70.0),
        (141, 70.0, 0.9, -55.0),
        (177, 70.0, 0.9 * 37, -55.0),
        (255, 70.0, 90.0, -55.0),  # 0.9 * 115 = 103.5, capped at 90
    ],
)
def test_count_to_angle_matches_published_table(count: int, j1: float, j2: float, j3: float) -> None:
    a1, a2, a3 = finger_angles_deg(np.array([float(count)]))
    assert a1[0] == pytest.approx(j1) and a2[0] == pytest.approx(j2) and a3[0] == pytest.approx(j3)


@pytest.mark.parametrize(("s", "deg"), [(0, 11.0), (15, 11.0), (127.5, 0.0), (240, -11.0), (255, -11.0)])
def test_scissor_mapping(s: float, deg: float) -> None:
    assert scissor_angle_deg(np.array([s]))[0] == pytest.approx(deg)


def test_mode_sets_palm_joints_and_finger_c_mirrors_b() -> None:
    b, c = JOINT_NAMES.index("finger_b_joint_scissor"), JOINT_NAMES.index("finger_c_joint_scissor")
    q = counts_to_joint_angles([[200, 200, 200, 0]], GripperMode.PINCH)[0]
    assert q[b] == pytest.approx(-0.1919) and q[c] == pytest.approx(0.1919)
    assert q[JOINT_NAMES.index("finger_a_joint_1")] == pytest.approx(math.radians(70.0))
    assert q[JOINT_NAMES.index("finger_a_joint_2")] == pytest.approx(math.radians(0.9 * 37))  # capped at count 177 in pinch
    q = counts_to_joint_angles([10, 10, 10, 15], "scissor")[0]
    assert q[b] == pytest.approx(math.radians(11.0)) and q[c] == pytest.approx(-math.radians(11.0))
    assert counts_to_joint_angles([1, 2, 3, 4], "basic")[0][b] == 0.0


@pytest.mark.parametrize("bad", [[-1, 0, 0, 0], [0, 256, 0, 0], [0, 0, float("nan"), 0], [1, 2, 3]])
def test_counts_outside_range_one_clear_error(bad: list[float]) -> None:
    with pytest.raises(ConfigError, match="counts"):
        counts_to_joint_angles(bad, "pinch")


def test_unknown_mode_rejected() -> None:
    with pytest.raises(ConfigError, match="mode"):
        counts_to_joint_angles([0, 0, 0, 0], "grab")


def test_missing_urdf_and_nan_poses(kin: GripperKinematics) -> None:
    with pytest.raises(ConfigError, match="not found"):
        GripperKinematics("/nonexistent/robotiq_3f.urdf")
    q = np.zeros(len(JOINT_NAMES))
    q[2] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        kin.taxel_poses(q)
    T = np.eye(4)
    T[1, 3] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        kin.taxel_poses(np.zeros(len(JOINT_NAMES)), T)


def test_vectorised_fk_equals_pinocchio(kin: GripperKinematics) -> None:
    rng = np.random.default_rng(0)
    q = rng.uniform(kin.lower, kin.upper, size=(64, len(JOINT_NAMES)))
    p, n = kin.taxel_poses(q)
    p_ref, n_ref = kin.taxel_poses_pinocchio(q)
    assert kin.n_taxels == load_layout().n_taxels and p.shape == (64, kin.n_taxels, 3) and n.shape == p.shape
    assert np.abs(p - p_ref).max() < 1e-12 and np.abs(n - n_ref).max() < 1e-12
    assert np.allclose(np.linalg.norm(n, axis=-1), 1.0)
    old = GripperKinematics(layout=load_layout("takktile_3f_default.json"))  # the 30-cell layout and its own URDF
    p, n = old.taxel_poses(q)
    p_ref, n_ref = old.taxel_poses_pinocchio(q)
    assert old.urdf_path.name == "robotiq_3f.urdf" and p.shape == (64, 30, 3)
    assert np.abs(p - p_ref).max() < 1e-12 and np.abs(n - n_ref).max() < 1e-12


def test_frame_argument_transforms_positions_and_normals(kin: GripperKinematics) -> None:
    q = counts_to_joint_angles([90, 90, 90, 0], "pinch")
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = [0.5, 0.1, 0.8]
    p0, n0 = kin.taxel_poses(q)
    p1, n1 = kin.taxel_poses(q, T)
    assert np.allclose(p1[0], p0[0] @ T[:3, :3].T + T[:3, 3])
    assert np.allclose(n1[0], n0[0] @ T[:3, :3].T)


def test_closing_brings_opposing_pads_together(kin: GripperKinematics) -> None:
    names = kin.taxel_names
    a, b = names.index("taxel_a_distal_4"), names.index("taxel_b_distal_4")
    gaps = []
    for c in (0, 50, 100, 130):
        p, n = kin.taxels_from_counts([c, c, c, 0], "pinch")
        gaps.append(p[0, a, 0] - p[0, b, 0])
        assert n[0, a, 0] < 0 < n[0, b, 0], "A's pad faces -x (toward B and C), B's faces +x"
    assert all(g1 > g2 for g1, g2 in zip(gaps, gaps[1:], strict=False)), gaps


def test_layout_taxels_all_in_urdf(kin: GripperKinematics) -> None:
    assert kin.taxel_names == tuple(load_layout().names())


@pytest.mark.sim
@pytest.mark.parametrize("layout_file", [None, "takktile_3f_default.json"])
def test_fk_agrees_with_sapien_link_poses(layout_file: str | None) -> None:
    from hal.sim.sapien_setup import import_sapien

    kin = GripperKinematics(layout=load_layout(layout_file))
    sapien = import_sapien()
    scene = sapien.Scene()
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    # SAPIEN loads the URDF that the kinematics read: the one the layout names, which carries that layout's taxel frames
    assert kin.urdf_path == description_path(kin.layout.urdf)
    art = loader.load(str(kin.urdf_path))
    assert art is not None, "SAPIEN could not load the URDF"
    sapien_names = [j.name for j in art.get_active_joints()]
    assert sorted(sapien_names) == sorted(JOINT_NAMES)
    links = {link.name: link for link in art.get_links()}
    rng = np.random.default_rng(1)
    for counts in ([0, 0, 0, 0], [100, 120, 80, 30], rng.integers(0, 256, 4)):
        for mode in ("pinch", "scissor"):
            q = counts_to_joint_angles(counts, mode)[0]
            art.set_qpos(np.array([q[JOINT_NAMES.index(n)] for n in sapien_names], dtype=np.float32))
            p, n = kin.taxel_poses(q)
            for i, name in enumerate(kin.taxel_names):
                T = links[name].entity_pose.to_transformation_matrix()
                assert np.abs(T[:3, 3] - p[0, i]).max() < 1e-5, name
                assert np.abs(T[:3, 2] - n[0, i]).max() < 1e-5, name


def test_cli_gripper_taxels_contract() -> None:
    exe = Path(sys.executable).with_name("vtgrasp")
    out = subprocess.run([str(exe), "gripper", "taxels", "--counts", "100,100,100,0", "--mode", "pinch", "--json"],
                         capture_output=True, text=True, check=True)
    doc = json.loads(out.stdout)
    assert Path(doc["urdf"]).is_file()
    assert set(doc["joints"]) == set(JOINT_NAMES)
    kin = GripperKinematics()
    assert Path(doc["urdf"]) == kin.urdf_path == description_path(load_layout().urdf)
    assert len(doc["taxels"]) == kin.n_taxels == load_layout().n_taxels and {"name", "position_m", "normal"} <= set(doc["taxels"][0])
    assert [t["name"] for t in doc["taxels"]] == list(kin.taxel_names)
    p, _ = kin.taxels_from_counts([100, 100, 100, 0], "pinch")
    assert np.allclose([t["position_m"] for t in doc["taxels"]], p[0], atol=1e-9)
    old = subprocess.run([str(exe), "gripper", "taxels", "--counts", "100,100,100,0", "--layout", "takktile_3f_default.json",
                          "--json"], capture_output=True, text=True, check=True)  # the 2x3 layout, with its own URDF
    doc_old = json.loads(old.stdout)
    assert doc_old["layout_id"] == "robotiq3f-takkstrip-2x3-v1" and len(doc_old["taxels"]) == 30
    assert Path(doc_old["urdf"]).name == "robotiq_3f.urdf"
    bad = subprocess.run([str(exe), "gripper", "taxels", "--counts", "100,300,0,0", "--json"], capture_output=True, text=True)
    assert bad.returncode == 2 and "0..255" in bad.stderr
