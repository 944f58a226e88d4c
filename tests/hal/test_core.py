"""The HAL core: `import hal` is vendor-free, configs validate with field paths, registry errors are clear."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from hal import CameraIntrinsics, FingerCommand, GripperCommand, load_layout
from hal.config import check_positive, config_from_dict
from hal.errors import BackendUnavailableError, ConfigError
from hal.geometry import as_pose, invert, look_at, make_pose, matrix_to_quat_wxyz, quat_wxyz_to_matrix, rot_z
from hal.registry import BACKENDS, create, resolve


def test_import_hal_imports_no_vendor_library() -> None:
    vendors = "('pymodbus', 'can', 'sapien', 'torch', 'serial', 'smbus2', 'pyrealsense2', 'rtde_control', 'onnxruntime')"
    code = f"import sys, hal, hal.registry; bad=[m for m in {vendors} if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


@dataclass(frozen=True, kw_only=True)
class _Inner:
    rate_hz: float = 10.0

    def __post_init__(self) -> None:
        check_positive("rate_hz", self.rate_hz)


@dataclass(frozen=True, kw_only=True)
class _Outer:
    port: str
    timeout_s: float = 0.1
    inner: _Inner = _Inner()


def test_config_from_dict_names_the_field() -> None:
    cfg = config_from_dict(_Outer, {"port": "/dev/ttyUSB0", "inner": {"rate_hz": 5}}, path="gripper")
    assert cfg.inner.rate_hz == 5.0
    with pytest.raises(ConfigError, match=r"gripper\.timout_s.*did you mean 'timeout_s'"):
        config_from_dict(_Outer, {"port": "x", "timout_s": 1}, path="gripper")
    with pytest.raises(ConfigError, match=r"gripper\.inner\.rate_hz"):
        config_from_dict(_Outer, {"port": "x", "inner": {"rate_hz": -1}}, path="gripper")
    with pytest.raises(ConfigError, match=r"gripper\.port.*required"):
        config_from_dict(_Outer, {}, path="gripper")


def test_unknown_backend_type_is_one_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"gripper\.type.*unknown backend 'robotik'.*robotiq"):
        create("gripper", {"type": "robotik"})
    with pytest.raises(ConfigError, match="type.*required"):
        create("gripper", {})
    with pytest.raises(ConfigError, match="unknown device category"):
        resolve("laser", "x")


def test_missing_backend_package_gives_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(BACKENDS["camera"], "ghost", "vtgrasp_no_such_module.cam:Cam")
    with pytest.raises(BackendUnavailableError, match="vtgrasp_no_such_module"):
        resolve("camera", "ghost")


def test_counts_outside_0_255_rejected() -> None:
    for bad in (-1, 256, 3.5, True):
        with pytest.raises(ConfigError, match="0..255"):
            FingerCommand(position=bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="finger_b/finger_c"):
        GripperCommand(fingers=FingerCommand(position=1), finger_b=FingerCommand(position=2))


def test_nan_pose_rejected() -> None:
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        as_pose(T, name="T_world_wrist")
    with pytest.raises(ConfigError, match="4x4"):
        as_pose(np.eye(3))
    with pytest.raises(ConfigError, match="orthonormal"):
        as_pose(np.diag([2.0, 1.0, 1.0, 1.0]))


def test_pose_helpers_round_trip() -> None:
    T = make_pose(rot_z(0.7), [0.1, -0.2, 0.3])
    assert np.allclose(invert(T) @ T, np.eye(4))
    q = matrix_to_quat_wxyz(T[:3, :3])
    assert np.allclose(quat_wxyz_to_matrix(q), T[:3, :3])
    cam = look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    assert np.allclose(cam[:3, 2], np.array([-1.0, 0.0, -1.0]) / np.sqrt(2))  # z forward toward the target
    as_pose(cam)


def test_intrinsics_validation() -> None:
    with pytest.raises(ConfigError, match="3x3"):
        CameraIntrinsics(width=640, height=480, K=np.eye(4))
    K = CameraIntrinsics.from_fov(640, 480, 1.0)
    assert K.cx == 320 and K.cy == 240


def test_default_layout_is_the_wide_one() -> None:
    # the default since the taxel-coverage measurement (docs/benchmarks.md, bench_taxels): three strips across each
    # distal pad, one on each proximal phalanx, 12 strips on one bus
    layout = load_layout()
    assert layout.layout_id == "robotiq3f-takkstrip-wide-v1"
    assert layout.n_taxels == 60
    assert len({t.name for t in layout.taxels}) == 60
    assert [t.index for t in layout.taxels] == list(range(60))
    t = layout.taxels[layout.index_of(5, 2)]
    assert t.i2c_select_address == (5 << 3) + 2 and t.phalanx == "distal" and t.finger == "B"
    assert max(t.i2c_select_address for t in layout.taxels) < 0x60  # clear of the cells' own address 0x60
    with pytest.raises(ConfigError, match="not found"):
        load_layout("/nonexistent/layout.json")


def test_every_shipped_layout_loads_by_file_and_by_id_and_the_default_keeps_its_id() -> None:
    from hal.layout import DEFAULT_LAYOUT, find_layout, layout_files, taxel_frames

    files = {p.name for p in layout_files()}
    assert {DEFAULT_LAYOUT, "takktile_3f_medial.json", "takktile_3f_wide.json", "takktile_3f_distal3.json"} <= files
    assert find_layout("robotiq3f-takkstrip-2x3-v1").n_taxels == 30  # the layout before: old datasets keep this id
    ids = set()
    for name in sorted(files):
        layout = load_layout(name)  # a bare name loads the shipped file
        ids.add(layout.layout_id)
        assert find_layout(layout.layout_id).names() == layout.names()
        assert len({t.i2c_select_address for t in layout.taxels}) == layout.n_taxels
        links, T = taxel_frames(layout)  # every layout's URDF carries its frames, on the links the layout names
        assert links == tuple(t.link for t in layout.taxels) and T.shape == (layout.n_taxels, 4, 4)
        assert layout.urdf != "robotiq_3f.urdf" or name == "takktile_3f_default.json"
    assert len(ids) == len(files)
    wide = load_layout("takktile_3f_wide.json")
    distal_a = [t for t in wide.taxels if t.finger == "A" and t.phalanx == "distal"]
    _, T = taxel_frames(wide)
    across = sorted({round(float(T[t.index][2, 3]), 4) for t in distal_a})  # link z: across the 22 mm pad
    assert across == [-0.008, 0.0, 0.008]
    with pytest.raises(ConfigError, match="no shipped taxel layout") as exc:
        find_layout("robotiq3f-nothing")
    assert "robotiq3f-takkstrip-2x3-v1" in str(exc.value.hint)


def test_layouts_refuse_strips_a_real_bus_cannot_address() -> None:
    from hal.layout import TaxelLayout

    strip = {"name": "s", "finger": "A", "phalanx": "distal", "link": "finger_a_link_3", "cells": 5}
    for bus, why in ((12, "0x60"), (15, "reserved")):
        with pytest.raises(ConfigError, match=why):
            TaxelLayout.from_dict({"layout_id": "x", "cell_pitch_m": 0.008, "strips": [{**strip, "bus_index": bus}]})
    with pytest.raises(ConfigError, match="across_m"):
        TaxelLayout.from_dict({"layout_id": "x", "cell_pitch_m": 0.008, "strips": [{**strip, "bus_index": 0, "across_m": 0.2}]})
    ok = TaxelLayout.from_dict({"layout_id": "x", "cell_pitch_m": 0.008,
                                "strips": [{**strip, "bus_index": 13, "across_m": -0.008, "first_cell_m": 0.004}]})
    assert ok.strips[0].across_m == -0.008 and ok.taxels[4].i2c_select_address == (13 << 3) + 4


def test_hal_never_imports_the_floors_above() -> None:
    """hal/ is the bottom floor: no module in it imports perception, policy or runtime."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[2] / "hal"
    pattern = re.compile(r"^\s*(from|import)\s+(perception|policy|runtime)\b", re.MULTILINE)
    offenders = [str(p.relative_to(root.parent)) for p in root.rglob("*.py") if pattern.search(p.read_text())]
    assert offenders == []


