"""Modbus RTU transport on pymodbus's synchronous serial client, with explicit timeouts and bounded retries.

This is the one place where pymodbus and pyserial are touched: their exceptions and pymodbus's in-band errors
(``isError()`` exception responses) are translated here, once, into :mod:`hal.errors` with ``raise ... from``.

- Every attempt waits at most ``timeout_s`` for a reply; a transaction makes ``retries + 1`` attempts, so it raises within
  about ``(retries + 1) * timeout_s`` whatever the device does (silent, garbled, half a frame, busy).
- Retries are ours, not pymodbus's (its client runs with ``retries=0``), so each failed attempt's reason is kept and the
  final error says what was tried: no reply, bytes without a valid frame (bad CRC or short frame), an exception code,
  a lost port.
- Exception responses 1-3 (illegal function / address / value) are not retried: the request itself is wrong.
- A port that disappears (USB adapter unplugged) closes the client; the next transaction reopens it, so the driver
  reconnects without restarting the process. Reopening never touches the gripper's state.
- Several slaves on one port (grippers on one RS-485 bus, distinct slave ids) share one port and client in a process
  (reference-counted, transactions serialised). The port is locked exclusively, so another process gets "in use".
- Receive: pymodbus's sync serial client polls the port every 1 ms and waits one more poll for the frame to settle, which
  costs 2-3 ms per transaction. ``receive_mode="select"`` (default) overrides only ``recv`` to block in ``select()`` until
  bytes arrive and hands pymodbus what is there; pymodbus's RTU framer already handles partial frames. pymodbus is pinned
  to <3.17 in pyproject, and this override is tested against the installed version.
"""

from __future__ import annotations

import errno
import inspect
import logging
import os
import select
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import serial
from pymodbus.client import ModbusSerialClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.framer import FramerType
from pymodbus.pdu import ModbusPDU

from hal.errors import ConfigError, DeviceInitError, DeviceOperationError, DeviceTimeoutError, NotConnectedError
from hal.robotiq.registers import FC_READ_HOLDING, FC_READ_INPUT, FC_WRITE_MULTIPLE
from hal.robotiq.rtu import EXCEPTION_NAMES, ILLEGAL_DATA_ADDRESS, ILLEGAL_DATA_VALUE, ILLEGAL_FUNCTION

logger = logging.getLogger(__name__)

T = TypeVar("T")

# pymodbus renamed the unit keyword across 3.x (unit= -> slave= -> device_id= in 3.10): pick what the installed one takes.
_UNIT_KW = "device_id" if "device_id" in inspect.signature(ModbusSerialClient.read_holding_registers).parameters else "slave"

_NOT_RETRIED = (ILLEGAL_FUNCTION, ILLEGAL_DATA_ADDRESS, ILLEGAL_DATA_VALUE)
_COMMS_HINT = ("check power (24 V), the RS-485 wiring (A/B), the baud rate (115200 8N1) and the slave id (9 by default); "
               "see docs/robotiq.md")
_PORT_HINT = ("the serial port went away: check the USB adapter and its cable; the driver reopens the port by itself "
              "when it is back (no restart needed)")


class _WriteTimeout(ModbusException):
    """The port did not take the request within the timeout (a stuck adapter or flow control)."""


