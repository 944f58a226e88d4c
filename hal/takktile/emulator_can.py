"""Emulator of the TakkTile CAN bridge (docs/takktile-can.md) on any python-can bus, or behind an slcan adapter on a pty.

Usable in-process by any test::

    from hal.takktile.emulator_can import TakkTileBridgeEmulator

    with TakkTileBridgeEmulator(channel="t1") as bridge:           # python-can's virtual bus, channel "t1"
        cfg = TakkTileConfig(bus=bridge.bus_string)                # "can:virtual:t1"
        with TakkTileArray(cfg) as array:
            bridge.press("taxel_a_distal_2", 5.0)                   # kPa above ambient
            frame = array.read(timeout_s=0.5)

    bridge = TakkTileBridgeEmulator(slcan_pty=True).start()         # an slcan (Lawicel) adapter on a pseudo-terminal
    bridge.port                                                     # "/dev/pts/7": give it to python-can's slcan
    bridge.stop()

``interface``/``channel`` may name any python-can interface (``socketcan``/``vcan0`` works where a vcan exists).

Controls (thread-safe, take effect from the next cycle): ``press(cell, kpa)``, ``release(cell=None)``, ``set_noise(kpa)``,
``set_drift(kpa_per_s, walk_kpa_per_sqrt_s=0)``, ``set_temperature(c)``, ``kill_cell(cell, mode)`` (``"nack"``, ``"stuck"``,
``"zeros"``, ``"ones"``), ``revive_cell(cell)``, ``drop_cycles(n)`` (whole cycles never sent: a sequence gap),
``drop_data_frames(n)`` (cells missing from a cycle), ``drop_cycle_ends(n)`` (each returns the sequence number of the
first cycle it affects), ``set_drop_probability(p)`` (every frame),
``stall(duration_s)`` (silent, no restart), ``restart(downtime_s)`` (power cycle: new boot id, sequence from 0, coefficients
sent again). ``cells`` is a taxel index or name; ``bank`` is the :class:`~hal.takktile.emulator_cells.CellBank` itself.
``stats()`` counts what was sent and dropped; ``wait_cycles(n, timeout_s)`` waits until ``n`` more cycles went out.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from hal.errors import DeviceInitError
from hal.layout import TaxelLayout, load_layout
from hal.takktile import can_protocol as proto
from hal.takktile import mpl115a2
from hal.takktile.emulator_cells import CellBank

log = logging.getLogger(__name__)


class _Link(Protocol):
    def send(self, arbitration_id: int, data: bytes) -> bool: ...

    def recv(self, timeout_s: float) -> tuple[int, bytes] | None: ...

    def close(self) -> None: ...


class _PythonCanLink:
    """The bridge's side of any python-can bus."""

    def __init__(self, interface: str, channel: str, bitrate: int | None) -> None:
        import can

        self._can = can
        kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
        if bitrate is not None:
            kwargs["bitrate"] = bitrate
        if interface == "virtual":
            kwargs["receive_own_messages"] = False
        try:
            self.bus = can.Bus(**kwargs)
        except (can.CanError, OSError, ValueError) as exc:
            raise DeviceInitError(f"emulator cannot open {interface}:{channel}: {exc}") from exc

    def send(self, arbitration_id: int, data: bytes) -> bool:
        msg = self._can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0.05)
        except self._can.CanError as exc:
            log.debug("emulator: send failed: %s", exc)
            return False
        return True

    def recv(self, timeout_s: float) -> tuple[int, bytes] | None:
        msg = self.bus.recv(timeout=timeout_s)
        if msg is None or msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return None
        return msg.arbitration_id, bytes(msg.data)

    def close(self) -> None:
        self.bus.shutdown()


