"""The bridge emulator's slcan adapter speaks the Lawicel commands python-can and other tools send."""

from __future__ import annotations

import os
import select
import time

from hal.takktile.emulator_can import TakkTileBridgeEmulator


def exchange(fd: int, text: bytes, timeout_s: float = 1.0) -> bytes:
    os.write(fd, text)
    out = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not out.endswith((b"\r", b"\a")):
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            out += os.read(fd, 256)
    return out


def test_slcan_commands() -> None:
    with TakkTileBridgeEmulator(slcan_pty=True, stream_on_boot=False) as bridge:
        fd = os.open(bridge.port, os.O_RDWR | os.O_NOCTTY)
        try:
            assert exchange(fd, b"V\r") == b"V1013\r"
            assert exchange(fd, b"S8\r") == b"\r"
            assert exchange(fd, b"O\r") == b"\r"
            assert exchange(fd, b"?\r") == b"\a"
            # a START command to the bridge (id 0x541, opcode 1, 50 Hz): the adapter acks, the bridge streams
            assert exchange(fd, b"t5413013200\r").startswith(b"z\r")
            time.sleep(0.2)
            data = os.read(fd, 65536)
            assert b"t548" in data and b"t544" in data
            assert bridge.stats()["streaming"] and bridge.rate_hz == 50.0
            assert exchange(fd, b"C\r").endswith(b"\r")
        finally:
            os.close(fd)