class _SelectSerialClient(ModbusSerialClient):
    """pymodbus's serial client with ``send`` and ``recv`` built on select():

    - ``recv`` wakes on the first byte instead of polling every millisecond, and hands pymodbus whatever has arrived (its
      RTU framer assembles partial frames). Bytes already buffered are taken even after the deadline, so a host that was
      descheduled past the timeout does not discard a reply that arrived in time.
    - ``send`` writes the non-blocking fd in a select() loop. pyserial's write() raises "Write timeout" when the write
      *succeeded* but the process was descheduled longer than the write timeout; pymodbus turns that into a
      ConnectionException, which would read as a lost link.
    """

    _rx_deadline: float = 0.0

    def send(self, request: bytes, addr: tuple[Any, ...] | None = None) -> int:
        sock = self.socket
        if sock is None:
            raise ConnectionException(str(self))
        timeout = self.comm_params.timeout_connect
        try:
            fd = sock.fileno()
        except (AttributeError, ValueError, OSError):  # a pyserial URL handler without a file descriptor
            self._rx_deadline = time.monotonic() + timeout
            return super().send(request, addr)
        try:
            waiting = sock.in_waiting
            if waiting:  # a late reply to an earlier, timed-out attempt: not the answer to this request
                stale = sock.read(waiting)
                logger.debug("%s: dropped %d stale bytes before sending: %s", self, len(stale), bytes(stale).hex(" "))
            deadline = time.monotonic() + timeout
            view = memoryview(request)
            while view:
                try:
                    view = view[os.write(fd, view):]
                except BlockingIOError:
                    pass
                if view:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or not select.select([], [fd], [], remaining)[1]:
                        raise _WriteTimeout(f"the port took {len(request) - len(view)} of {len(request)} bytes "
                                            f"within {timeout:g} s")
        except OSError:  # serial.SerialException is an OSError: port gone (EIO), adapter unplugged
            self.close()
            raise ConnectionException(f"{self}: serial port lost") from None
        self._rx_deadline = time.monotonic() + timeout
        return len(request)

    def recv(self, size: int | None) -> bytes:
        sock = self.socket
        if sock is None:
            raise ConnectionException(str(self))
        try:
            fd = sock.fileno()
        except (AttributeError, ValueError, OSError):
            return super().recv(size)
        try:
            remaining = max(self._rx_deadline - time.monotonic(), 0.0)
            ready, _, _ = select.select([fd], [], [], remaining)
            if not ready:
                return b""
            # At least one byte is there (or the port hung up, which read() reports as an error).
            return bytes(sock.read(max(sock.in_waiting, 1)))
        except OSError:
            self.close()
            raise ConnectionException(f"{self}: serial port lost") from None


@dataclass
class TransportStats:
    """Counters of one transport (for logs, health endpoints and the benchmark)."""

    transactions: int = 0  # transactions that succeeded
    failures: int = 0  # transactions that raised after all attempts
    retries: int = 0  # extra attempts used (by successful and failed transactions)
    reconnects: int = 0  # times the port was reopened after it was lost
    last_error: str = ""


def _open_hint(exc: serial.SerialException, port: str) -> str:
    code = getattr(exc, "errno", None)
    if code == errno.ENOENT:
        return f"{port} does not exist: check the USB adapter and cable; list ports with `ls -l /dev/serial/by-id/`"
    if code in (errno.EACCES, errno.EPERM):
        return "permission denied: add your user to the 'dialout' group (sudo usermod -aG dialout $USER, then log in again)"
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK):
        return f"{port} is in use by another process (another driver instance?): `fuser -v {port}`"
    return "check the port name and that it is a serial device"


def _latency_timer_ms(port: str) -> int | None:
    """The FTDI/usb-serial latency timer of ``port`` (sysfs), if it has one."""
    name = os.path.basename(os.path.realpath(port))
    path = f"/sys/bus/usb-serial/devices/{name}/latency_timer"
    try:
        with open(path, encoding="ascii") as fh:
            return int(fh.read().strip())
    except (OSError, ValueError):
        return None