class _SlcanPtyLink:
    """An slcan (Lawicel ASCII) USB-CAN adapter on a pseudo-terminal, with the bridge as the only other node on its CAN."""

    MAX_PENDING = 64 * 1024

    def __init__(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: bytes as a USB-serial adapter passes them
        self.port = os.ttyname(slave)
        # The emulator keeps no slave end open: a read on the master then fails with EIO exactly while no host has the
        # port open, which is how a host that died without 'C' is noticed (a real adapter's frames go nowhere then).
        os.close(slave)
        os.set_blocking(self.master, False)
        self.host_present = False
        self.is_open = False
        self.bitrate_code = "S8"
        self._inbuf = bytearray()
        self._out = bytearray()
        self._frames: deque[tuple[int, bytes]] = deque()
        self.tx_overflow = 0
        self.commands = 0

    def _write(self, text: str) -> None:
        self._out += text.encode()
        self._flush()

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self.master, self._out)
            except BlockingIOError:
                return
            except OSError:
                self._out.clear()
                return
            del self._out[:n]

    def _command(self, line: str) -> None:
        self.commands += 1
        c = line[:1]
        # No tcflush of the host's input queue here: a host may be between select() and read() on it, and a flushed queue
        # then reads as zero bytes, which pyserial reports as a disconnected device.
        if c in ("O", "L"):
            self._out.clear()
            self.is_open = True
            self._write("\r")
        elif c == "C":
            self.is_open = False
            self._out.clear()
            self._write("\r")
        elif c in ("S", "s", "Z", "X", "W", "M", "m", "Q"):
            if c == "S":
                self.bitrate_code = line
            self._write("\r")
        elif c == "V":
            self._write("V1013\r")
        elif c == "v":
            self._write("v1013\r")
        elif c == "N":
            self._write("NEMU1\r")
        elif c == "F":
            self._write("F00\r")
        elif c == "t" and len(line) >= 5:
            try:
                arb, dlc = int(line[1:4], 16), int(line[4])
                data = bytes.fromhex(line[5: 5 + 2 * dlc])
            except ValueError:
                self._write("\a")
                return
            if self.is_open:
                self._frames.append((arb, data))
            self._write("z\r")
        elif c in ("T", "r", "R"):
            self._write("Z\r" if c in ("T", "R") else "z\r")  # accepted, but nothing on this bus listens to them
        else:
            self._write("\a")

    def send(self, arbitration_id: int, data: bytes) -> bool:
        if not self.is_open:
            return False
        if len(self._out) > self.MAX_PENDING:
            self.tx_overflow += 1
            return False
        self._write(f"t{arbitration_id:03X}{len(data)}{data.hex().upper()}\r")
        return True

    def recv(self, timeout_s: float) -> tuple[int, bytes] | None:
        if self._frames:
            return self._frames.popleft()
        self._flush()
        ready, _, _ = select.select([self.master], [], [], max(0.0, timeout_s))
        if ready:
            try:
                chunk = os.read(self.master, 4096)
            except BlockingIOError:
                chunk = b""
            except OSError:  # EIO: no host has the port open (a pty master reads as ready then)
                self._host_gone()
                time.sleep(min(max(0.0, timeout_s), 0.02))
                return None
            self.host_present = True
            self._inbuf += chunk
            while True:
                idx = min((i for i in (self._inbuf.find(b"\r"), self._inbuf.find(b"\n")) if i >= 0), default=-1)
                if idx < 0:
                    break
                line = self._inbuf[:idx].decode(errors="replace").strip()
                del self._inbuf[: idx + 1]
                if line:
                    self._command(line)
        return self._frames.popleft() if self._frames else None

    def _host_gone(self) -> None:
        """The host closed the port (or died) without 'C': stop sending, as an adapter's frames go nowhere then."""
        if self.host_present or self.is_open:
            log.debug("emulator: the slcan host closed %s", self.port)
        self.host_present = False
        self.is_open = False
        self._out.clear()
        self._inbuf.clear()

    def close(self) -> None:
        try:
            os.close(self.master)
        except OSError as exc:
            log.debug("emulator: closing pty master %d: %s", self.master, exc)


