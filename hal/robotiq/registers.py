"""Robotiq Modbus RTU register map: pure data, no I/O.

Sources (see ``../shared/reference/hardware-facts.md``): the Robotiq 3-Finger manual (command block at 0x03E8, status block at
0x07D0, 16 bytes = 8 registers each, even byte in the high half of a register) and the 2F-85/140 manual (same blocks, six
meaningful bytes). Byte offsets and bit positions below are the manuals' tables, written once so the codec and the emulator
share them.
"""

from __future__ import annotations

from typing import Final, Literal

Model = Literal["3f", "2f"]
MODELS: Final[tuple[Model, ...]] = ("3f", "2f")

# --- link (both models) -----------------------------------------------------------------------------------------------
DEFAULT_SLAVE_ID: Final = 9
DEFAULT_BAUDRATE: Final = 115200
BITS_PER_CHAR: Final = 10  # 8N1: start + 8 data + stop
GRIPPER_UPDATE_HZ: Final = 200.0  # the gripper refreshes its registers at 200 Hz (3F manual)
MIN_COMMAND_INTERVAL_S: Final = 0.005  # the 2018 3F manual asks for >= 5 ms between FC23 commands

# --- blocks -------------------------------------------------------------------------------------------------------------
COMMAND_ADDRESS: Final = 0x03E8  # "robot output" registers: what the gripper is asked to do
STATUS_ADDRESS: Final = 0x07D0  # "robot input" registers: what the gripper reports
BLOCK_BYTES: Final = 16
BLOCK_REGISTERS: Final = 8

# Registers the driver reads (status) per model: the 3F uses the whole block, the 2F six bytes.
STATUS_REGISTERS: Final[dict[str, int]] = {"3f": 8, "2f": 3}
# Registers of a full command per model (the driver writes a prefix when the rest is unused, see codec.command_words).
COMMAND_REGISTERS: Final[dict[str, int]] = {"3f": 8, "2f": 3}

# --- Modbus function codes -------------------------------------------------------------------------------------------
FC_READ_HOLDING: Final = 0x03  # status read documented for both models (open drivers use it on the 2F too)
FC_READ_INPUT: Final = 0x04  # the 2F manual's status example; not documented for the 3F over RTU
FC_WRITE_SINGLE: Final = 0x06
FC_WRITE_MULTIPLE: Final = 0x10
FC_READ_WRITE_MULTIPLE: Final = 0x17  # FC23, added in the 2018 3F manual

# --- 3F command bytes ---------------------------------------------------------------------------------------------------
CMD_ACTION: Final = 0  # action request
CMD_OPTIONS1: Final = 1  # gripper options 1
CMD_OPTIONS2: Final = 2  # reserved, 0
CMD_FINGER_A: Final = 3  # rPRA, rSPA, rFRA (or all fingers)
CMD_FINGER_B: Final = 6  # rPRB, rSPB, rFRB (with rICF)
CMD_FINGER_C: Final = 9  # rPRC, rSPC, rFRC (with rICF)
CMD_SCISSOR: Final = 12  # rPRS, rSPS, rFRS (with rICS)

ACT_BIT: Final = 0  # rACT: 1 activate, 0 reset
MOD_SHIFT: Final = 1  # rMOD bits 1-2 (3F only)
MOD_MASK: Final = 0b11
GTO_BIT: Final = 3  # rGTO: go to the requested position
ATR_BIT: Final = 4  # rATR: automatic release
ARD_BIT: Final = 5  # rARD (2F only): auto-release direction, 1 = open

GLV_BIT: Final = 0  # rGLV glove mode (byte 1): one open driver only, unverified against a manual
ICF_BIT: Final = 2  # rICF individual control of fingers (byte 1)
ICS_BIT: Final = 3  # rICS individual control of scissor (byte 1)

# Bits of the command block that the manuals reserve (must be written 0).
CMD_RESERVED_MASK_3F: Final[dict[int, int]] = {0: 0b1110_0000, 1: 0b1111_0010, 2: 0xFF, 15: 0xFF}
CMD_RESERVED_MASK_2F: Final[dict[int, int]] = {0: 0b1100_0110, 1: 0xFF, 2: 0xFF}

# --- 3F status bytes ----------------------------------------------------------------------------------------------------
ST_GRIPPER: Final = 0  # gACT bit0, gMOD bits1-2, gGTO bit3, gIMC bits4-5, gSTA bits6-7
ST_OBJECT: Final = 1  # gDTA, gDTB, gDTC, gDTS: two bits each from bit0
ST_FAULT: Final = 2  # gFLT (2F: kFLT high nibble | gFLT low nibble)
ST_FINGER_A: Final = 3  # gPRA, gPOA, gCUA
ST_FINGER_B: Final = 6
ST_FINGER_C: Final = 9
ST_SCISSOR: Final = 12

IMC_SHIFT: Final = 4  # 3F gIMC
STA_SHIFT_3F: Final = 6  # 3F gSTA
STA_SHIFT_2F: Final = 4  # 2F gSTA (activation status)
OBJ_SHIFT_2F: Final = 6  # 2F gOBJ
TWO_BITS: Final = 0b11

# Finger letters in block order (A is the middle finger, opposite B and C: 3F manual lettering).
FINGER_OFFSETS_CMD: Final[dict[str, int]] = {"A": CMD_FINGER_A, "B": CMD_FINGER_B, "C": CMD_FINGER_C, "S": CMD_SCISSOR}
FINGER_OFFSETS_ST: Final[dict[str, int]] = {"A": ST_FINGER_A, "B": ST_FINGER_B, "C": ST_FINGER_C, "S": ST_SCISSOR}
OBJECT_SHIFTS: Final[dict[str, int]] = {"A": 0, "B": 2, "C": 4, "S": 6}


def bytes_to_words(data: bytes) -> list[int]:
    """Pack bytes into 16-bit registers, the even byte in the high half (both manuals)."""
    if len(data) % 2:
        data = data + b"\x00"
    return [(data[i] << 8) | data[i + 1] for i in range(0, len(data), 2)]


def words_to_bytes(words: list[int] | tuple[int, ...]) -> bytes:
    """Unpack 16-bit registers into bytes, high half first."""
    out = bytearray()
    for w in words:
        if not 0 <= int(w) <= 0xFFFF:
            raise ValueError(f"register value out of range: {w!r}")
        out += bytes(((int(w) >> 8) & 0xFF, int(w) & 0xFF))
    return bytes(out)
