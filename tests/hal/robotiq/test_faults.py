"""One fault table per model: codes, severities, and the codes whose meaning differs between the 3F and the 2F."""

from __future__ import annotations

import pytest

from hal.errors import DeviceFaultError, FaultSeverity
from hal.robotiq.faults import FAULTS_2F, FAULTS_3F, fault_info


def test_3f_table_matches_the_manual_grouping() -> None:
    assert set(FAULTS_3F) == {0x00, 0x05, 0x06, 0x07, 0x09, 0x0A, 0x0B, 0x0D, 0x0E, 0x0F}
    assert {c for c, f in FAULTS_3F.items() if f.severity == FaultSeverity.PRIORITY} == {0x05, 0x06, 0x07}
    assert {c for c, f in FAULTS_3F.items() if f.severity == FaultSeverity.MAJOR} == {0x0D, 0x0E, 0x0F}
    assert not fault_info("3f", 0).is_fault


def test_2f_table_matches_the_manual_grouping() -> None:
    assert set(FAULTS_2F) == {0x00, 0x05, 0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0C, 0x0D, 0x0E, 0x0F}
    assert {c for c, f in FAULTS_2F.items() if f.severity == FaultSeverity.MAJOR} == set(range(0x0A, 0x10))


@pytest.mark.parametrize("code", [0x0A, 0x0B, 0x0E])
def test_same_code_differs_per_model(code: int) -> None:
    a, b = fault_info("3f", code), fault_info("2f", code)
    assert a.code == b.code == code
    assert (a.meaning, a.severity) != (b.meaning, b.severity)  # 0x0B: same words, minor on the 3F, major on the 2F


def test_0x0e_scissor_vs_overcurrent() -> None:
    assert "scissor" in fault_info("3f", 0x0E).meaning
    assert "overcurrent" in fault_info("2f", 0x0E).meaning


def test_every_fault_says_what_to_do() -> None:
    for table in (FAULTS_3F, FAULTS_2F):
        for code, info in table.items():
            assert info.code == code and info.meaning and info.action
            if info.severity == FaultSeverity.MAJOR:
                assert "reset" in info.action or "support" in info.action


def test_2f_controller_fault_in_the_high_nibble() -> None:
    estop = fault_info("2f", 0xC0)
    assert estop.code == 0xC0 and "emergency stop" in estop.meaning and estop.severity == FaultSeverity.MAJOR
    both = fault_info("2f", 0x98)  # kFLT 9 (comms not ready, minor) with gFLT 8 (over-temperature, minor)
    assert "temperature" in both.meaning and "communication" in both.meaning


def test_unknown_codes_are_major_and_say_so() -> None:
    for model in ("3f", "2f"):
        info = fault_info(model, 0x03)
        assert info.severity == FaultSeverity.MAJOR and "unknown" in info.meaning
    with pytest.raises(ValueError):
        fault_info("hand-e", 1)


def test_device_fault_error_carries_code_meaning_and_action() -> None:
    err = DeviceFaultError(fault_info("3f", 0x0F), device="robotiq-3f(/dev/x, slave 9)")
    assert err.code == 0x0F and err.fault.severity == FaultSeverity.MAJOR
    assert "0x0F" in str(err) and "automatic release completed" in str(err) and "reset" in str(err)