class _Bus:
    """One serial port and its pymodbus client, shared by every transport (one per slave id) on it in this process.

    RS-485 is a multi-drop bus: several grippers with distinct slave ids can hang on one adapter. The port is opened with
    an exclusive lock (a second *process* gets "in use"), so drivers in one process share it through this object, which is
    reference-counted and serialises their transactions.
    """

    def __init__(self, *, port: str, baudrate: int, receive_mode: str, low_latency: bool) -> None:
        self.port = port
        self.baudrate = baudrate
        self.receive_mode = receive_mode
        self.low_latency = low_latency
        client_class = _SelectSerialClient if receive_mode == "select" else ModbusSerialClient
        self.client = client_class(
            port, framer=FramerType.RTU, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
            timeout=1.0, retries=0, reconnect_delay=0, trace_packet=self._trace,
        )
        self.client.set_max_no_responses(1 << 30)  # failures are counted by the transports; pymodbus must not "close"
        self.lock = threading.RLock()
        self.users = 0
        self.rx_bytes = 0

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            self.rx_bytes = max(self.rx_bytes, len(data))
        return data

    @property
    def present(self) -> bool:
        return self.client.socket is not None

    def open_port(self, *, initial: bool, label: str) -> None:
        try:
            ser = serial.serial_for_url(
                self.port, baudrate=self.baudrate, bytesize=8, parity="N", stopbits=1,
                # These pyserial timeouts only bound pymodbus's stock receive and send (receive_mode="pymodbus"); the
                # select() client uses the per-transaction timeout. >= 1 s because pyserial reports a completed write as
                # timed out when the process was descheduled that long (see _SelectSerialClient).
                timeout=1.0, write_timeout=1.0, exclusive=True,
            )
        except (serial.SerialException, ValueError) as exc:
            error_class = DeviceInitError if initial else DeviceOperationError
            hint = _open_hint(exc, self.port) if isinstance(exc, serial.SerialException) else "check the serial settings"
            raise error_class(f"cannot open serial port {self.port}: {exc}", device=label, hint=hint) from exc
        self.client.socket = ser
        if self.low_latency:
            self._tune_latency(ser, label)

    def _tune_latency(self, ser: Any, label: str) -> None:
        try:
            ser.set_low_latency_mode(True)
            logger.debug("%s: ASYNC_LOW_LATENCY set", label)
        except (ValueError, NotImplementedError, OSError) as exc:
            # Not a real UART (a pty, a USB CDC device): nothing to tune. Logged, not hidden.
            logger.debug("%s: low-latency mode not available on %s (%s)", label, self.port, exc)
        timer = _latency_timer_ms(self.port)
        if timer is not None and timer > 1:
            name = os.path.basename(os.path.realpath(self.port))
            logger.warning(
                "%s: the USB serial latency timer of %s is %d ms, which adds up to that much to every transaction; "
                "set it to 1 ms: echo 1 | sudo tee /sys/bus/usb-serial/devices/%s/latency_timer (docs/robotiq.md)",
                label, self.port, timer, name,
            )


_BUSES: dict[str, _Bus] = {}
_BUSES_LOCK = threading.Lock()


def _acquire_bus(*, port: str, baudrate: int, receive_mode: str, low_latency: bool, label: str) -> _Bus:
    key = os.path.abspath(port)  # not realpath: a by-id or pty link keeps its name while its target changes on replug
    with _BUSES_LOCK:
        bus = _BUSES.get(key)
        if bus is None:
            bus = _Bus(port=port, baudrate=baudrate, receive_mode=receive_mode, low_latency=low_latency)
            with bus.lock:
                bus.open_port(initial=True, label=label)
            _BUSES[key] = bus
        elif (bus.baudrate, bus.receive_mode) != (baudrate, receive_mode):
            raise ConfigError("baudrate", f"{port} is already open in this process at {bus.baudrate} baud "
                                          f"(receive_mode {bus.receive_mode!r}); every slave on one bus must use the same")
        bus.users += 1
        return bus


def _release_bus(bus: _Bus) -> None:
    with _BUSES_LOCK:
        bus.users -= 1
        if bus.users > 0:
            return
        _BUSES.pop(os.path.abspath(bus.port), None)
    with bus.lock:
        bus.client.close()


