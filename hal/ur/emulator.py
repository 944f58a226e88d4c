"""A stand-in for a Universal Robots controller, for tests and offline runs. It is not a full controller.

What it speaks, on the controller's fixed ports of one host address:

- RTDE (30004), protocol version 2, byte for byte as :mod:`hal.ur.rtde` documents: protocol and controller-version
  requests, output recipes (the variables in :data:`hal.ur.rtde.OUTPUT_TYPES`; others answer ``NOT_FOUND``), input
  recipes (accepted, ignored), start/pause, and DATA packages at ``rate_hz``. ur_rtde's ``RTDEReceiveInterface`` connects
  to it unchanged.
- The dashboard server (29999): the text lines ``unlock protective stop``, ``close safety popup``, ``safetystatus``,
  ``safetymode``, ``robotmode``, ``is in remote control``, ``PolyscopeVersion``, and emulator-only lines starting with
  ``emulator`` for fault injection: ``emulator protective stop``, ``emulator estop``, ``emulator release estop``,
  ``emulator freeze`` / ``emulator thaw`` (stop / resume the RTDE stream), ``emulator drop`` (close every RTDE connection),
  ``emulator obstacle Z`` (a protective stop when the TCP goes below height Z; ``emulator obstacle none`` clears it).
- The script port (30003): the URScript lines ``movel(p[x, y, z, rx, ry, rz], a=A, v=V)`` and ``stopl(A)`` only.
  Moves are straight lines with a trapezoidal speed profile (acceleration ``a``, cruise ``v``), the orientation slerped
  along. Lines it does not understand are logged and ignored (a controller would raise a pendant error).

Not emulated: ur_rtde's uploaded control script and its register protocol (so ``control="rtde"`` cannot run against it),
joint space, kinematics and singularities, payload, force limits, the primary/secondary state streams.

Run it as ``python -m hal.ur.emulator --host 127.0.0.2``; it prints ``ready`` when it listens.
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from hal.geometry import Pose, matrix_to_rotvec, slerp_rotation
from hal.ur import rtde
from hal.ur.rtde import (
    OUTPUT_TYPES,
    PORT_DASHBOARD,
    PORT_REALTIME,
    PORT_RTDE,
    PackageType,
    RobotMode,
    RuntimeState,
    SafetyMode,
    matrix_to_pose,
    pose_to_matrix,
)

log = logging.getLogger(__name__)

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_MOVEL = re.compile(
    rf"^\s*movel\(\s*p\[\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\]"
    rf"\s*,\s*a\s*=\s*({_NUM})\s*,\s*v\s*=\s*({_NUM})\s*\)\s*$"
)
_STOPL = re.compile(rf"^\s*stopl\(\s*({_NUM})\s*\)\s*$")
ROT_LENGTH_M_PER_RAD = 0.1  # a pure rotation counts as this path length per radian for the speed profile
INPUT_TYPES = {**{f"input_int_register_{i}": "INT32" for i in range(48)},
               **{f"input_double_register_{i}": "DOUBLE" for i in range(48)}}


class URControllerEmulator:
    """The emulated controller: TCP state, motion, safety state, and the three servers."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        *,
        rtde_port: int = PORT_RTDE,
        dashboard_port: int = PORT_DASHBOARD,
        script_port: int = PORT_REALTIME,
        rate_hz: float = 125.0,
        initial_pose: Sequence[float] = (0.3, -0.1, 0.4, math.pi, 0.0, 0.0),
        controller_version: tuple[int, int, int, int] = (5, 11, 0, 0),
    ) -> None:
        self.host = host
        self.ports = {"rtde": rtde_port, "dashboard": dashboard_port, "script": script_port}
        self.rate_hz = rate_hz
        self.controller_version = controller_version
        self._lock = threading.Lock()
        self._T: Pose = pose_to_matrix(initial_pose)
        self._start_T: Pose = self._T.copy()
        self._goal: Pose | None = None
        self._path_len = 0.0
        self._progress = 0.0
        self._speed = 0.0
        self._v_max = 0.0
        self._acc = 1.0
        self._stopping_decel: float | None = None
        self.safety_mode = SafetyMode.NORMAL
        self.robot_mode = RobotMode.RUNNING
        self.runtime_state = RuntimeState.STOPPED
        self.frozen = False
        self.obstacle_z_m: float | None = None
        self.moves_received = 0
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._servers: list[socket.socket] = []
        self._clients: list[socket.socket] = []
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> URControllerEmulator:
        for name, port in self.ports.items():
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind((self.host, port))
            srv.listen(4)
            srv.settimeout(0.2)
            self._servers.append(srv)
            handler = {"rtde": self._serve_rtde, "dashboard": self._serve_dashboard, "script": self._serve_script}[name]
            self._spawn(self._accept_loop, srv, handler)
        self._spawn(self._physics)
        return self

    def stop(self) -> None:
        self._stop.set()
        for s in self._servers + self._clients:
            try:
                s.close()
            except OSError:
                log.debug("socket already closed")
        for t in self._threads:
            t.join(timeout=1.0)

    def _spawn(self, target: Any, *args: Any) -> None:
        t = threading.Thread(target=target, args=args, daemon=True)
        t.start()
        self._threads.append(t)

    def _accept_loop(self, srv: socket.socket, handler: Any) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(conn)
            self._spawn(handler, conn)

    # ------------------------------------------------------------------ robot state

    def tcp_pose(self) -> list[float]:
        with self._lock:
            return matrix_to_pose(self._T)

    def _physics(self) -> None:
        dt = 0.002
        while not self._stop.wait(dt):
            with self._lock:
                self._step(dt)

    def _step(self, dt: float) -> None:
        if self._goal is None:
            self._speed = 0.0
            return
        if self.safety_mode not in rtde.MOVING_SAFETY_MODES:
            self._halt()
            return
        remaining = max(self._path_len - self._progress, 0.0)
        decel = self._stopping_decel if self._stopping_decel is not None else self._acc
        if self._stopping_decel is not None or remaining <= self._speed**2 / (2 * decel) + 1e-9:
            self._speed = max(self._speed - decel * dt, 0.0)
            if self._speed == 0.0 and self._stopping_decel is not None:
                self._halt()
                return
        else:
            self._speed = min(self._speed + self._acc * dt, self._v_max)
        self._progress = min(self._progress + max(self._speed, 1e-4) * dt, self._path_len)
        s = 1.0 if self._path_len <= 0 else self._progress / self._path_len
        T = np.eye(4)
        T[:3, :3] = slerp_rotation(self._start_T[:3, :3], self._goal[:3, :3], s)
        T[:3, 3] = (1 - s) * self._start_T[:3, 3] + s * self._goal[:3, 3]
        self._T = T
        if self.obstacle_z_m is not None and T[2, 3] < self.obstacle_z_m:
            log.info("emulator: TCP hit the obstacle at z=%.3f: protective stop", self.obstacle_z_m)
            self.safety_mode = SafetyMode.PROTECTIVE_STOP
            self._halt()
            return
        if s >= 1.0:
            self._halt()

    def _halt(self) -> None:
        self._goal = None
        self._speed = 0.0
        self._stopping_decel = None
        self.runtime_state = RuntimeState.STOPPED

    def movel(self, pose: Sequence[float], a: float, v: float) -> bool:
        with self._lock:
            if self.safety_mode not in rtde.MOVING_SAFETY_MODES or self.robot_mode != RobotMode.RUNNING:
                log.warning("emulator: movel refused in safety mode %s", self.safety_mode.name)
                return False
            self.moves_received += 1
            goal = pose_to_matrix(pose)
            self._start_T = self._T.copy()
            self._goal = goal
            angle = float(np.linalg.norm(matrix_to_rotvec(self._start_T[:3, :3].T @ goal[:3, :3])))
            self._path_len = float(np.linalg.norm(goal[:3, 3] - self._start_T[:3, 3])) + ROT_LENGTH_M_PER_RAD * angle
            self._progress = 0.0
            self._v_max = max(v, 1e-4)
            self._acc = max(a, 1e-3)
            self._stopping_decel = None
            self.runtime_state = RuntimeState.PLAYING
            return True

    def stopl(self, a: float) -> None:
        with self._lock:
            if self._goal is not None:
                self._stopping_decel = max(a, 1e-3)

    def _values(self, names: Sequence[str]) -> list[Any]:
        with self._lock:
            pose = matrix_to_pose(self._T)
            status_bits = 1 << (self.safety_mode - 1) if self.safety_mode <= 10 else 0
            if self.safety_mode in (SafetyMode.SYSTEM_EMERGENCY_STOP, SafetyMode.ROBOT_EMERGENCY_STOP):
                status_bits |= 1 << rtde.SAFETY_BIT_EMERGENCY_STOPPED
            speed = [0.0] * 6
            if self._goal is not None and self._path_len > 0:
                direction = (self._goal[:3, 3] - self._start_T[:3, 3]) / self._path_len
                speed[:3] = (direction * self._speed).tolist()
            table: dict[str, Any] = {
                "timestamp": time.monotonic() - self._t0,
                "actual_TCP_pose": pose,
                "target_TCP_pose": matrix_to_pose(self._goal) if self._goal is not None else pose,
                "actual_TCP_speed": speed,
                "actual_q": [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
                "robot_mode": int(self.robot_mode),
                "safety_mode": int(self.safety_mode),
                "safety_status_bits": status_bits,
                "robot_status_bits": 0b1011 if self.robot_mode == RobotMode.RUNNING else 0,
                "runtime_state": int(self.runtime_state),
                "speed_scaling": 1.0,
            }
        return [table[n] for n in names]

    # ------------------------------------------------------------------ RTDE

    def _serve_rtde(self, conn: socket.socket) -> None:
        conn.settimeout(0.002)
        buffer = b""
        outputs: tuple[list[str], list[str]] | None = None
        started = False
        period = 1.0 / self.rate_hz
        next_send = time.monotonic()
        next_input_id = 2
        try:
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(65536)
                    if not chunk:
                        return
                    buffer += chunk
                except TimeoutError:
                    pass
                packages, buffer = rtde.split_packages(buffer)
                for ptype, payload in packages:
                    if ptype == PackageType.REQUEST_PROTOCOL_VERSION:
                        (version,) = struct.unpack(">H", payload[:2])
                        conn.sendall(rtde.encode(ptype, bytes([1 if version == rtde.PROTOCOL_VERSION else 0])))
                    elif ptype == PackageType.GET_URCONTROL_VERSION:
                        conn.sendall(rtde.encode(ptype, struct.pack(">IIII", *self.controller_version)))
                    elif ptype == PackageType.CONTROL_PACKAGE_SETUP_OUTPUTS:
                        freq, names = rtde.decode_setup_outputs(payload)
                        types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
                        outputs = (names, types) if "NOT_FOUND" not in types else None
                        period = 1.0 / min(freq, self.rate_hz) if freq > 0 else 1.0 / self.rate_hz
                        conn.sendall(rtde.encode_setup_reply(ptype, 1 if outputs else 0, types))
                    elif ptype == PackageType.CONTROL_PACKAGE_SETUP_INPUTS:
                        names = rtde.decode_setup_inputs(payload)
                        types = [INPUT_TYPES.get(n, "NOT_FOUND") for n in names]
                        conn.sendall(rtde.encode_setup_reply(ptype, next_input_id, types))
                        next_input_id += 1
                    elif ptype == PackageType.CONTROL_PACKAGE_START:
                        started = outputs is not None
                        conn.sendall(rtde.encode(ptype, bytes([1 if started else 0])))
                    elif ptype == PackageType.CONTROL_PACKAGE_PAUSE:
                        started = False
                        conn.sendall(rtde.encode(ptype, b"\x01"))
                    elif ptype == PackageType.DATA_PACKAGE:
                        pass  # input registers: nothing in the emulator reads them
                    else:
                        log.warning("emulator: unknown RTDE package type %d", ptype)
                now = time.monotonic()
                if started and outputs is not None and not self.frozen and now >= next_send:
                    conn.sendall(rtde.encode_data(1, outputs[1], self._values(outputs[0])))
                    next_send = max(next_send + period, now)
        except OSError as exc:
            log.info("emulator: RTDE client gone: %s", exc)
        finally:
            self._forget(conn)

    def _forget(self, conn: socket.socket) -> None:
        try:
            conn.close()
        except OSError:
            log.debug("socket already closed")
        if conn in self._clients:
            self._clients.remove(conn)

    def drop_rtde_clients(self) -> None:
        """Close every RTDE connection: a pulled network cable, seen from the client."""
        for c in list(self._clients):
            try:
                if c.getsockname()[1] == self.ports["rtde"]:
                    c.shutdown(socket.SHUT_RDWR)
            except OSError:
                log.debug("socket already closed")

    # ------------------------------------------------------------------ dashboard

    def dashboard_reply(self, line: str) -> str:
        cmd = line.strip()
        low = cmd.lower()
        if low == "unlock protective stop":
            with self._lock:
                if self.safety_mode == SafetyMode.PROTECTIVE_STOP:
                    self.safety_mode = SafetyMode.NORMAL
                    return "Protective stop releasing"
            return "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop"
        if low == "close safety popup":
            return "closing safety popup"
        if low in ("safetystatus", "safetymode"):
            return f"{'Safetystatus' if low == 'safetystatus' else 'Safetymode'}: {self.safety_mode.name}"
        if low == "robotmode":
            return f"Robotmode: {self.robot_mode.name}"
        if low == "is in remote control":
            return "true"
        if low == "polyscopeversion":
            return "URSoftware {}.{}.{}.{} (emulator)".format(*self.controller_version)
        if low.startswith("emulator "):
            return self._inject(low[len("emulator "):])
        return f"could not understand: '{cmd}'"

    def _inject(self, what: str) -> str:
        with self._lock:
            if what == "protective stop":
                self.safety_mode = SafetyMode.PROTECTIVE_STOP
                self._halt()
            elif what == "estop":
                self.safety_mode = SafetyMode.ROBOT_EMERGENCY_STOP
                self._halt()
            elif what == "release estop":
                self.safety_mode = SafetyMode.NORMAL
            elif what == "freeze":
                self.frozen = True
            elif what == "thaw":
                self.frozen = False
            elif what.startswith("obstacle "):
                arg = what.split()[1]
                self.obstacle_z_m = None if arg == "none" else float(arg)
            elif what == "moves":
                return f"moves {self.moves_received}"
            elif what != "drop":
                return f"unknown injection '{what}'"
        if what == "drop":
            self.drop_rtde_clients()
        return f"ok {what}"

    def _lines(self, conn: socket.socket) -> Iterator[str]:
        """The newline-terminated lines a client sends, until it closes or the emulator stops (OSError passes through)."""
        conn.settimeout(0.5)
        buffer = b""
        while not self._stop.is_set():
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            if not chunk:
                return
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                yield line.decode("ascii", "replace")

    def _serve_dashboard(self, conn: socket.socket) -> None:
        try:
            conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
            for line in self._lines(conn):
                conn.sendall((self.dashboard_reply(line) + "\n").encode())
        except OSError as exc:
            log.info("emulator: dashboard client gone: %s", exc)
        finally:
            self._forget(conn)

    # ------------------------------------------------------------------ URScript

    def run_script_line(self, line: str) -> bool:
        m = _MOVEL.match(line)
        if m:
            vals = [float(g) for g in m.groups()]
            return self.movel(vals[:6], a=vals[6], v=vals[7])
        m = _STOPL.match(line)
        if m:
            self.stopl(float(m.group(1)))
            return True
        if line.strip():
            log.warning("emulator: URScript not understood (ignored): %r", line)
        return False

    def _serve_script(self, conn: socket.socket) -> None:
        try:
            for line in self._lines(conn):
                self.run_script_line(line)
        except OSError as exc:
            log.info("emulator: script client gone: %s", exc)
        finally:
            self._forget(conn)


class EmulatorProcess:
    """Runs the emulator in a child process (ur_rtde's connect holds the GIL, so it cannot share one with its server).

    ``with EmulatorProcess("127.0.0.2") as emu: emu.dashboard("emulator protective stop")``.
    """

    def __init__(self, host: str, *, rate_hz: float = 125.0, start_timeout_s: float = 10.0) -> None:
        self.host = host
        self.rate_hz = rate_hz
        self.start_timeout_s = start_timeout_s
        self._proc: Any = None
        self._log: Any = None

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self._log = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: a full pipe would block the emulator
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "hal.ur.emulator", "--host", self.host, "--rate-hz", str(self.rate_hz)],
            stdout=subprocess.DEVNULL, stderr=self._log, text=True,
        )
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            try:
                with socket.create_connection((self.host, PORT_DASHBOARD), timeout=0.5):
                    return
            except OSError:
                if self._proc.poll() is not None:
                    raise RuntimeError(f"emulator exited: {self.log_text()}") from None
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"emulator did not listen on {self.host} within {self.start_timeout_s} s")

    def log_text(self) -> str:
        """What the emulator logged so far."""
        self._log.seek(0)
        text: str = self._log.read()
        return text

    def dashboard(self, line: str, *, timeout_s: float = 2.0) -> str:
        """Send one dashboard line (real commands or ``emulator ...`` injections) and return the reply."""
        with socket.create_connection((self.host, PORT_DASHBOARD), timeout=timeout_s) as s:
            f = s.makefile("rwb")
            f.readline()  # welcome
            f.write(line.encode() + b"\n")
            f.flush()
            return f.readline().decode().strip()

    def stop(self) -> None:
        if self._proc is None:
            return
        self._proc.terminate()
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=5.0)
        self._proc = None
        self._log.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Universal Robots controller stand-in (RTDE, dashboard, movel/stopl)")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--rate-hz", type=float, default=125.0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")
    emu = URControllerEmulator(args.host, rate_hz=args.rate_hz).start()
    sys.stderr.write(f"ready on {args.host}\n")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


if __name__ == "__main__":
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    sys.exit(main())
