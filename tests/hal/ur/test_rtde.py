"""The pure RTDE codec, the UR pose format and the URScript lines."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.errors import FaultSeverity
from hal.geometry import as_pose, rot_x
from hal.ur import rtde
from hal.ur.emulator import URControllerEmulator
from hal.ur.urscript import movel_line, stopl_line


def test_setup_outputs_round_trip_and_trailing_comma() -> None:
    pkg = rtde.encode_setup_outputs(500.0, ["timestamp", "actual_TCP_pose"])
    (size, ptype), payload = rtde.HEADER.unpack_from(pkg), pkg[3:]
    assert size == len(pkg) and ptype == ord("O")
    assert payload[:8] == struct.pack(">d", 500.0)
    # ur_rtde ends its list with a comma: no empty variable name may come out
    assert rtde.decode_setup_outputs(struct.pack(">d", 125.0) + b"timestamp,safety_mode,") == (125.0, ["timestamp",
                                                                                                          "safety_mode"])


def test_data_package_bytes_and_round_trip() -> None:
    types = ["DOUBLE", "VECTOR6D", "INT32", "UINT32"]
    values = [1.5, [0.1, 0.2, 0.3, 0.0, math.pi, 0.0], 3, 4]
    pkg = rtde.encode_data(1, types, values)
    assert pkg[:3] == struct.pack(">HB", 3 + 1 + 8 + 48 + 4 + 4, 85)
    assert pkg[3] == 1 and pkg[4:12] == struct.pack(">d", 1.5)
    packages, rest = rtde.split_packages(pkg + pkg[:5])
    assert rest == pkg[:5] and len(packages) == 1
    recipe, decoded = rtde.decode_data(packages[0][1], types)
    assert recipe == 1 and decoded == values
    with pytest.raises(ValueError, match="smaller than its header"):
        rtde.split_packages(b"\x00\x01U")


rotvecs = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: 1e-6 < np.linalg.norm(v) <= 1.0)


@settings(max_examples=200, deadline=None)
@given(rotvecs, st.floats(0.0, math.pi), st.tuples(*[st.floats(-2.0, 2.0)] * 3))
def test_pose_vector_round_trip(axis: tuple[float, float, float], angle: float, xyz: tuple[float, float, float]) -> None:
    a = np.asarray(axis) / np.linalg.norm(axis)
    T = rtde.pose_to_matrix([*xyz, *(a * angle)])
    as_pose(T)
    back = rtde.pose_to_matrix(rtde.matrix_to_pose(T))
    assert np.allclose(back, T, atol=1e-7)


def test_pose_near_pi_and_zero() -> None:
    T = np.eye(4)
    T[:3, :3] = rot_x(math.pi)
    assert np.allclose(rtde.matrix_to_pose(T)[3:], [math.pi, 0.0, 0.0], atol=1e-9)  # the usual tool-down pose
    assert rtde.matrix_to_pose(np.eye(4)) == [0.0] * 6


def test_safety_modes_map_to_faults() -> None:
    assert rtde.safety_fault(1) is None and rtde.safety_fault(2) is None
    ps = rtde.safety_fault(3)
    assert ps is not None and ps.code == 3 and ps.severity == FaultSeverity.MAJOR and "protective" in ps.meaning
    safeguard = rtde.safety_fault(5)
    assert safeguard is not None and safeguard.severity == FaultSeverity.PRIORITY
    unknown = rtde.safety_fault(42)
    assert unknown is not None and unknown.code == 42


def test_urscript_lines_are_what_the_emulator_parses() -> None:
    line = movel_line([0.3, -0.1, 0.25, math.pi, 0.0, 0.0], 0.2, 0.5)
    assert line == "movel(p[0.300000, -0.100000, 0.250000, 3.141593, 0.000000, 0.000000], a=0.5000, v=0.2000)\n"
    emu = URControllerEmulator()  # not started: parsing only
    assert emu.run_script_line(line) and emu.moves_received == 1
    assert emu.run_script_line(stopl_line(2.0))
    assert not emu.run_script_line("set_digital_out(0, True)")