def test_a_backend_from_an_upper_floor_registers_without_the_hal_importing_it() -> None:
    from hal.registry import _registered, backends, register_backend

    register_backend("camera", "ghost2", "vtgrasp_no_such_module.cam:Cam")
    try:
        assert backends("camera")["ghost2"] == "vtgrasp_no_such_module.cam:Cam"
        with pytest.raises(BackendUnavailableError, match="vtgrasp_no_such_module"):
            resolve("camera", "ghost2")
    finally:
        _registered["camera"].pop("ghost2")
    with pytest.raises(ConfigError, match="module:Class"):
        register_backend("camera", "bad", "no_colon")
    with pytest.raises(ConfigError, match="category"):
        register_backend("teleporter", "x", "a:b")


def test_rotation_helpers_agree_with_each_other() -> None:
    from hal.geometry import (
        matrix_to_rotvec,
        rotation_angle,
        rotation_axis_between,
        rotvec_to_matrix,
        slerp_quat_wxyz,
        slerp_rotation,
    )

    rng = np.random.default_rng(3)
    for _ in range(20):
        rv = rng.normal(size=3)
        rv *= rng.uniform(0.0, np.pi - 1e-3) / np.linalg.norm(rv)
        R = rotvec_to_matrix(rv)
        np.testing.assert_allclose(matrix_to_rotvec(R), rv, atol=1e-9)
        assert rotation_angle(np.eye(3), R) == pytest.approx(np.linalg.norm(rv), abs=1e-9)
        np.testing.assert_allclose(rotation_axis_between(np.eye(3), R), rv / np.linalg.norm(rv), atol=1e-9)
        half = slerp_rotation(np.eye(3), R, 0.5)
        np.testing.assert_allclose(half @ half, R, atol=1e-9)  # halfway twice is the whole way
        q = slerp_quat_wxyz(matrix_to_quat_wxyz(np.eye(3)), matrix_to_quat_wxyz(R), 0.5)
        np.testing.assert_allclose(quat_wxyz_to_matrix(q), half, atol=1e-9)
    assert not rotation_axis_between(np.eye(3), np.eye(3)).any()
