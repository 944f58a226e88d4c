"""Pure codec between the Robotiq register blocks and typed values. No I/O.

Two layers:

- raw dataclasses named after the manuals' fields (``Command3F.r_pra``, ``Status3F.g_imc``, ...) <-> bytes / registers,
  exact and lossless;
- the HAL's typed values (:class:`~hal.types.GripperCommand`, :class:`~hal.types.GripperStatus`) <-> raw dataclasses.

Raw counts live only here and in the HAL's 0..255 gripper scale (see :mod:`hal.types`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Union

from hal.config import check_int
from hal.errors import ConfigError, DeviceOperationError
from hal.robotiq import registers as R
from hal.robotiq.faults import fault_info
from hal.types import (
    SCISSOR,
    ActivationState,
    FingerCommand,
    FingerStatus,
    GripperCommand,
    GripperMode,
    GripperStatus,
    MotionState,
    ObjectDetection,
)

_BOOL_FIELDS = frozenset({"r_act", "r_gto", "r_atr", "r_ard", "r_glv", "r_icf", "r_ics", "g_act", "g_gto"})
_TWO_BIT_FIELDS = {"r_mod": 3, "g_mod": 3, "g_imc": 3, "g_sta": 3, "g_dta": 3, "g_dtb": 3, "g_dtc": 3, "g_dts": 3, "g_obj": 3}


def _validate(obj: object, nibbles: frozenset[str] = frozenset()) -> None:
    """Bools are bools; two-bit fields 0..3; ``nibbles`` 0..15; every other field a byte 0..255."""
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if f.name in _BOOL_FIELDS:
            if not isinstance(v, bool):
                raise ConfigError(f.name, f"must be a bool, got {v!r}")
            continue
        hi = 15 if f.name in nibbles else _TWO_BIT_FIELDS.get(f.name, 255)
        check_int(f.name, v, low=0, high=hi)


def _bit(byte: int, n: int) -> bool:
    return bool((byte >> n) & 1)


def _two(byte: int, shift: int) -> int:
    return (byte >> shift) & R.TWO_BITS


def _need(data: bytes, n: int, what: str) -> None:
    if len(data) < n:
        raise DeviceOperationError(f"{what} needs {n} bytes, got {len(data)}: {data.hex(' ')}")


# --- 3-Finger -----------------------------------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class Command3F:
    """The 3F command ("robot output") block, field by field as the manual names them."""

    r_act: bool = False  # activate (1) / reset (0)
    r_mod: int = 0  # grasping mode: 0 basic, 1 pinch, 2 wide, 3 scissor
    r_gto: bool = False  # go to the requested position
    r_atr: bool = False  # automatic release
    r_glv: bool = False  # glove mode (byte 1 bit 0): one open driver only, unverified; kept so the bit round-trips
    r_icf: bool = False  # individual control of fingers A, B, C
    r_ics: bool = False  # individual control of the scissor (ignores rMOD)
    r_pra: int = 0
    r_spa: int = 0
    r_fra: int = 0
    r_prb: int = 0
    r_spb: int = 0
    r_frb: int = 0
    r_prc: int = 0
    r_spc: int = 0
    r_frc: int = 0
    r_prs: int = 0
    r_sps: int = 0
    r_frs: int = 0

    def __post_init__(self) -> None:
        _validate(self)

    def to_bytes(self) -> bytes:
        b = bytearray(R.BLOCK_BYTES)
        b[R.CMD_ACTION] = (self.r_act << R.ACT_BIT) | (self.r_mod << R.MOD_SHIFT) | (self.r_gto << R.GTO_BIT) \
            | (self.r_atr << R.ATR_BIT)
        b[R.CMD_OPTIONS1] = (self.r_glv << R.GLV_BIT) | (self.r_icf << R.ICF_BIT) | (self.r_ics << R.ICS_BIT)
        b[3:15] = bytes((self.r_pra, self.r_spa, self.r_fra, self.r_prb, self.r_spb, self.r_frb,
                         self.r_prc, self.r_spc, self.r_frc, self.r_prs, self.r_sps, self.r_frs))
        return bytes(b)

    @classmethod
    def from_bytes(cls, data: bytes) -> Command3F:
        """Decode a command block (reserved bits are ignored, as the gripper ignores them)."""
        _need(data, R.BLOCK_BYTES, "3F command block")
        a, o = data[R.CMD_ACTION], data[R.CMD_OPTIONS1]
        return cls(r_act=_bit(a, R.ACT_BIT), r_mod=_two(a, R.MOD_SHIFT), r_gto=_bit(a, R.GTO_BIT), r_atr=_bit(a, R.ATR_BIT),
                   r_glv=_bit(o, R.GLV_BIT), r_icf=_bit(o, R.ICF_BIT), r_ics=_bit(o, R.ICS_BIT),
                   r_pra=data[3], r_spa=data[4], r_fra=data[5], r_prb=data[6], r_spb=data[7], r_frb=data[8],
                   r_prc=data[9], r_spc=data[10], r_frc=data[11], r_prs=data[12], r_sps=data[13], r_frs=data[14])

    def to_words(self) -> tuple[int, ...]:
        return tuple(R.bytes_to_words(self.to_bytes()))

    @classmethod
    def from_words(cls, words: list[int] | tuple[int, ...]) -> Command3F:
        return cls.from_bytes(R.words_to_bytes(words))


@dataclass(frozen=True, kw_only=True)
class Status3F:
    """The 3F status ("robot input") block, field by field as the manual names them."""

    g_act: bool = False  # activation echo
    g_mod: int = 0  # mode echo
    g_gto: bool = False  # go-to echo
    g_imc: int = 0  # 0 reset / auto-release, 1 activating, 2 mode change, 3 activation and mode change complete
    g_sta: int = 0  # 0 moving, 1 one or two fingers stopped early, 2 all stopped early, 3 all at the requested position
    g_dta: int = 0  # object detection per finger: 0 moving, 1 contact opening, 2 contact closing, 3 at position
    g_dtb: int = 0
    g_dtc: int = 0
    g_dts: int = 0
    g_flt: int = 0  # fault code (see faults.FAULTS_3F)
    g_pra: int = 0  # requested position echo, actual position, current (raw) per finger
    g_poa: int = 0
    g_cua: int = 0
    g_prb: int = 0
    g_pob: int = 0
    g_cub: int = 0
    g_prc: int = 0
    g_poc: int = 0
    g_cuc: int = 0
    g_prs: int = 0
    g_pos: int = 0
    g_cus: int = 0

    def __post_init__(self) -> None:
        _validate(self)

    def to_bytes(self) -> bytes:
        b = bytearray(R.BLOCK_BYTES)
        b[R.ST_GRIPPER] = self.g_act | (self.g_mod << R.MOD_SHIFT) | (self.g_gto << R.GTO_BIT) \
            | (self.g_imc << R.IMC_SHIFT) | (self.g_sta << R.STA_SHIFT_3F)
        b[R.ST_OBJECT] = self.g_dta | (self.g_dtb << 2) | (self.g_dtc << 4) | (self.g_dts << 6)
        b[R.ST_FAULT] = self.g_flt
        b[3:15] = bytes((self.g_pra, self.g_poa, self.g_cua, self.g_prb, self.g_pob, self.g_cub,
                         self.g_prc, self.g_poc, self.g_cuc, self.g_prs, self.g_pos, self.g_cus))
        return bytes(b)

    @classmethod
    def from_bytes(cls, data: bytes) -> Status3F:
        _need(data, 15, "3F status block")
        g, o = data[R.ST_GRIPPER], data[R.ST_OBJECT]
        return cls(g_act=_bit(g, R.ACT_BIT), g_mod=_two(g, R.MOD_SHIFT), g_gto=_bit(g, R.GTO_BIT),
                   g_imc=_two(g, R.IMC_SHIFT), g_sta=_two(g, R.STA_SHIFT_3F),
                   g_dta=_two(o, 0), g_dtb=_two(o, 2), g_dtc=_two(o, 4), g_dts=_two(o, 6), g_flt=data[R.ST_FAULT],
                   g_pra=data[3], g_poa=data[4], g_cua=data[5], g_prb=data[6], g_pob=data[7], g_cub=data[8],
                   g_prc=data[9], g_poc=data[10], g_cuc=data[11], g_prs=data[12], g_pos=data[13], g_cus=data[14])

    def to_words(self) -> tuple[int, ...]:
        return tuple(R.bytes_to_words(self.to_bytes()))

    @classmethod
    def from_words(cls, words: list[int] | tuple[int, ...]) -> Status3F:
        return cls.from_bytes(R.words_to_bytes(words))


# --- 2F-85 / 2F-140 -----------------------------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class Command2F:
    """The 2F command block (six meaningful bytes)."""

    r_act: bool = False
    r_gto: bool = False
    r_atr: bool = False
    r_ard: bool = False  # auto-release direction: 1 open, 0 close
    r_pr: int = 0
    r_sp: int = 0
    r_fr: int = 0

    def __post_init__(self) -> None:
        _validate(self)

    def to_bytes(self) -> bytes:
        a = (self.r_act << R.ACT_BIT) | (self.r_gto << R.GTO_BIT) | (self.r_atr << R.ATR_BIT) | (self.r_ard << R.ARD_BIT)
        return bytes((a, 0, 0, self.r_pr, self.r_sp, self.r_fr))

    @classmethod
    def from_bytes(cls, data: bytes) -> Command2F:
        _need(data, 6, "2F command block")
        a = data[0]
        return cls(r_act=_bit(a, R.ACT_BIT), r_gto=_bit(a, R.GTO_BIT), r_atr=_bit(a, R.ATR_BIT), r_ard=_bit(a, R.ARD_BIT),
                   r_pr=data[3], r_sp=data[4], r_fr=data[5])

    def to_words(self) -> tuple[int, ...]:
        return tuple(R.bytes_to_words(self.to_bytes()))

    @classmethod
    def from_words(cls, words: list[int] | tuple[int, ...]) -> Command2F:
        return cls.from_bytes(R.words_to_bytes(words))


@dataclass(frozen=True, kw_only=True)
class Status2F:
    """The 2F status block (six meaningful bytes)."""

    g_act: bool = False
    g_gto: bool = False
    g_sta: int = 0  # 0 reset, 1 activation in progress, 3 activation complete
    g_obj: int = 0  # 0 moving, 1 contact opening, 2 contact closing, 3 at position (or object lost)
    k_flt: int = 0  # controller fault (high nibble of byte 2)
    g_flt: int = 0  # gripper fault (low nibble of byte 2)
    g_pr: int = 0
    g_po: int = 0
    g_cu: int = 0

    def __post_init__(self) -> None:
        _validate(self, frozenset({"k_flt", "g_flt"}))

    def to_bytes(self) -> bytes:
        a = self.g_act | (self.g_gto << R.GTO_BIT) | (self.g_sta << R.STA_SHIFT_2F) | (self.g_obj << R.OBJ_SHIFT_2F)
        return bytes((a, 0, (self.k_flt << 4) | self.g_flt, self.g_pr, self.g_po, self.g_cu))

    @classmethod
    def from_bytes(cls, data: bytes) -> Status2F:
        _need(data, 6, "2F status block")
        a = data[0]
        return cls(g_act=_bit(a, R.ACT_BIT), g_gto=_bit(a, R.GTO_BIT), g_sta=_two(a, R.STA_SHIFT_2F),
                   g_obj=_two(a, R.OBJ_SHIFT_2F), k_flt=data[2] >> 4, g_flt=data[2] & 0x0F,
                   g_pr=data[3], g_po=data[4], g_cu=data[5])

    def to_words(self) -> tuple[int, ...]:
        return tuple(R.bytes_to_words(self.to_bytes()))

    @classmethod
    def from_words(cls, words: list[int] | tuple[int, ...]) -> Status2F:
        return cls.from_bytes(R.words_to_bytes(words))


RawCommand = Union[Command3F, Command2F]
RawStatus = Union[Status3F, Status2F]


def _check_model(model: str) -> None:
    if model not in R.MODELS:
        raise ConfigError("model", f"must be one of {list(R.MODELS)}, got {model!r}")


# --- HAL <-> raw: commands ----------------------------------------------------------------------------------------------

def command_to_raw(cmd: GripperCommand, model: str, *, auto_release_open: bool = True) -> RawCommand:
    """The register fields of ``cmd`` for ``model``. The 2F accepts only basic mode and all-finger control."""
    _check_model(model)
    f = cmd.fingers
    if model == "2f":
        if cmd.mode != GripperMode.BASIC:
            raise ConfigError("mode", f"the 2F has no grasping modes, got {cmd.mode.name.lower()}")
        if cmd.individual_fingers or cmd.individual_scissor:
            raise ConfigError("fingers", "the 2F has one finger axis: no individual finger or scissor control")
        return Command2F(r_act=cmd.activate, r_gto=cmd.go, r_atr=cmd.auto_release, r_ard=auto_release_open,
                         r_pr=f.position, r_sp=f.speed, r_fr=f.force)
    b = cmd.finger_b or FingerCommand(position=0, speed=0, force=0)
    c = cmd.finger_c or FingerCommand(position=0, speed=0, force=0)
    s = cmd.scissor or FingerCommand(position=0, speed=0, force=0)
    return Command3F(r_act=cmd.activate, r_mod=int(cmd.mode), r_gto=cmd.go, r_atr=cmd.auto_release,
                     r_icf=cmd.individual_fingers, r_ics=cmd.individual_scissor,
                     r_pra=f.position, r_spa=f.speed, r_fra=f.force,
                     r_prb=b.position, r_spb=b.speed, r_frb=b.force,
                     r_prc=c.position, r_spc=c.speed, r_frc=c.force,
                     r_prs=s.position, r_sps=s.speed, r_frs=s.force)


def raw_to_command(raw: RawCommand) -> GripperCommand:
    """The typed command a raw block asks for (registers unused by the block's options are dropped)."""
    if isinstance(raw, Command2F):
        return GripperCommand(fingers=FingerCommand(position=raw.r_pr, speed=raw.r_sp, force=raw.r_fr),
                              activate=raw.r_act, go=raw.r_gto, auto_release=raw.r_atr)
    return GripperCommand(
        fingers=FingerCommand(position=raw.r_pra, speed=raw.r_spa, force=raw.r_fra),
        mode=GripperMode(raw.r_mod), activate=raw.r_act, go=raw.r_gto, auto_release=raw.r_atr,
        finger_b=FingerCommand(position=raw.r_prb, speed=raw.r_spb, force=raw.r_frb) if raw.r_icf else None,
        finger_c=FingerCommand(position=raw.r_prc, speed=raw.r_spc, force=raw.r_frc) if raw.r_icf else None,
        scissor=FingerCommand(position=raw.r_prs, speed=raw.r_sps, force=raw.r_frs) if raw.r_ics else None,
    )


def command_words(cmd: GripperCommand, model: str, *, auto_release_open: bool = True, full: bool = False) -> tuple[int, ...]:
    """Registers to write for ``cmd``: by default only the prefix the command uses (3 registers = bytes 0-5 unless
    individual finger control needs bytes 6-11 or scissor control bytes 12-14), which is what the manual's example
    frames write and keeps the frame short. ``full`` gives the whole block."""
    raw = command_to_raw(cmd, model, auto_release_open=auto_release_open)
    words = raw.to_words()
    if full or model == "2f":
        return words
    if cmd.individual_scissor:
        return words
    if cmd.individual_fingers:
        return words[:6]
    return words[:3]


# --- HAL <-> raw: status ------------------------------------------------------------------------------------------------

def decode_status(model: str, words: list[int] | tuple[int, ...], *, timestamp_s: float = 0.0) -> GripperStatus:
    """Typed status from the registers read at the status block."""
    _check_model(model)
    data = R.words_to_bytes(words)
    if model == "2f":
        return status_from_raw(Status2F.from_bytes(data), timestamp_s=timestamp_s)
    return status_from_raw(Status3F.from_bytes(data), timestamp_s=timestamp_s)


def _motion_from_obj(g_obj: int) -> MotionState:
    # 2F: gOBJ 0 moving; 1/2 stopped on contact (one axis: "all" fingers); 3 at the requested position.
    return (MotionState.MOVING, MotionState.ALL_STOPPED, MotionState.ALL_STOPPED, MotionState.AT_TARGET)[g_obj]


def status_from_raw(raw: RawStatus, *, timestamp_s: float = 0.0) -> GripperStatus:
    if isinstance(raw, Status2F):
        return GripperStatus(
            model="2f", activated=raw.g_act, mode=GripperMode.BASIC, go=raw.g_gto,
            activation=ActivationState(raw.g_sta), motion=_motion_from_obj(raw.g_obj),
            fingers={"A": FingerStatus(requested=raw.g_pr, position=raw.g_po, current_raw=raw.g_cu,
                                       object=ObjectDetection(raw.g_obj))},
            fault=fault_info("2f", (raw.k_flt << 4) | raw.g_flt), timestamp_s=timestamp_s,
        )
    return GripperStatus(
        model="3f", activated=raw.g_act, mode=GripperMode(raw.g_mod), go=raw.g_gto,
        activation=ActivationState(raw.g_imc), motion=MotionState(raw.g_sta),
        fingers={
            "A": FingerStatus(requested=raw.g_pra, position=raw.g_poa, current_raw=raw.g_cua, object=ObjectDetection(raw.g_dta)),
            "B": FingerStatus(requested=raw.g_prb, position=raw.g_pob, current_raw=raw.g_cub, object=ObjectDetection(raw.g_dtb)),
            "C": FingerStatus(requested=raw.g_prc, position=raw.g_poc, current_raw=raw.g_cuc, object=ObjectDetection(raw.g_dtc)),
            SCISSOR: FingerStatus(requested=raw.g_prs, position=raw.g_pos, current_raw=raw.g_cus,
                                  object=ObjectDetection(raw.g_dts)),
        },
        fault=fault_info("3f", raw.g_flt), timestamp_s=timestamp_s,
    )


def status_to_raw(status: GripperStatus) -> RawStatus:
    """The registers a typed status came from (inverse of :func:`status_from_raw`)."""
    f = status.fingers
    if status.model == "2f":
        a = f["A"]
        return Status2F(g_act=status.activated, g_gto=status.go, g_sta=int(status.activation), g_obj=int(a.object),
                        k_flt=status.fault.code >> 4, g_flt=status.fault.code & 0x0F,
                        g_pr=a.requested, g_po=a.position, g_cu=a.current_raw)
    return Status3F(
        g_act=status.activated, g_mod=int(status.mode), g_gto=status.go, g_imc=int(status.activation),
        g_sta=int(status.motion), g_dta=int(f["A"].object), g_dtb=int(f["B"].object), g_dtc=int(f["C"].object),
        g_dts=int(f[SCISSOR].object), g_flt=status.fault.code,
        g_pra=f["A"].requested, g_poa=f["A"].position, g_cua=f["A"].current_raw,
        g_prb=f["B"].requested, g_pob=f["B"].position, g_cub=f["B"].current_raw,
        g_prc=f["C"].requested, g_poc=f["C"].position, g_cuc=f["C"].current_raw,
        g_prs=f[SCISSOR].requested, g_pos=f[SCISSOR].position, g_cus=f[SCISSOR].current_raw,
    )
