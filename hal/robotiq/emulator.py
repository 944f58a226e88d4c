"""A Robotiq gripper on the wire: a Modbus RTU slave that behaves like the 3F or the 2F, over a pty pair or a serial port.

It speaks the real protocol with its own framing (:mod:`hal.robotiq.rtu`, not pymodbus), so the driver's pymodbus traffic is
checked against an independent implementation, and the gripper's behaviour comes from :mod:`hal.robotiq.mechanics`.

In-process use (other engineers' integration tests)::

    from hal.robotiq.emulator import EmulatorConfig, RobotiqEmulator

    emu = RobotiqEmulator("3f", config=EmulatorConfig.fast())
    port = emu.serve_pty()          # a background thread serves a new pty pair; returns the port path
    gripper = RobotiqGripper(RobotiqConfig(port=port))
    ...
    emu.close()

In another process (same methods, forwarded over a pipe; the driver and the emulator then do not share a GIL)::

    with EmulatorProcess("3f", config=EmulatorConfig.fast()) as emu:
        port = emu.port
        emu.place_object(120)

API (both classes):

- ``serve_pty(link=None) -> str`` (``EmulatorProcess.start()``): open a pty pair, serve it, return the port path. The path is a
  symlink (``link``, or one in a private temp dir) to the pty's slave, like a udev ``/dev/serial/by-id`` name, so it stays
  the same across ``unplug()`` / ``replug()``. ``serve_serial(port, baudrate=115200)`` serves a real serial port instead
  (in-process class only).
- ``close()``: stop serving, remove the link. Idempotent.
- ``share_bus(other)``: serve another emulator (another slave id) on the same port, like two grippers on one RS-485 bus
  (in-process class only).
- Fault injection: ``corrupt_next_replies(n=1)`` (flip the CRC of the next n replies), ``truncate_next_replies(n=1)`` (send
  only the first half), ``exception_next_replies(n=1, code=6)`` (answer with a Modbus exception instead of executing),
  ``go_silent()`` / ``come_back()`` (ignore every request / answer again), ``set_fault(code)`` (report this gFLT byte;
  ``0`` clears; a reset clears it too; a major one blocks actions until a reset), ``stick_finger(finger, stuck=True)``,
  ``place_object(position, fingers=None)`` (closing fingers stop at that count, all fingers by default) and
  ``remove_object()``, ``unplug()`` / ``replug()`` (the port disappears: the driver's reads fail with EIO; then a new pty
  behind the same path), ``power_cycle()`` (back to the power-on state, every injection cleared).
- Inspection: ``snapshot()`` (phase, positions, activations since power-on, fault, counters), ``activation_count()``,
  ``request_log()`` (the last request frames received for this slave, as bytes), ``counters()``.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import multiprocessing.connection
import os
import select
import shutil
import tempfile
import threading
import time
import tty
from collections import deque
from typing import Any

from hal.errors import DeviceInitError, DeviceOperationError, HalError
from hal.robotiq import rtu
from hal.robotiq.mechanics import EmulatorConfig, GripperMechanics
from hal.robotiq.registers import (
    BLOCK_REGISTERS,
    COMMAND_ADDRESS,
    DEFAULT_SLAVE_ID,
    FC_READ_HOLDING,
    FC_READ_INPUT,
    FC_READ_WRITE_MULTIPLE,
    FC_WRITE_MULTIPLE,
    FC_WRITE_SINGLE,
    STATUS_ADDRESS,
    bytes_to_words,
    words_to_bytes,
)

__all__ = ["EmulatorConfig", "EmulatorProcess", "RobotiqEmulator"]

logger = logging.getLogger(__name__)



class RobotiqEmulator:
    """An emulated Robotiq gripper serving Modbus RTU. See the module docstring for the API."""

    def __init__(self, model: str = "3f", *, slave_id: int = DEFAULT_SLAVE_ID, config: EmulatorConfig | None = None) -> None:
        self.model = model
        self.slave_id = slave_id
        self.config = config or EmulatorConfig()
        self._mech = GripperMechanics(model, self.config, now=time.monotonic())
        self._lock = threading.RLock()
        self._log: deque[bytes] = deque(maxlen=512)
        self._counters = {"frames": 0, "replies": 0, "crc_errors": 0, "other_slave": 0, "dropped_fragments": 0,
                          "ignored_silent": 0, "injected": 0}
        self._corrupt = 0
        self._truncate = 0
        self._exceptions: tuple[int, int] = (0, rtu.DEVICE_BUSY)
        self._silent = False
        self._peers: list[RobotiqEmulator] = []  # other slaves on this bus (share_bus)
        # serving
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = -1, -1
        self._fd = -1  # pty master or serial fd
        self._slave_fd = -1  # kept open so the master never sees a hang-up while the driver reconnects
        self._serial: Any = None
        self._link: str | None = None
        self._tmpdir: str | None = None
        self._mode = ""  # "pty" | "serial" | ""

    def __str__(self) -> str:
        return f"robotiq-{self.model}-emulator({self._link or 'not serving'}, slave {self.slave_id})"

    def __enter__(self) -> RobotiqEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the wire, without I/O ----------------------------------------------------------------------------------------

    def handle_frame(self, frame: bytes, *, now: float | None = None) -> bytes | None:
        """Process one request frame and return the reply frame (None: no reply, as on the bus)."""
        with self._lock:
            self._counters["frames"] += 1
            if not rtu.check_crc(frame):
                self._counters["crc_errors"] += 1
                return None
            try:
                req = rtu.parse_request(frame)
            except rtu.FrameError:
                self._counters["crc_errors"] += 1
                return None
            if req.slave not in (self.slave_id, rtu.BROADCAST):
                self._counters["other_slave"] += 1
                return None
            if self._silent:
                self._counters["ignored_silent"] += 1
                return None
            self._log.append(bytes(frame))
            self._mech.advance(time.monotonic() if now is None else now)
            n_exc, code = self._exceptions
            if n_exc:
                self._exceptions = (n_exc - 1, code)
                self._counters["injected"] += 1
                reply = rtu.exception_response(self.slave_id, req.function, code)
            else:
                reply = self._execute(req)
            if req.slave == rtu.BROADCAST:
                return None
            if self._truncate:
                self._truncate -= 1
                self._counters["injected"] += 1
                reply = reply[: max(len(reply) // 2, 1)]
            elif self._corrupt:
                self._corrupt -= 1
                self._counters["injected"] += 1
                reply = reply[:-2] + bytes((reply[-2] ^ 0xFF, reply[-1]))
            self._counters["replies"] += 1
            return reply

    def share_bus(self, other: RobotiqEmulator) -> None:
        """Put ``other`` (another slave id) on this emulator's bus: requests on this port reach both, and the addressed
        one answers, as two grippers on one RS-485 line. ``other`` does not serve a port of its own."""
        if other.slave_id == self.slave_id or other is self:
            raise ValueError(f"slave id {other.slave_id} is already on this bus")
        with self._lock:
            self._peers.append(other)

    def _dispatch(self, frame: bytes) -> bytes | None:
        """One frame on the bus: every device sees it, the addressed one answers."""
        reply = self.handle_frame(frame)
        for peer in self._peers:
            peer_reply = peer.handle_frame(frame)
            reply = reply if reply is not None else peer_reply
        return reply

    def _read_words(self, address: int, count: int) -> list[int] | None:
        for base, block in ((STATUS_ADDRESS, self._mech.status_block), (COMMAND_ADDRESS, lambda: bytes(self._mech.command))):
            if base <= address and address + count <= base + BLOCK_REGISTERS:
                words = bytes_to_words(block())
                return words[address - base: address - base + count]
        return None

    def _write_words(self, address: int, words: tuple[int, ...]) -> bool:
        if COMMAND_ADDRESS <= address and address + len(words) <= COMMAND_ADDRESS + BLOCK_REGISTERS:
            self._mech.write_command(2 * (address - COMMAND_ADDRESS), words_to_bytes(words))
            return True
        return False

    def _execute(self, req: rtu.Request) -> bytes:
        s, fc = self.slave_id, req.function
        if fc in (FC_READ_HOLDING, FC_READ_INPUT):
            if fc == FC_READ_INPUT and self.model != "2f":  # FC04 is documented for the 2F only
                return rtu.exception_response(s, fc, rtu.ILLEGAL_FUNCTION)
            if not 1 <= req.count <= rtu.MAX_READ_REGISTERS:
                return rtu.exception_response(s, fc, rtu.ILLEGAL_DATA_VALUE)
            words = self._read_words(req.address, req.count)
            if words is None:
                return rtu.exception_response(s, fc, rtu.ILLEGAL_DATA_ADDRESS)
            return rtu.read_response(s, words, function=fc)
        if fc == FC_WRITE_SINGLE:
            if not self._write_words(req.address, req.words):
                return rtu.exception_response(s, fc, rtu.ILLEGAL_DATA_ADDRESS)
            return rtu.write_single_response(s, req.address, req.words[0])
        if fc == FC_WRITE_MULTIPLE:
            if not 1 <= req.count <= rtu.MAX_WRITE_REGISTERS:
                return rtu.exception_response(s, fc, rtu.ILLEGAL_DATA_VALUE)
            if not self._write_words(req.address, req.words):
                return rtu.exception_response(s, fc, rtu.ILLEGAL_DATA_ADDRESS)
            return rtu.write_multiple_response(s, req.address, req.count)
        if fc == FC_READ_WRITE_MULTIPLE:
            if not self._write_words(req.write_address, req.words):
                return rtu.exception_response(s, fc, rtu.ILLEGAL_DATA_ADDRESS)
            words = self._read_words(req.address, req.count)
            if words is None:
                return rtu.exception_response(s, fc, rtu.ILLEGAL_DATA_ADDRESS)
            return rtu.read_response(s, words, function=fc)
        return rtu.exception_response(s, fc, rtu.ILLEGAL_FUNCTION)

    # --- serving ------------------------------------------------------------------------------------------------------

    @property
    def port(self) -> str | None:
        """The path to open (the pty link or the serial port), or None when not serving."""
        return self._link

    def serve_pty(self, *, link: str | None = None) -> str:
        """Serve on a new pty pair in a background thread; returns the port path (a symlink to the pty slave)."""
        with self._lock:
            if self._mode:
                raise DeviceOperationError(f"{self}: already serving")
            if link is None:
                self._tmpdir = tempfile.mkdtemp(prefix="robotiq-emu-")
                link = os.path.join(self._tmpdir, f"tty{self.model.upper()}")
            self._link = os.path.abspath(link)
            self._mode = "pty"
            self._plug()
            return self._link

    def serve_serial(self, port: str, *, baudrate: int = 115200) -> str:
        """Serve on a real serial port (e.g. one end of a USB-RS485 pair) in a background thread."""
        import serial  # pyserial: a core dependency; imported here because pty serving does not need it

        with self._lock:
            if self._mode:
                raise DeviceOperationError(f"{self}: already serving")
            try:
                self._serial = serial.Serial(port, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=0)
            except serial.SerialException as exc:
                raise DeviceInitError(f"emulator cannot open {port}: {exc}") from exc
            self._fd = self._serial.fileno()
            self._link = port
            self._mode = "serial"
            self._start_thread()
            return port

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        assert self._link is not None
        tmp = f"{self._link}.{os.getpid()}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self._link)  # atomic: the path is never half-made
        self._fd, self._slave_fd = master, slave
        self._start_thread()
        logger.debug("%s: serving %s", self, os.ttyname(slave))

    def _start_thread(self) -> None:
        self._stop.clear()
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._serve, args=(self._fd, self._wake_r), name=str(self), daemon=True)
        self._thread.start()

    def _stop_thread(self) -> None:
        self._stop.set()
        if self._wake_w >= 0:
            os.write(self._wake_w, b"x")
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def _unplug_pty(self) -> None:
        self._stop_thread()
        for fd in (self._fd, self._slave_fd):
            if fd >= 0:
                os.close(fd)
        self._fd = self._slave_fd = -1
        if self._link:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._link)

    def _serve(self, fd: int, wake: int) -> None:
        buf = b""
        last_rx = 0.0
        while not self._stop.is_set():
            timeout = self.config.frame_timeout_s if buf else None
            try:
                ready, _, _ = select.select([fd, wake], [], [], timeout)
            except (OSError, ValueError):
                return  # fd closed under us (unplug/close)
            if wake in ready or self._stop.is_set():
                return
            now = time.monotonic()
            frames: list[bytes] = []
            if fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    # EIO on a pty master happens only without any slave open; we keep one, so this is a close race.
                    time.sleep(0.001)
                    continue
                buf += data
                last_rx = now
                while buf:
                    n = rtu.request_length(buf)
                    if n is None or n == rtu.UNKNOWN_LENGTH or len(buf) < n:
                        break  # more bytes to come, or an unknown function code that ends at the silence
                    frames.append(buf[:n])
                    buf = buf[n:]
            elif buf and now - last_rx >= self.config.frame_timeout_s:
                # The silence ends the frame: an unknown function code gets its exception reply, a fragment is dropped.
                if rtu.request_length(buf) == rtu.UNKNOWN_LENGTH and rtu.check_crc(buf):
                    frames.append(buf)
                else:
                    with self._lock:
                        self._counters["dropped_fragments"] += 1
                buf = b""
            for frame in frames:
                if not rtu.check_crc(frame):
                    # A bad CRC (or a frame split wrongly after garbage): drop everything and wait for the silence.
                    with self._lock:
                        self._counters["crc_errors"] += 1
                    buf = b""
                    break
                reply = self._dispatch(frame)
                if reply is None:
                    continue
                if self.config.reply_delay_s:
                    time.sleep(self.config.reply_delay_s)
                try:
                    os.write(fd, reply)
                except OSError:
                    return

    def close(self) -> None:
        """Stop serving and remove the port link. Idempotent."""
        with self._lock:
            mode, self._mode = self._mode, ""
            if mode == "pty":
                self._unplug_pty()
            elif mode == "serial":
                self._stop_thread()
                self._serial.close()
                self._serial = None
                self._fd = -1
            if self._tmpdir:
                shutil.rmtree(self._tmpdir, ignore_errors=True)
                self._tmpdir = None

    # --- fault injection ----------------------------------------------------------------------------------------------

    def corrupt_next_replies(self, n: int = 1) -> None:
        """Flip the CRC of the next ``n`` replies."""
        with self._lock:
            self._corrupt = int(n)

    def truncate_next_replies(self, n: int = 1) -> None:
        """Send only the first half of the next ``n`` replies (a short frame)."""
        with self._lock:
            self._truncate = int(n)

    def exception_next_replies(self, n: int = 1, code: int = rtu.DEVICE_BUSY) -> None:
        """Answer the next ``n`` requests with Modbus exception ``code`` instead of executing them."""
        with self._lock:
            self._exceptions = (int(n), int(code))

    def go_silent(self) -> None:
        """Ignore every request (a cut cable, a powered-off gripper) until ``come_back()``."""
        with self._lock:
            self._silent = True

    def come_back(self) -> None:
        with self._lock:
            self._silent = False

    def set_fault(self, code: int) -> None:
        """Report fault byte ``code`` (gFLT; 2F: kFLT << 4 | gFLT) until ``set_fault(0)`` or a reset."""
        with self._lock:
            self._mech.advance(time.monotonic())
            self._mech.inject_fault(int(code))

    def stick_finger(self, finger: str, stuck: bool = True) -> None:
        """A stuck finger does not move; after the stall time it reports contact in its direction of motion."""
        with self._lock:
            self._mech.advance(time.monotonic())
            self._mech.stick(finger, stuck)

    def place_object(self, position: float, fingers: tuple[str, ...] | list[str] | None = None) -> None:
        """Closing fingers (all, or ``fingers``) stop at count ``position``: object detected, contact while closing."""
        with self._lock:
            self._mech.advance(time.monotonic())
            self._mech.place_object(position, tuple(fingers) if fingers else None)

    def remove_object(self) -> None:
        """Take the object away; fingers that held it close on."""
        with self._lock:
            self._mech.advance(time.monotonic())
            self._mech.remove_object()

    def unplug(self) -> None:
        """The port disappears (USB adapter unplugged): the pty closes and its path is removed. pty only."""
        with self._lock:
            if self._mode != "pty":
                raise DeviceOperationError(f"{self}: unplug() needs pty serving")
            if self._fd >= 0:
                self._unplug_pty()

    def replug(self) -> None:
        """The port comes back under the same path (a new pty). The gripper kept its state meanwhile."""
        with self._lock:
            if self._mode != "pty":
                raise DeviceOperationError(f"{self}: replug() needs pty serving")
            if self._fd < 0:
                self._plug()

    def power_cycle(self) -> None:
        """Power off and on: the gripper returns to its power-on state (reset, fingers open), every injection is cleared,
        the counters and the request log start again, and an unplugged port is plugged back."""
        with self._lock:
            self._mech = GripperMechanics(self.model, self.config, now=time.monotonic())
            self._corrupt = self._truncate = 0
            self._exceptions = (0, rtu.DEVICE_BUSY)
            self._silent = False
            self._log.clear()
            for k in self._counters:
                self._counters[k] = 0
            if self._mode == "pty" and self._fd < 0:
                self._plug()

    # --- inspection ---------------------------------------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            self._mech.advance(time.monotonic())
            snap = self._mech.snapshot()
            snap["counters"] = dict(self._counters)
            snap["serving"] = self._fd >= 0
            return snap

    def activation_count(self) -> int:
        """Activations started since the emulator's power-on (a driver restart must not add one)."""
        with self._lock:
            return self._mech.activations

    def request_log(self) -> list[bytes]:
        """The last request frames addressed to this slave (oldest first)."""
        with self._lock:
            return list(self._log)

    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counters)