class TakkTileBridgeEmulator:
    """A TakkTile CAN bridge with emulated cells; see the module docstring for the controls."""

    def __init__(
        self,
        layout: TaxelLayout | None = None,
        *,
        interface: str = "virtual",
        channel: str = "takktile",
        slcan_pty: bool = False,
        bitrate: int | None = None,
        base_id: int = proto.DEFAULT_BASE_ID,
        rate_hz: float = 100.0,
        seed: int = 0,
        cells: int | None = None,
        noise_kpa: float = 0.1,
        coefficients: Sequence[mpl115a2.Coefficients] | None = None,
        stream_on_boot: bool = True,
    ) -> None:
        self.layout = layout if layout is not None else load_layout()
        self.bank = CellBank(self.layout, coefficients=coefficients, seed=seed, noise_kpa=noise_kpa)
        n = self.layout.n_taxels
        self.n_connected = n if cells is None else max(0, min(int(cells), n))
        for i in range(self.n_connected, n):
            self.bank.kill(i, "nack")  # not wired to this bridge
        self.interface, self.channel, self.slcan_pty, self.bitrate = interface, channel, slcan_pty, bitrate
        self.base_id = base_id
        self.rate_hz = float(rate_hz)
        self.stream_on_boot = stream_on_boot
        self._rng = np.random.default_rng(seed + 7)
        self._lock = threading.Lock()
        self._link: _Link | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cycle_event = threading.Condition()
        self.boot_id = int(self._rng.integers(0, 256))
        self._seq = 0
        self._streaming = False
        self._t_boot = 0.0
        self._reported_nack: set[int] = set()
        self._drop_cycles = 0
        self._drop_data = 0
        self._drop_ends = 0
        self._drop_p = 0.0
        self._silent_until = 0.0
        self._restart_downtime: float | None = None
        self._resend_coefficients = False
        self._send_status = False
        self._errors_sent = 0
        self._stats = {"cycles": 0, "frames_sent": 0, "frames_dropped": 0, "cycles_dropped": 0, "boots": 0, "commands": 0}

    # --- lifecycle --------------------------------------------------------------------------------------------------
    def start(self) -> TakkTileBridgeEmulator:
        if self._thread is not None:
            return self
        self._link = _SlcanPtyLink() if self.slcan_pty else _PythonCanLink(self.interface, self.channel, self.bitrate)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="takktile-bridge-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._link is not None:
            self._link.close()
            self._link = None

    def __enter__(self) -> TakkTileBridgeEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> str:
        """The pty path to open with python-can's slcan interface (slcan_pty=True only)."""
        if not isinstance(self._link, _SlcanPtyLink):
            raise RuntimeError("port exists only for a started slcan_pty emulator")
        return self._link.port

    @property
    def bus_string(self) -> str:
        """The ``TakkTileConfig.bus`` value that reaches this bridge."""
        if self.slcan_pty:
            return f"can:slcan:{self.port}"
        return f"can:{self.interface}:{self.channel}"

    # --- controls ---------------------------------------------------------------------------------------------------
    def press(self, cell: int | str, kpa: float) -> None:
        self.bank.press(cell, kpa)

    def release(self, cell: int | str | None = None) -> None:
        self.bank.release(cell)

    def set_noise(self, kpa: float) -> None:
        self.bank.set_noise(kpa)

    def set_drift(self, kpa_per_s: float | Sequence[float], *, walk_kpa_per_sqrt_s: float = 0.0) -> None:
        self.bank.set_drift(kpa_per_s, walk_kpa_per_sqrt_s=walk_kpa_per_sqrt_s)

    def set_temperature(self, temperature_c: float) -> None:
        self.bank.set_temperature(temperature_c)

    def kill_cell(self, cell: int | str, mode: str = "nack") -> None:
        self.bank.kill(cell, mode)

    def revive_cell(self, cell: int | str) -> None:
        self.bank.revive(cell)

    def drop_cycles(self, n: int = 1) -> int:
        """Returns the sequence number of the first cycle it affects."""
        with self._lock:
            self._drop_cycles += n
            return (self._seq + 1) & 0xFF

    def drop_data_frames(self, n: int = 1) -> int:
        """Returns the sequence number of the first cycle it affects."""
        with self._lock:
            self._drop_data += n
            return (self._seq + 1) & 0xFF

    def drop_cycle_ends(self, n: int = 1) -> int:
        """Returns the sequence number of the first cycle it affects."""
        with self._lock:
            self._drop_ends += n
            return (self._seq + 1) & 0xFF

    def set_drop_probability(self, p: float) -> None:
        with self._lock:
            self._drop_p = float(p)

    def stall(self, duration_s: float) -> None:
        with self._lock:
            self._silent_until = time.monotonic() + duration_s

    def restart(self, downtime_s: float = 0.1) -> None:
        with self._lock:
            self._restart_downtime = float(downtime_s)

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._stats, boot_id=self.boot_id, seq=self._seq, streaming=self._streaming)

    def wait_cycles(self, n: int, timeout_s: float = 2.0) -> bool:
        """Block until ``n`` more cycles were sent (True), or ``timeout_s`` passed (False)."""
        with self._cycle_event:
            target = self._stats["cycles"] + n
            return self._cycle_event.wait_for(lambda: self._stats["cycles"] >= target, timeout=timeout_s)

    # --- the bridge -------------------------------------------------------------------------------------------------
    def _send(self, message: proto.Message, *, droppable: bool = True) -> None:
        assert self._link is not None
        if droppable and self._drop_p > 0 and self._rng.random() < self._drop_p:
            self._stats["frames_dropped"] += 1
            return
        arb, data = proto.encode(message, base_id=self.base_id)
        if self._link.send(arb, data):
            self._stats["frames_sent"] += 1

    def _status(self) -> proto.Status:
        state = proto.BridgeState.STREAMING if self._streaming else proto.BridgeState.STOPPED
        alive = sum(1 for i in range(self.layout.n_taxels) if self.bank.dead_mode(i) != "nack")
        return proto.Status(boot_id=self.boot_id, state=state, n_alive=alive, rate_hz=int(round(self.rate_hz)),
                            last_seq=self._seq, errors=self._errors_sent)

    def _send_coefficients(self) -> None:
        for t in self.layout.taxels:
            mode = self.bank.dead_mode(t.index)
            if mode == "nack":
                continue
            raw = mpl115a2.encode_coefficients(self.bank.coefficients[t.index])
            if mode == "zeros":
                raw = bytes(8)
            elif mode == "ones":
                raw = b"\xff" * 8
            for frame in proto.coefficient_frames(t.i2c_select_address, raw, self.boot_id):
                self._send(frame)

    def _boot(self) -> None:
        self._stats["boots"] += 1
        self._t_boot = time.monotonic()
        self._seq = 0
        self._reported_nack.clear()
        self._streaming = False
        self._send(proto.Status(boot_id=self.boot_id, state=proto.BridgeState.SENDING_COEFFICIENTS, n_alive=0,
                                rate_hz=int(round(self.rate_hz)), last_seq=0), droppable=False)
        self._send_coefficients()
        self._streaming = self.stream_on_boot
        self._send(self._status(), droppable=False)

    def _error(self, code: proto.ErrorCode, address: int, detail: int = 0) -> None:
        self._errors_sent += 1
        self._send(proto.ErrorReport(code=int(code), address=address, seq=self._seq, boot_id=self.boot_id, detail=detail))

    def _handle(self, arb: int, data: bytes) -> None:
        if arb != self.base_id + proto.OFFSET_COMMAND:
            return
        self._stats["commands"] += 1
        try:
            cmd = proto.Command.decode(data)
        except proto.ProtocolError:
            self._error(proto.ErrorCode.BAD_COMMAND, proto.BRIDGE_ADDRESS, data[0] if data else 0)
            return
        if cmd.opcode == proto.Opcode.START:
            if cmd.rate_hz > 0:
                self.rate_hz = float(cmd.rate_hz)
            self._streaming = True
            self._send(self._status())
        elif cmd.opcode == proto.Opcode.STOP:
            self._streaming = False
            self._send(self._status())
        elif cmd.opcode == proto.Opcode.SEND_COEFFICIENTS:
            self._send_coefficients()
        elif cmd.opcode == proto.Opcode.SEND_STATUS:
            self._send(self._status())

    def _cycle(self, now: float) -> None:
        self._seq = (self._seq + 1) & 0xFF
        padc, tadc, answers = self.bank.sample(now)
        with self._cycle_event:
            self._stats["cycles"] += 1
            self._cycle_event.notify_all()
        if self._drop_cycles > 0:
            self._drop_cycles -= 1
            self._stats["cycles_dropped"] += 1
            return
        cells: list[tuple[int, int, int]] = []
        for t in self.layout.taxels:
            i = t.index
            if not answers[i]:
                if i not in self._reported_nack and i < self.n_connected:
                    self._reported_nack.add(i)
                    self._error(proto.ErrorCode.CELL_NACK, t.i2c_select_address, 1)
                continue
            if i in self._reported_nack:
                self._reported_nack.discard(i)
                self._error(proto.ErrorCode.CELL_RECOVERED, t.i2c_select_address)
            cells.append((t.i2c_select_address, int(padc[i]), int(tadc[i])))
        frames = proto.data_frames(self._seq, cells)
        for f in frames:
            if self._drop_data > 0:
                self._drop_data -= 1
                self._stats["frames_dropped"] += 1
                continue
            self._send(f)
        if self._drop_ends > 0:
            self._drop_ends -= 1
            self._stats["frames_dropped"] += 1
            return
        bridge_us = int((now - self._t_boot) * 1e6) & 0xFFFFFFFF
        self._send(proto.CycleEnd(seq=self._seq, n_frames=len(frames), n_cells=len(cells), boot_id=self.boot_id,
                                  bridge_time_us=bridge_us))

    def _run(self) -> None:
        link = self._link
        assert link is not None
        with self._lock:
            self._boot()
        next_cycle = time.monotonic()
        next_status = next_cycle + proto.STATUS_PERIOD_S
        while not self._stop.is_set():
            got = link.recv(max(0.0, min(next_cycle - time.monotonic(), 0.02)))
            with self._lock:
                downtime, self._restart_downtime = self._restart_downtime, None
            if downtime is not None:  # power cycle: silent, then a new boot
                self._silent(link, downtime)
                with self._lock:
                    self.boot_id = (self.boot_id + 1) & 0xFF
                    self._boot()
                next_cycle = time.monotonic()
                continue
            now = time.monotonic()
            with self._lock:
                if now < self._silent_until:
                    next_cycle = now + 1.0 / self.rate_hz
                    continue
                if got is not None:
                    self._handle(*got)
                if now >= next_cycle:
                    if self._streaming:
                        self._cycle(now)
                    period = 1.0 / self.rate_hz
                    next_cycle += period
                    if next_cycle < now - period:
                        next_cycle = now + period  # fell behind (a loaded machine): no burst of catch-up cycles
                if now >= next_status:
                    self._send(self._status())
                    next_status = now + proto.STATUS_PERIOD_S

    def _silent(self, link: _Link, duration_s: float) -> None:
        """A powered-off bridge: read and discard whatever arrives (the slcan adapter still answers its own commands)."""
        end = time.monotonic() + duration_s
        while not self._stop.is_set() and time.monotonic() < end:
            link.recv(min(0.01, max(0.0, end - time.monotonic())))
