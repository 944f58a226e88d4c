"""The emulated gripper's behaviour with an explicit clock (no threads, no I/O)."""

from __future__ import annotations

import pytest

from hal.robotiq.codec import Command2F, Command3F, Status2F, Status3F
from hal.robotiq.mechanics import PINCH_MAX_COUNT, EmulatorConfig, GripperMechanics

CFG = EmulatorConfig(activation_time_s=0.5, mode_change_time_s=0.3, stroke_time_fast_s=1.0, stroke_time_slow_s=5.0,
                     tick_s=0.005, stall_time_s=0.05)


class Rig:
    def __init__(self, model: str = "3f") -> None:
        self.m = GripperMechanics(model, CFG, now=0.0)
        self.t = 0.0

    def write(self, cmd: Command3F | Command2F) -> None:
        self.m.write_command(0, cmd.to_bytes())

    def run(self, dt: float) -> Status3F | Status2F:
        self.t += dt
        self.m.advance(self.t)
        return self.status()

    def status(self) -> Status3F | Status2F:
        b = self.m.status_block()
        return Status3F.from_bytes(b) if self.m.model == "3f" else Status2F.from_bytes(b)

    def activate(self, mode: int = 0) -> Status3F:
        self.write(Command3F(r_act=True, r_mod=mode))
        st = self.run(CFG.activation_time_s + 0.02)
        assert isinstance(st, Status3F) and st.g_imc == 3
        return st


def test_activation_takes_its_time_and_echoes_at_once() -> None:
    r = Rig()
    assert r.status().g_act is False and r.status().g_imc == 0  # type: ignore[union-attr]
    r.write(Command3F(r_act=True))
    st = r.status()
    assert isinstance(st, Status3F) and not st.g_act  # takes effect at the next 200 Hz tick, not on the write
    st = r.run(0.006)
    assert st.g_act and st.g_imc == 1  # type: ignore[union-attr]
    st = r.run(0.4)
    assert st.g_imc == 1  # type: ignore[union-attr]
    st = r.run(0.2)
    assert st.g_imc == 3 and r.m.activations == 1  # type: ignore[union-attr]


def test_fingers_move_at_the_commanded_speed() -> None:
    r = Rig()
    r.activate()
    r.write(Command3F(r_act=True, r_gto=True, r_pra=255, r_spa=255, r_fra=100))
    st = r.run(0.5 + CFG.tick_s)  # half the fast stroke time after the command is picked up
    assert isinstance(st, Status3F) and st.g_sta == 0 and st.g_gto
    assert 120 <= st.g_poa <= 135 and st.g_poa == st.g_pob == st.g_poc and st.g_pra == 255
    st = r.run(0.6)
    assert st.g_sta == 3 and st.g_poa == 255 and (st.g_dta, st.g_dtb, st.g_dtc) == (3, 3, 3)  # type: ignore[union-attr]
    r.write(Command3F(r_act=True, r_gto=True, r_pra=0, r_spa=0))
    st = r.run(1.0)  # the slow stroke takes 5 s: about 51 counts per second
    assert 190 <= st.g_poa <= 215  # type: ignore[union-attr]


def test_object_stops_closing_fingers_with_contact() -> None:
    r = Rig()
    r.activate()
    r.m.place_object(100)
    r.write(Command3F(r_act=True, r_gto=True, r_pra=255, r_spa=255, r_fra=200))
    st = r.run(1.5)
    assert isinstance(st, Status3F)
    assert st.g_sta == 2 and (st.g_dta, st.g_dtb, st.g_dtc) == (2, 2, 2) and st.g_poa == 100 and st.g_cua > 100
    r.m.remove_object()
    st = r.run(1.5)
    assert st.g_sta == 3 and st.g_poa == 255  # type: ignore[union-attr]


def test_one_finger_on_the_object_gives_sta_1() -> None:
    r = Rig()
    r.activate()
    r.m.place_object(80, ("B",))
    r.write(Command3F(r_act=True, r_gto=True, r_pra=200, r_spa=255))
    st = r.run(1.5)
    assert isinstance(st, Status3F) and st.g_sta == 1 and (st.g_dta, st.g_dtb) == (3, 2) and st.g_pob == 80


def test_stuck_finger_reports_contact_after_the_stall_time() -> None:
    r = Rig()
    r.activate()
    r.write(Command3F(r_act=True, r_gto=True, r_pra=150, r_spa=255))
    r.run(0.3)
    r.m.stick("C", True)
    pos_c = r.status().g_poc  # type: ignore[union-attr]
    st = r.run(1.0)
    assert isinstance(st, Status3F) and st.g_poc == pos_c < 150 and st.g_dtc == 2 and st.g_sta == 1
    r.m.stick("C", False)
    r.write(Command3F(r_act=True, r_gto=True, r_pra=0, r_spa=255))
    st = r.run(1.0)
    assert st.g_poc == 0 and st.g_sta == 3  # type: ignore[union-attr]


def test_mode_change_opens_moves_scissor_and_then_runs_the_goal() -> None:
    r = Rig()
    r.activate()
    st0 = r.status()
    r.write(Command3F(r_act=True, r_mod=1, r_gto=True, r_pra=255, r_spa=255))
    st = r.run(0.1)
    assert isinstance(st, Status3F) and st.g_imc == 2 and st.g_mod == 0 and not st.g_gto
    st = r.run(0.3)
    assert st.g_imc == 3 and st.g_mod == 1  # type: ignore[union-attr]
    st = r.run(1.5)
    assert isinstance(st, Status3F) and st.g_pos > st0.g_pos  # type: ignore[union-attr]
    assert st.g_poa == PINCH_MAX_COUNT and st.g_sta == 3  # pinch limits the fingers to 177