class ModbusRtuTransport:
    """Register reads and writes to one Modbus RTU slave on a serial port. Thread-safe; transports of several slaves on
    one port (one RS-485 bus) share it and take turns."""

    def __init__(
        self,
        *,
        port: str,
        slave_id: int,
        baudrate: int,
        timeout_s: float,
        retries: int,
        low_latency: bool = True,
        receive_mode: str = "select",
        label: str | None = None,
    ) -> None:
        self.port = port
        self.slave_id = slave_id
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.retries = retries
        self.low_latency = low_latency
        self.receive_mode = receive_mode
        self.label = label or f"modbus-rtu({port}, slave {slave_id})"
        self.stats = TransportStats()
        self._bus: _Bus | None = None
        self._lock = threading.Lock()  # open/close of this transport

    def __str__(self) -> str:
        return self.label

    # --- port ---------------------------------------------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True between open() and close() (the port itself may be temporarily lost; see ``port_present``)."""
        return self._bus is not None

    @property
    def port_present(self) -> bool:
        bus = self._bus
        return bus is not None and bus.present

    def open(self) -> None:
        """Open the serial port (or join this process's open bus on it). Raises DeviceInitError with a hint (missing port,
        permissions, port in use by another process)."""
        with self._lock:
            if self._bus is None:
                self._bus = _acquire_bus(port=self.port, baudrate=self.baudrate, receive_mode=self.receive_mode,
                                         low_latency=self.low_latency, label=self.label)

    def close(self) -> None:
        with self._lock:
            bus, self._bus = self._bus, None
            if bus is not None:
                _release_bus(bus)

    # --- transactions -------------------------------------------------------------------------------------------------

    def _client(self) -> ModbusSerialClient:
        bus = self._bus
        if bus is None:
            raise NotConnectedError("the transport is closed", device=self.label, hint="call connect() first")
        return bus.client

    def read_registers(self, address: int, count: int, *, function: int = FC_READ_HOLDING) -> list[int]:
        """Read ``count`` registers at ``address`` with FC03 (holding) or FC04 (input)."""
        return self.read_registers_stamped(address, count, function=function)[0]

    def read_registers_stamped(self, address: int, count: int, *,
                               function: int = FC_READ_HOLDING) -> tuple[list[int], float]:
        """Like read_registers, plus the ``time.monotonic()`` at which the request that got the answer was sent: the
        device sampled the registers after that instant (the reply's arrival can be much later on a loaded host)."""
        unit: dict[str, Any] = {_UNIT_KW: self.slave_id}
        if function == FC_READ_HOLDING:
            def call() -> ModbusPDU:
                return self._client().read_holding_registers(address, count=count, **unit)
        elif function == FC_READ_INPUT:
            def call() -> ModbusPDU:
                return self._client().read_input_registers(address, count=count, **unit)
        else:
            raise ValueError(f"not a read function code: {function}")

        def check(resp: ModbusPDU) -> list[int]:
            regs = list(getattr(resp, "registers", []) or [])
            if resp.function_code != function or len(regs) != count:
                raise _BadReply(f"unexpected reply (function {resp.function_code}, {len(regs)} registers; "
                                f"wanted function {function}, {count} registers)")
            return regs

        return self._transact(f"read of {count} registers at 0x{address:04X}", call, check)

    def write_registers(self, address: int, values: Sequence[int]) -> None:
        """Write ``values`` at ``address`` with FC16."""
        unit: dict[str, Any] = {_UNIT_KW: self.slave_id}
        words = [int(v) for v in values]

        def call() -> ModbusPDU:
            return self._client().write_registers(address, words, **unit)

        def check(resp: ModbusPDU) -> None:
            if (resp.function_code != FC_WRITE_MULTIPLE or getattr(resp, "address", None) != address
                    or getattr(resp, "count", None) != len(words)):
                raise _BadReply(f"unexpected reply to the write (function {resp.function_code}, "
                                f"address {getattr(resp, 'address', None)}, count {getattr(resp, 'count', None)})")

        self._transact(f"write of {len(words)} registers at 0x{address:04X}", call, check)

    def _transact(self, what: str, call: Callable[[], ModbusPDU], check: Callable[[ModbusPDU], T]) -> tuple[T, float]:
        """Run ``call`` with bounded retries; returns ``check(reply)`` and the time the answered request was sent."""
        bus = self._bus
        if bus is None:
            raise NotConnectedError(f"{what}: the transport is closed", device=self.label, hint="call connect() first")
        with bus.lock:
            client = bus.client
            client.comm_params.timeout_connect = self.timeout_s  # per slave: the reply timeout of this transaction
            reasons: list[str] = []
            last_exc: BaseException | None = None
            only_timeouts = True
            attempts = self.retries + 1
            for attempt in range(attempts):
                if attempt:
                    self.stats.retries += 1
                if client.socket is None:
                    try:
                        bus.open_port(initial=False, label=self.label)
                    except DeviceOperationError as exc:
                        reasons.append(f"port unavailable ({exc.__cause__})")
                        last_exc, only_timeouts = exc, False
                        continue
                    self.stats.reconnects += 1
                    logger.info("%s: serial port %s reopened", self, self.port)
                bus.rx_bytes = 0
                t_sent = time.monotonic()
                try:
                    resp = call()
                except ConnectionException as exc:
                    client.close()
                    reasons.append("link lost (port closed, or the USB adapter was unplugged)")
                    last_exc, only_timeouts = exc, False
                    continue
                except _WriteTimeout as exc:
                    reasons.append(f"write incomplete: {exc}")
                    last_exc, only_timeouts = exc, True
                    continue
                except ModbusIOException as exc:
                    if bus.rx_bytes:
                        reasons.append(f"{bus.rx_bytes} bytes received but no valid reply frame (bad CRC or short frame)")
                    else:
                        reasons.append(f"no reply within {self.timeout_s:g} s")
                    last_exc = exc
                    continue
                except ModbusException as exc:
                    reasons.append(f"pymodbus error: {exc}")
                    last_exc, only_timeouts = exc, False
                    continue
                if resp.isError():
                    code = int(getattr(resp, "exception_code", -1))
                    reason = f"exception response {code} ({EXCEPTION_NAMES.get(code, 'unknown code')})"
                    if code in _NOT_RETRIED:
                        self.stats.failures += 1
                        self.stats.last_error = f"{what}: {reason}"
                        raise DeviceOperationError(
                            f"{what} on {self.port}: {reason}; not retried, the request itself is wrong",
                            device=self.label, hint="check the model (3f/2f) and the register map of this firmware",
                        )
                    reasons.append(reason)
                    only_timeouts = False
                    continue
                try:
                    result = check(resp)
                except _BadReply as exc:
                    reasons.append(str(exc))
                    last_exc, only_timeouts = exc, False
                    continue
                if attempt:
                    logger.debug("%s: %s succeeded after %d retries (%s)", self, what, attempt, "; ".join(reasons))
                self.stats.transactions += 1
                return result, t_sent
            self.stats.failures += 1
            message = (f"{what} failed after {attempts} attempt(s) on {self.port} (slave {self.slave_id}, {self.baudrate} "
                       f"baud 8N1, {self.timeout_s:g} s per attempt): {_join_reasons(reasons)}")
            self.stats.last_error = message
            error_class = DeviceTimeoutError if only_timeouts else DeviceOperationError
            port_trouble = any(r.startswith(("link lost", "port unavailable")) for r in reasons)
            raise error_class(message, device=self.label, hint=_PORT_HINT if port_trouble else _COMMS_HINT) from last_exc


def _join_reasons(reasons: list[str]) -> str:
    """Attempt reasons in order, repeats collapsed: "no reply within 0.1 s (x3)"."""
    out: list[str] = []
    counts: list[int] = []
    for r in reasons:
        if out and out[-1] == r:
            counts[-1] += 1
        else:
            out.append(r)
            counts.append(1)
    return "; ".join(r if n == 1 else f"{r} (x{n})" for r, n in zip(out, counts, strict=True))


class _BadReply(Exception):
    """A reply that decodes but does not answer the request (wrong function, count, address)."""