# --- the same emulator in a child process -------------------------------------------------------------------------------

_REMOTE = frozenset({
    "corrupt_next_replies", "truncate_next_replies", "exception_next_replies", "go_silent", "come_back", "set_fault",
    "stick_finger", "place_object", "remove_object", "unplug", "replug", "snapshot", "activation_count", "request_log",
    "counters", "power_cycle",
})


def _child_main(conn: multiprocessing.connection.Connection, model: str, slave_id: int, config: EmulatorConfig,
                link: str | None, parent_pid: int) -> None:
    emu = RobotiqEmulator(model, slave_id=slave_id, config=config)
    try:
        conn.send(("ok", emu.serve_pty(link=link)))
        while True:
            if not conn.poll(0.5):
                if os.getppid() != parent_pid:
                    return  # the parent died without closing us
                continue
            try:
                name, args, kwargs = conn.recv()
            except EOFError:
                return
            if name == "close":
                conn.send(("ok", None))
                return
            if name not in _REMOTE:
                conn.send(("error", f"unknown emulator method {name!r}"))
                continue
            try:
                conn.send(("ok", getattr(emu, name)(*args, **kwargs)))
            except (HalError, ValueError, KeyError, OSError) as exc:
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        emu.close()


class EmulatorProcess:
    """A :class:`RobotiqEmulator` in a child process (multiprocessing "spawn"), with the same control methods."""

    def __init__(self, model: str = "3f", *, slave_id: int = DEFAULT_SLAVE_ID, config: EmulatorConfig | None = None,
                 link: str | None = None) -> None:
        self.model = model
        self.slave_id = slave_id
        self.config = config or EmulatorConfig()
        self._link = link
        self._conn: multiprocessing.connection.Connection | None = None
        self._proc: Any = None
        self.port: str | None = None
        self._call_lock = threading.Lock()

    def __str__(self) -> str:
        return f"robotiq-{self.model}-emulator-process({self.port or 'not started'}, slave {self.slave_id})"

    def start(self, *, timeout_s: float = 30.0) -> str:
        """Start the child and return its port path."""
        if self.port is not None:
            return self.port
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, name=str(self), daemon=True,
                                 args=(child, self.model, self.slave_id, self.config, self._link, os.getpid()))
        self._proc.start()
        child.close()
        self._conn = parent
        if not parent.poll(timeout_s):
            self.close()
            raise DeviceInitError(f"{self}: the emulator process did not start within {timeout_s} s")
        status, port = parent.recv()
        if status != "ok":
            self.close()
            raise DeviceInitError(f"{self}: the emulator process failed to start: {port}")
        self.port = str(port)
        return self.port

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, name: str, *args: Any, timeout_s: float = 10.0, **kwargs: Any) -> Any:
        with self._call_lock:
            if self._conn is None:
                raise DeviceOperationError(f"{self}: not started")
            self._conn.send((name, args, kwargs))
            if not self._conn.poll(timeout_s):
                raise DeviceOperationError(f"{self}: no answer to {name}() within {timeout_s} s")
            status, value = self._conn.recv()
        if status != "ok":
            raise DeviceOperationError(f"{self}: {name}() failed: {value}")
        return value

    def close(self) -> None:
        """Stop the child (politely, then by terminate). Idempotent."""
        conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(OSError, EOFError):  # the child may already be gone: nothing left to stop
                conn.send(("close", (), {}))
                conn.poll(2.0)
            conn.close()
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.join(timeout=3.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=2.0)
        self.port = None

    # The control API, forwarded (see the module docstring).
    def corrupt_next_replies(self, n: int = 1) -> None:
        self._call("corrupt_next_replies", n)

    def truncate_next_replies(self, n: int = 1) -> None:
        self._call("truncate_next_replies", n)

    def exception_next_replies(self, n: int = 1, code: int = rtu.DEVICE_BUSY) -> None:
        self._call("exception_next_replies", n, code)

    def go_silent(self) -> None:
        self._call("go_silent")

    def come_back(self) -> None:
        self._call("come_back")

    def set_fault(self, code: int) -> None:
        self._call("set_fault", code)

    def stick_finger(self, finger: str, stuck: bool = True) -> None:
        self._call("stick_finger", finger, stuck)

    def place_object(self, position: float, fingers: tuple[str, ...] | list[str] | None = None) -> None:
        self._call("place_object", position, tuple(fingers) if fingers else None)

    def remove_object(self) -> None:
        self._call("remove_object")

    def unplug(self) -> None:
        self._call("unplug")

    def replug(self) -> None:
        self._call("replug")

    def power_cycle(self) -> None:
        self._call("power_cycle")

    def snapshot(self) -> dict[str, Any]:
        return dict(self._call("snapshot"))

    def activation_count(self) -> int:
        return int(self._call("activation_count"))

    def request_log(self) -> list[bytes]:
        return list(self._call("request_log"))

    def counters(self) -> dict[str, int]:
        return dict(self._call("counters"))