def test_priority_faults_delay_actions_during_activation_and_mode_change() -> None:
    r = Rig()
    r.write(Command3F(r_act=True))
    r.run(0.05)
    r.write(Command3F(r_act=True, r_gto=True, r_pra=60, r_spa=255))
    assert r.run(0.05).g_flt == 0x05  # type: ignore[union-attr]
    st = r.run(0.6)
    assert st.g_flt == 0 and st.g_imc == 3  # type: ignore[union-attr]
    st = r.run(0.5)
    assert st.g_poa == 60  # the delayed action ran  # type: ignore[union-attr]
    r.write(Command3F(r_act=True, r_mod=2, r_gto=True, r_pra=0, r_spa=255))
    r.run(0.05)
    r.write(Command3F(r_act=True, r_mod=2, r_gto=True, r_pra=30, r_spa=255))
    assert r.run(0.05).g_flt == 0x06  # type: ignore[union-attr]
    st = r.run(1.0)
    assert st.g_flt == 0 and st.g_mod == 2 and st.g_poa == 30  # type: ignore[union-attr]


def test_action_without_activation_is_fault_0x07() -> None:
    r = Rig()
    r.write(Command3F(r_act=False, r_gto=True, r_pra=100))
    assert r.run(0.01).g_flt == 0x07  # type: ignore[union-attr]
    r.write(Command3F(r_act=True))
    assert r.run(0.01).g_flt == 0  # type: ignore[union-attr]


def test_auto_release_then_major_fault_until_reset() -> None:
    r = Rig()
    r.activate()
    r.write(Command3F(r_act=True, r_gto=True, r_pra=200, r_spa=255))
    r.run(1.0)
    r.write(Command3F(r_act=True, r_atr=True, r_pra=200))
    st = r.run(0.5)
    assert isinstance(st, Status3F) and st.g_flt == 0x0B and st.g_imc == 0 and 0 < st.g_poa < 200
    st = r.run(5.0)
    assert st.g_flt == 0x0F and st.g_poa == 0  # type: ignore[union-attr]
    r.write(Command3F(r_act=True, r_gto=True, r_pra=100, r_spa=255))  # ignored: a reset is required
    assert r.run(0.5).g_poa == 0  # type: ignore[union-attr]
    r.write(Command3F(r_act=False))
    assert r.run(0.01).g_flt == 0  # type: ignore[union-attr]
    r.activate()
    assert r.m.activations == 2


def test_injected_major_fault_blocks_until_reset() -> None:
    r = Rig()
    r.activate()
    r.m.inject_fault(0x0D)
    r.write(Command3F(r_act=True, r_gto=True, r_pra=200, r_spa=255))
    st = r.run(0.5)
    assert isinstance(st, Status3F) and st.g_flt == 0x0D and st.g_poa == 0
    r.write(Command3F(r_act=False))
    assert r.run(0.01).g_flt == 0  # type: ignore[union-attr]
    r.m.inject_fault(0x0A)  # minor: reported, nothing blocked
    r.activate()
    r.write(Command3F(r_act=True, r_gto=True, r_pra=50, r_spa=255))
    st = r.run(0.5)
    assert st.g_flt == 0x0A and st.g_poa == 50  # type: ignore[union-attr]


def test_individual_finger_and_scissor_control() -> None:
    r = Rig()
    r.activate()
    r.write(Command3F(r_act=True, r_gto=True, r_icf=True, r_ics=True, r_pra=10, r_spa=255, r_prb=100, r_spb=255,
                      r_prc=200, r_spc=255, r_prs=30, r_sps=255))
    st = r.run(1.5)
    assert isinstance(st, Status3F)
    assert (st.g_poa, st.g_pob, st.g_poc, st.g_pos) == (10, 100, 200, 30) and st.g_sta == 3
    assert (st.g_pra, st.g_prb, st.g_prc, st.g_prs) == (10, 100, 200, 30)


def test_scissor_mode_drives_the_scissor_with_finger_a_bytes() -> None:
    r = Rig()
    r.activate(mode=3)
    r.write(Command3F(r_act=True, r_mod=3, r_gto=True, r_pra=250, r_spa=255))
    st = r.run(1.5)
    assert isinstance(st, Status3F) and st.g_pos == 250 and st.g_poa == 0 and st.g_sta == 3


def test_2f_stroke_limits_and_object() -> None:
    r = Rig("2f")
    r.write(Command2F(r_act=True))
    st = r.run(0.6)
    assert isinstance(st, Status2F) and st.g_sta == 3 and st.g_po == 3
    r.write(Command2F(r_act=True, r_gto=True, r_pr=255, r_sp=255, r_fr=50))
    st = r.run(1.5)
    assert st.g_po == 230 and st.g_obj == 3 and st.g_pr == 255  # type: ignore[union-attr]
    r.m.place_object(120)
    r.write(Command2F(r_act=True, r_gto=True, r_pr=0, r_sp=255))
    r.run(1.5)
    r.write(Command2F(r_act=True, r_gto=True, r_pr=255, r_sp=255))
    st = r.run(1.5)
    assert st.g_po == 120 and st.g_obj == 2  # type: ignore[union-attr]
    r.m.inject_fault(0xC0)  # controller e-stop in kFLT
    st = r.status()
    assert isinstance(st, Status2F) and st.k_flt == 0x0C and st.g_flt == 0


def test_idle_time_is_skipped_cheaply() -> None:
    r = Rig()
    r.run(3600.0)  # an hour idle: jumps, does not step 720000 ticks
    assert r.m.t == pytest.approx(3600.0, abs=CFG.tick_s)
