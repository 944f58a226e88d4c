"""The simulated gripper behind the emulator: register blocks in, register blocks out, advanced by an explicit clock.

Pure and deterministic (no threads, no I/O): :meth:`GripperMechanics.advance` steps the state in ticks of
``EmulatorConfig.tick_s`` (the gripper's 200 Hz register update), so a command written between two ticks takes effect at the
next one and a status read shows the state of the last tick, as on the real gripper.

Behaviour, following the manuals where they say, and documented choices where they do not:

- Activation (rACT 0 -> 1) takes ``activation_time_s``; gACT echoes rACT at once, gIMC is 1 meanwhile, then 3. The fingers
  open during activation. Actions with rGTO during activation are delayed (fault 0x05) and run when it completes.
- Mode change (3F): rGTO with an rMOD different from gMOD starts a mode change of ``mode_change_time_s`` (gIMC = 2); the
  fingers open and the scissor moves to the mode's spread; a further goal during it is delayed (0x06); afterwards the goal
  is executed. In scissor mode, rPRA drives the scissor axis. With rICS the scissor follows rPRS and rMOD is ignored.
- Motion: fingers move at ``255 / stroke_time`` counts per second, the stroke time interpolated between
  ``stroke_time_slow_s`` (rSP = 0) and ``stroke_time_fast_s`` (rSP = 255). A finger stops on a placed object (gDT = 2,
  contact while closing), or when stuck (after ``stall_time_s`` without progress: contact in its direction of motion), or at
  its goal (gDT = 3). Pinch mode limits fingers to count 177; the 2F's stroke is counts 3..230.
- gSTA (3F): 0 while any driven finger moves; 3 all at the goal; 2 all stopped early; 1 some stopped early. 2F: gOBJ.
- rATR: automatic release opens (2F: in the rARD direction) at the slowest speed with fault 0x0B, then 0x0F until a reset.
- rGTO (or rATR) while rACT = 0: fault 0x07.
- Injected faults (``inject_fault``) are reported instead of the gripper's own, until ``inject_fault(0)`` or a reset
  (rACT 1 -> 0). An injected major fault also stops the fingers and blocks every action until that reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.config import check_positive
from hal.errors import ConfigError, FaultSeverity
from hal.robotiq.codec import Command2F, Command3F, Status2F, Status3F
from hal.robotiq.faults import fault_info
from hal.robotiq.registers import BLOCK_BYTES, MODELS

# Scissor spread per mode (counts; s <= 15 is +11 deg, 240+ is -11 deg per the open URDF publisher). Approximate values,
# the manuals give none: pinch closes B and C towards each other, wide spreads them, basic sits in between.
SCISSOR_BY_MODE = {0: 137, 1: 240, 2: 15, 3: 137}
PINCH_MAX_COUNT = 177  # pinch mode: the fingers' count stops here (hardware-facts.md)
RANGE_2F = (3, 230)  # 2F-85: gPO about 3 open .. 230 closed


@dataclass(frozen=True, kw_only=True)
class EmulatorConfig:
    """Timing of the emulated gripper. Defaults are near the real grippers; :meth:`fast` scales them down for tests."""

    # rACT 0 -> 1 until gIMC = 3 (the real 3F sweeps its fingers for a few seconds; the 2F takes about one)
    activation_time_s: float = 2.0
    # gIMC = 2 duration of a 3F mode change
    mode_change_time_s: float = 1.0
    # Full stroke (0 -> 255) at rSP = 255 and at rSP = 0
    stroke_time_fast_s: float = 1.0
    stroke_time_slow_s: float = 5.0
    # Register update period: the gripper's 200 Hz
    tick_s: float = 0.005
    # Processing time of the gripper before it replies to a request
    reply_delay_s: float = 0.0
    # A stuck finger is reported stopped on contact after this long without progress
    stall_time_s: float = 0.05
    # Silence that ends a request frame: an incomplete request older than this is dropped, an unknown function code is
    # answered. RTU says 3.5 characters (0.3 ms at 115200), but USB adapters and a loaded host split frames with longer
    # gaps, and a master waits far longer than this before it retries.
    frame_timeout_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("activation_time_s", "mode_change_time_s", "stroke_time_fast_s", "stroke_time_slow_s", "tick_s",
                     "stall_time_s", "frame_timeout_s"):
            check_positive(name, getattr(self, name))
        check_positive("reply_delay_s", self.reply_delay_s, allow_zero=True)
        if self.stroke_time_fast_s > self.stroke_time_slow_s:
            raise ConfigError("stroke_time_fast_s", "must be <= stroke_time_slow_s")

    @classmethod
    def fast(cls) -> EmulatorConfig:
        """Timings scaled down about 20x, for tests: activation 0.08 s, full stroke 0.05..0.25 s."""
        return cls(activation_time_s=0.08, mode_change_time_s=0.05, stroke_time_fast_s=0.05, stroke_time_slow_s=0.25,
                   stall_time_s=0.015)


# Per-axis object status (gDTx / gOBJ)
MOVING, CONTACT_OPENING, CONTACT_CLOSING, AT_GOAL = 0, 1, 2, 3


@dataclass
class _Axis:
    position: float
    requested: int = 0  # echo of the requested position (gPR)
    goal: float = 0.0  # where the axis heads (requested, limited by the mechanics)
    speed: int = 255
    force: int = 0
    moving: bool = False
    state: int = MOVING
    stuck: bool = False
    obstacle: float | None = None  # closing stops here (an object)
    stalled_s: float = 0.0
    current: int = 0

    def aim(self, requested: int, goal: float, speed: int, force: int) -> None:
        self.requested, self.goal, self.speed, self.force = requested, goal, speed, force
        self.stalled_s = 0.0
        if abs(goal - self.position) < 1e-9:
            self.moving, self.state, self.current = False, AT_GOAL, 0
        else:
            self.moving, self.state = True, MOVING

    def halt(self) -> None:
        self.goal = self.position
        self.moving, self.state, self.current = False, MOVING, 0


class GripperMechanics:
    """One emulated gripper's state. Not thread-safe: the emulator serialises access."""

    def __init__(self, model: str, config: EmulatorConfig, *, now: float) -> None:
        if model not in MODELS:
            raise ConfigError("model", f"must be one of {list(MODELS)}, got {model!r}")
        self.model = model
        self.cfg = config
        self.t = now
        self.command = bytearray(BLOCK_BYTES)  # the command block as the master wrote it
        self.pending = False  # a write is waiting for the next tick
        self.phase = "reset"  # reset | activating | mode_change | ready | auto_release | released
        self.phase_end = 0.0
        self.g_act = False
        self.g_gto = False
        self.g_mod = 0
        self.target_mode = 0
        self.delayed = False  # an action arrived during activation / mode change (priority fault 0x05 / 0x06)
        self.device_fault = 0
        self.injected_fault = 0
        self.activations = 0  # activations started since power-on
        if model == "3f":
            self.axes = {"A": _Axis(0.0), "B": _Axis(0.0), "C": _Axis(0.0), "S": _Axis(float(SCISSOR_BY_MODE[0]))}
        else:
            self.axes = {"A": _Axis(float(RANGE_2F[0]))}

    # --- registers ----------------------------------------------------------------------------------------------------

    def write_command(self, offset: int, data: bytes) -> None:
        """The master wrote ``data`` into the command block at byte ``offset``; it takes effect at the next tick."""
        if offset < 0 or offset + len(data) > BLOCK_BYTES:
            raise ValueError(f"write of {len(data)} bytes at offset {offset} leaves the command block")
        self.command[offset:offset + len(data)] = data
        self.pending = True

    def status_block(self) -> bytes:
        """The 16-byte status block as of the last tick."""
        return self._status_3f() if self.model == "3f" else self._status_2f()

    # --- clock --------------------------------------------------------------------------------------------------------

    def _busy(self) -> bool:
        return self.pending or self.phase in ("activating", "mode_change", "auto_release") or any(
            a.moving for a in self.axes.values())

    def advance(self, now: float) -> None:
        """Step every tick up to ``now``."""
        tick = self.cfg.tick_s
        n = math.floor((now - self.t) / tick + 1e-9)
        while n > 0:
            if not self._busy():  # nothing changes while idle: jump
                self.t += n * tick
                return
            self.t += tick
            self._tick()
            n -= 1

    # --- behaviour ----------------------------------------------------------------------------------------------------

    def _injected_major(self) -> bool:
        return bool(self.injected_fault) and fault_info(self.model, self.injected_fault).severity == FaultSeverity.MAJOR

    def _tick(self) -> None:
        if self.pending:
            self.pending = False
            self._apply(bytes(self.command))
        if self._injected_major():
            for a in self.axes.values():
                if a.moving:
                    a.halt()
        if self.phase == "activating" and self.t >= self.phase_end - 1e-9:
            self.phase = "ready"
            self.g_mod = self.target_mode
            self.delayed = False
            self._goto_current_command()
        elif self.phase == "mode_change" and self.t >= self.phase_end - 1e-9:
            self.phase = "ready"
            self.g_mod = self.target_mode
            self.delayed = False
            self._goto_current_command()
        for axis in self.axes.values():
            self._move(axis)
        if self.phase == "auto_release" and not any(a.moving for a in self.axes.values()):
            self.phase = "released"
            self.device_fault = 0x0F

    def _decode(self, block: bytes) -> Command3F:
        """The command as 3F fields (the 2F block maps onto the same: one axis, no modes)."""
        if self.model == "3f":
            return Command3F.from_bytes(bytes(block))
        c = Command2F.from_bytes(bytes(block))
        return Command3F(r_act=c.r_act, r_gto=c.r_gto, r_atr=c.r_atr, r_glv=c.r_ard, r_pra=c.r_pr, r_spa=c.r_sp,
                         r_fra=c.r_fr)  # r_glv carries rARD for the 2F inside this module only

    def _apply(self, block: bytes) -> None:
        c = self._decode(block)
        if not c.r_act:
            if self.phase != "reset":
                self.phase = "reset"
                self.g_act = self.g_gto = False
                self.delayed = False
                self.device_fault = 0
                self.injected_fault = 0
                for a in self.axes.values():
                    a.halt()
            self.device_fault = 0x07 if (c.r_gto or c.r_atr) else 0
            return
        if self.device_fault == 0x07:
            self.device_fault = 0
        if self.phase == "released" or self._injected_major():
            return  # only a reset gets the gripper out of these
        if self.phase == "reset":
            self.phase = "activating"
            self.phase_end = self.t + self.cfg.activation_time_s
            self.g_act, self.g_gto = True, False
            self.target_mode = c.r_mod if self.model == "3f" else 0
            self.delayed = c.r_gto
            self.activations += 1
            self._open_all(speed=255, mode=self.target_mode)
            return
        if c.r_atr:
            if self.phase != "auto_release":
                self.phase = "auto_release"
                self.g_gto = False
                self.device_fault = 0x0B
                opening = True if self.model == "3f" else c.r_glv  # 2F: rARD
                for name, a in self.axes.items():
                    if name == "S":
                        continue
                    lo, hi = self._limits(name, self.g_mod)
                    target = 0 if opening else 255
                    a.aim(target, float(lo if opening else hi), 0, 0)
            return
        if self.phase == "auto_release":
            return
        if self.phase in ("activating", "mode_change"):
            if c.r_gto:
                self.delayed = True
            return
        self._ready(c)

    def _ready(self, c: Command3F) -> None:
        """A command reaching a ready gripper: stop, change mode, or go to the goal."""
        self.g_gto = c.r_gto
        if not c.r_gto:
            for a in self.axes.values():
                if a.moving:
                    a.halt()
                else:
                    a.state = MOVING
            return
        if self.model == "3f" and not c.r_ics and c.r_mod != self.g_mod:
            self.phase = "mode_change"
            self.phase_end = self.t + self.cfg.mode_change_time_s
            self.target_mode = c.r_mod
            self.delayed = False
            self._open_all(speed=255, mode=c.r_mod)
            return
        self._goto(c)

    def _limits(self, name: str, mode: int) -> tuple[float, float]:
        if self.model == "2f":
            return float(RANGE_2F[0]), float(RANGE_2F[1])
        if name != "S" and mode == 1:
            return 0.0, float(PINCH_MAX_COUNT)
        return 0.0, 255.0

    def _aim(self, name: str, requested: int, speed: int, force: int, mode: int) -> None:
        lo, hi = self._limits(name, mode)
        self.axes[name].aim(requested, min(max(float(requested), lo), hi), speed, force)

    def _open_all(self, *, speed: int, mode: int) -> None:
        for name in self.axes:
            if name == "S":
                self._aim("S", SCISSOR_BY_MODE[mode], speed, 0, mode)
            else:
                self._aim(name, 0, speed, 0, mode)
            self.axes[name].state = MOVING

    def _goto_current_command(self) -> None:
        """After activation or a mode change: carry out the command the master left in the block."""
        c = self._decode(bytes(self.command))
        if c.r_act and not c.r_atr:
            self._ready(c)

    def _goto(self, c: Command3F) -> None:
        mode = self.g_mod
        if self.model == "2f":
            self._aim("A", c.r_pra, c.r_spa, c.r_fra, 0)
            return
        if mode == 3 and not c.r_ics:  # scissor mode: rPRA drives the scissor; the fingers hold
            self._aim("S", c.r_pra, c.r_spa, c.r_fra, mode)
            for name in ("A", "B", "C"):
                a = self.axes[name]
                a.aim(a.requested, a.position, a.speed, a.force)
            return
        self._aim("A", c.r_pra, c.r_spa, c.r_fra, mode)
        if c.r_icf:
            self._aim("B", c.r_prb, c.r_spb, c.r_frb, mode)
            self._aim("C", c.r_prc, c.r_spc, c.r_frc, mode)
        else:
            self._aim("B", c.r_pra, c.r_spa, c.r_fra, mode)
            self._aim("C", c.r_pra, c.r_spa, c.r_fra, mode)
        if c.r_ics:
            self._aim("S", c.r_prs, c.r_sps, c.r_frs, mode)
        else:
            self._aim("S", SCISSOR_BY_MODE[mode], 255, 0, mode)

    def _rate(self, speed: int) -> float:
        stroke = self.cfg.stroke_time_slow_s + (self.cfg.stroke_time_fast_s - self.cfg.stroke_time_slow_s) * speed / 255.0
        return 255.0 / stroke

    def _move(self, a: _Axis) -> None:
        if not a.moving:
            return
        direction = 1.0 if a.goal > a.position else -1.0
        if a.stuck:
            a.stalled_s += self.cfg.tick_s
            a.current = 10 + a.force // 4
            if a.stalled_s >= self.cfg.stall_time_s - 1e-9:
                a.moving = False
                a.state = CONTACT_CLOSING if direction > 0 else CONTACT_OPENING
                a.current = 20 + (a.force * 7) // 10
            return
        new = a.position + direction * self._rate(a.speed) * self.cfg.tick_s
        if direction > 0 and a.obstacle is not None and a.obstacle < a.goal and new >= a.obstacle:
            a.position = max(a.obstacle, a.position)
            a.moving, a.state = False, CONTACT_CLOSING
            a.current = 20 + (a.force * 7) // 10
            return
        if (direction > 0 and new >= a.goal) or (direction < 0 and new <= a.goal):
            a.position = a.goal
            a.moving, a.state, a.current = False, AT_GOAL, 0
            return
        a.position = new
        a.current = 5 + a.force // 32

    # --- status -------------------------------------------------------------------------------------------------------

    def _fault(self) -> int:
        if self.injected_fault:
            return self.injected_fault
        if self.delayed and self.phase == "activating":
            return 0x05
        if self.delayed and self.phase == "mode_change":
            return 0x06
        return self.device_fault

    def _imc(self) -> int:
        return {"reset": 0, "activating": 1, "mode_change": 2, "ready": 3}.get(self.phase, 0)

    def _driven(self) -> list[str]:
        if self.model == "2f":
            return ["A"]
        c = Command3F.from_bytes(bytes(self.command))
        if self.g_mod == 3 and not c.r_ics:
            return ["S"]
        return ["A", "B", "C"]

    def _sta(self) -> int:
        if not (self.g_gto and self.phase == "ready"):
            return 0
        states = [self.axes[n] for n in self._driven()]
        if any(a.moving for a in states):
            return 0
        if all(a.state == AT_GOAL for a in states):
            return 3
        if all(a.state in (CONTACT_OPENING, CONTACT_CLOSING) for a in states):
            return 2
        return 1

    def _dt(self, a: _Axis) -> int:
        if not (self.g_gto and self.phase == "ready") or a.moving:
            return MOVING
        return a.state

    @staticmethod
    def _count(x: float) -> int:
        return min(max(int(round(x)), 0), 255)

    def _status_3f(self) -> bytes:
        ax = self.axes
        f = {n: (ax[n].requested, self._count(ax[n].position), min(ax[n].current, 255)) for n in ax}
        s = Status3F(
            g_act=self.g_act, g_mod=self.g_mod, g_gto=self.g_gto and self.phase == "ready", g_imc=self._imc(),
            g_sta=self._sta(), g_dta=self._dt(ax["A"]), g_dtb=self._dt(ax["B"]), g_dtc=self._dt(ax["C"]),
            g_dts=self._dt(ax["S"]), g_flt=self._fault(),
            g_pra=f["A"][0], g_poa=f["A"][1], g_cua=f["A"][2], g_prb=f["B"][0], g_pob=f["B"][1], g_cub=f["B"][2],
            g_prc=f["C"][0], g_poc=f["C"][1], g_cuc=f["C"][2], g_prs=f["S"][0], g_pos=f["S"][1], g_cus=f["S"][2],
        )
        return s.to_bytes()

    def _status_2f(self) -> bytes:
        a = self.axes["A"]
        sta = {"reset": 0, "activating": 1}.get(self.phase, 3)
        fault = self._fault()
        s = Status2F(g_act=self.g_act, g_gto=self.g_gto and self.phase == "ready", g_sta=sta, g_obj=self._dt(a),
                     k_flt=(fault >> 4) & 0x0F, g_flt=fault & 0x0F, g_pr=a.requested, g_po=self._count(a.position),
                     g_cu=min(a.current, 255))
        return s.to_bytes() + bytes(BLOCK_BYTES - 6)

    # --- world (fault injection and objects) --------------------------------------------------------------------------

    def inject_fault(self, code: int) -> None:
        if not 0 <= code <= 255:
            raise ValueError(f"fault code must be a byte, got {code}")
        self.injected_fault = code

    def stick(self, finger: str, stuck: bool) -> None:
        self.axes[self._axis(finger)].stuck = stuck

    def place_object(self, position: float, fingers: tuple[str, ...] | None = None) -> None:
        for name in fingers or [n for n in self.axes if n != "S"]:
            self.axes[self._axis(name)].obstacle = float(position)

    def remove_object(self) -> None:
        for a in self.axes.values():
            a.obstacle = None
            if a.state == CONTACT_CLOSING and not a.stuck and a.goal > a.position:
                a.moving, a.state = True, MOVING  # object lost: the finger closes on

    def _axis(self, finger: str) -> str:
        if finger not in self.axes:
            raise ValueError(f"the {self.model} has no finger {finger!r}; it has {sorted(self.axes)}")
        return finger

    def snapshot(self) -> dict[str, object]:
        return {
            "model": self.model, "phase": self.phase, "activated": self.g_act, "mode": self.g_mod,
            "activations": self.activations, "fault": self._fault(),
            "positions": {n: round(a.position, 3) for n, a in self.axes.items()},
            "requested": {n: a.requested for n, a in self.axes.items()},
            "moving": {n: a.moving for n, a in self.axes.items()},
            "command": bytes(self.command).hex(" "),
        }
