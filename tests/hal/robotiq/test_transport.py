"""The pymodbus transport against the emulator over a pty: bounded retries, clear errors, reconnect after unplug."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Callable, Iterator

import pytest

from hal.errors import ConfigError, DeviceInitError, DeviceOperationError, DeviceTimeoutError, NotConnectedError
from hal.robotiq import rtu, transport
from hal.robotiq.emulator import EmulatorConfig, RobotiqEmulator
from hal.robotiq.transport import ModbusRtuTransport

STATUS, COMMAND = 0x07D0, 0x03E8
RETRIES = 2
TIMEOUT_S = 0.2


@pytest.fixture
def emu() -> Iterator[RobotiqEmulator]:
    e = RobotiqEmulator("3f", config=EmulatorConfig.fast())
    e.serve_pty()
    yield e
    e.close()


@pytest.fixture
def make() -> Iterator[Callable[..., ModbusRtuTransport]]:
    made: list[ModbusRtuTransport] = []

    def factory(port: str, **kw: object) -> ModbusRtuTransport:
        # 0.2 s: generous for a shared, loaded test machine (attempts are counted exactly below); replies take < 1 ms
        args: dict = {"slave_id": 9, "baudrate": 115200, "timeout_s": TIMEOUT_S, "retries": RETRIES} | kw
        t = ModbusRtuTransport(port=port, **args)
        t.open()
        made.append(t)
        return t

    yield factory
    for t in made:
        t.close()


def test_installed_pymodbus_takes_device_id() -> None:
    assert transport._UNIT_KW == "device_id"  # pymodbus >= 3.10; older ones take slave=


@pytest.mark.parametrize("receive_mode", ["select", "pymodbus"])
def test_read_and_write(emu: RobotiqEmulator, make: Callable[..., ModbusRtuTransport], receive_mode: str) -> None:
    assert emu.port
    t = make(emu.port, receive_mode=receive_mode)
    assert len(t.read_registers(STATUS, 8)) == 8
    t.write_registers(COMMAND, [0x0100, 0, 0])
    assert t.read_registers(COMMAND, 3) == [0x0100, 0, 0]
    assert emu.request_log()[1] == bytes.fromhex("09 10 03 E8 00 03 06 01 00 00 00 00 00 72 E1")  # pymodbus sent the manual frame
    assert t.stats.transactions == 3 and t.stats.retries == 0 and t.stats.failures == 0


@pytest.mark.parametrize("inject", ["corrupt_next_replies", "truncate_next_replies"])
def test_bad_replies_are_retried_up_to_the_limit(emu: RobotiqEmulator, make: Callable[..., ModbusRtuTransport],
                                                 inject: str) -> None:
    assert emu.port
    t = make(emu.port)
    getattr(emu, inject)(RETRIES)
    assert len(t.read_registers(STATUS, 8)) == 8
    assert t.stats.retries == RETRIES
    getattr(emu, inject)(RETRIES + 1)
    with pytest.raises(DeviceTimeoutError) as info:
        t.read_registers(STATUS, 8)
    msg = str(info.value)
    assert f"after {RETRIES + 1} attempt(s) on {emu.port}" in msg and "no valid reply frame" in msg and "slave 9" in msg
    assert emu.counters()["frames"] == 1 + RETRIES + 1 + RETRIES  # every attempt reached the wire, none more
    assert len(t.read_registers(STATUS, 8)) == 8  # and the next transaction is clean


def test_silence_is_a_timeout_naming_the_port(emu: RobotiqEmulator, make: Callable[..., ModbusRtuTransport]) -> None:
    assert emu.port
    t = make(emu.port)
    emu.go_silent()
    with pytest.raises(DeviceTimeoutError, match="no reply within 0.2 s") as info:
        t.write_registers(COMMAND, [0x0100])
    assert emu.port in str(info.value) and "115200" in str(info.value) and info.value.hint
    assert emu.counters()["ignored_silent"] == RETRIES + 1
    emu.come_back()
    t.write_registers(COMMAND, [0x0100])
    assert t.stats.failures == 1 and t.stats.transactions == 1


def test_busy_exception_is_retried_illegal_address_is_not(emu: RobotiqEmulator,
                                                          make: Callable[..., ModbusRtuTransport]) -> None:
    assert emu.port
    t = make(emu.port)
    emu.exception_next_replies(RETRIES, rtu.DEVICE_BUSY)
    assert len(t.read_registers(STATUS, 8)) == 8
    emu.exception_next_replies(RETRIES + 1, rtu.DEVICE_BUSY)
    with pytest.raises(DeviceOperationError, match="exception response 6") as info:
        t.read_registers(STATUS, 8)
    assert not isinstance(info.value, DeviceTimeoutError)
    before = emu.counters()["frames"]
    with pytest.raises(DeviceOperationError, match="exception response 2 .*not retried"):
        t.read_registers(0x0100, 2)
    assert emu.counters()["frames"] == before + 1


def test_wrong_slave_id_times_out(emu: RobotiqEmulator, make: Callable[..., ModbusRtuTransport]) -> None:
    assert emu.port
    t = make(emu.port, slave_id=10, retries=0)
    with pytest.raises(DeviceTimeoutError, match="slave 10"):
        t.read_registers(STATUS, 8)
    assert emu.counters()["other_slave"] == 1


def test_open_errors_say_what_to_do(emu: RobotiqEmulator, make: Callable[..., ModbusRtuTransport], tmp_path) -> None:
    missing = str(tmp_path / "ttyUSB9")
    with pytest.raises(DeviceInitError, match="does not exist") as info:
        make(missing)
    assert missing in str(info.value)
    assert emu.port
    holder = os.open(emu.port, os.O_RDWR | os.O_NOCTTY)  # another opener holding the lock, as another process would
    try:
        fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(DeviceInitError, match="in use"):
            make(emu.port)
    finally:
        os.close(holder)
    make(emu.port)
    if os.geteuid() != 0:
        locked = tmp_path / "ttyS9"
        locked.write_bytes(b"")
        locked.chmod(0)
        with pytest.raises(DeviceInitError, match="dialout"):
            make(str(locked))


def test_closed_transport_refuses(emu: RobotiqEmulator, make: Callable[..., ModbusRtuTransport]) -> None:
    assert emu.port
    t = make(emu.port)
    t.close()
    t.close()
    with pytest.raises(NotConnectedError):
        t.read_registers(STATUS, 8)


def test_unplug_fails_clearly_and_replug_reconnects(emu: RobotiqEmulator, make: Callable[..., ModbusRtuTransport]) -> None:
    assert emu.port
    t = make(emu.port)
    t.read_registers(STATUS, 8)
    emu.unplug()
    with pytest.raises(DeviceOperationError) as info:
        t.read_registers(STATUS, 8)
    msg = str(info.value)
    assert "link lost" in msg and "port unavailable" in msg and "No such file" in msg and "(x2)" in msg
    assert info.value.hint is not None and "USB adapter" in info.value.hint
    assert not t.port_present
    with pytest.raises(DeviceOperationError, match=r"port unavailable .*\(x3\)"):
        t.read_registers(STATUS, 8)
    emu.replug()
    assert len(t.read_registers(STATUS, 8)) == 8
    assert t.stats.reconnects == 1 and t.port_present and t.is_open


def test_slaves_on_one_bus_share_the_port(make: Callable[..., ModbusRtuTransport]) -> None:
    first = RobotiqEmulator("3f", slave_id=9, config=EmulatorConfig.fast())
    second = RobotiqEmulator("2f", slave_id=10, config=EmulatorConfig.fast())
    port = first.serve_pty()
    first.share_bus(second)  # a 2F as slave 10 on the same RS-485 bus
    try:
        a, b = make(port, slave_id=9), make(port, slave_id=10, timeout_s=0.1)
        b.write_registers(COMMAND, [0x0100, 0, 0])
        assert a.read_registers(COMMAND, 3) == [0, 0, 0] and b.read_registers(COMMAND, 3) == [0x0100, 0, 0]
        assert second.counters()["replies"] == 2 and first.counters()["replies"] == 1
        with pytest.raises(ConfigError, match="same"):
            make(port, slave_id=11, baudrate=9600)
        a.close()
        assert b.read_registers(COMMAND, 3) == [0x0100, 0, 0]  # the port stays open for the other slave
        b.close()
        assert not b.is_open and not b.port_present
    finally:
        first.close()
