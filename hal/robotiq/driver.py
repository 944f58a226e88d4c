"""The Robotiq 3-Finger / 2F gripper over Modbus RTU, implementing :class:`hal.interfaces.Gripper`.

Where it differs from, or adds to, the interface's docstrings:

- ``connect()`` opens the port and reads one status (DeviceInitError if the gripper does not answer); it never writes.
  With ``poll_hz > 0`` it starts the polling thread (:mod:`hal.robotiq.poller`).
- ``activate()`` sends nothing when the gripper is already active (gACT = 1 and gIMC = 3, 2F: gSTA = 3), also when an
  activation or mode change is already in progress (it then only waits). A major fault (e.g. 0x0F after an
  auto-release) raises DeviceFaultError unless ``force=True``, which resets and activates again: a restarted driver never
  sweeps the fingers of a gripper that holds something.
- Faults while waiting: a major fault, or "activation bit must be set" (0x07), raises DeviceFaultError at once; priority
  faults (action delayed until activation / mode change completes) and minor faults are waited out, and raise
  DeviceFaultError instead of DeviceTimeoutError if still present at the timeout.
- ``set_mode()`` sends the mode with rGTO set and the fingers' goal open (the 3F opens its fingers to change mode) and waits
  for gMOD to match and gIMC = 3. On the 2F only BASIC exists (other modes: ConfigError).
- ``stop()`` rewrites the last goal with rGTO cleared and the fingers' present positions as goal, keeping rACT as the
  gripper reports it (so stopping a reset gripper never activates it).
- ``command()`` never activates implicitly: every command carries rACT = 1, so a goal sent to a reset gripper would
  activate it (and sweep the fingers). Such a goal raises DeviceFaultError 0x07 ("activate first") before anything is
  sent; so do ``set_mode()`` and ``auto_release()`` on a reset gripper. A command with rACT = 1 and no goal is an explicit
  activation request and is sent.
- ``status()`` without a poller is a bus round trip; with one it is the newest sample (``max_age_s`` checks its age,
  and a poll failure newer than the sample raises StaleDataError). ``timestamp_s`` is when the request that read the
  status was sent: the gripper sampled it after that instant (the reply may arrive later on a loaded host).
- Several grippers on one RS-485 bus (distinct ``slave_id``, same ``port``) share the port within a process.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from hal.errors import (
    ConfigError,
    DeviceFaultError,
    DeviceInitError,
    DeviceTimeoutError,
    FaultInfo,
    FaultSeverity,
    HalError,
)
from hal.interfaces import Gripper
from hal.lifecycle import DeviceLifecycle
from hal.robotiq.codec import command_to_raw, command_words, decode_status
from hal.robotiq.config import RobotiqConfig
from hal.robotiq.faults import fault_info
from hal.robotiq.poller import StatusPoller
from hal.robotiq.registers import COMMAND_ADDRESS, FC_READ_HOLDING, FC_READ_INPUT, STATUS_ADDRESS, STATUS_REGISTERS
from hal.robotiq.transport import ModbusRtuTransport, TransportStats
from hal.types import ActivationState, FingerCommand, GripperCommand, GripperMode, GripperStatus, MotionState

logger = logging.getLogger(__name__)

ACTIVATION_REQUIRED = 0x07  # both models: "the activation bit must be set before any action"
AUTO_RELEASE_CODES = frozenset({0x0B, 0x0F})  # both models: auto-release in progress / completed


def _bare(exc: HalError) -> str:
    """The message of ``exc`` without its device prefix and hint (to nest it in another error)."""
    text = str(exc)
    if exc.device and text.startswith(f"{exc.device}: "):
        text = text[len(exc.device) + 2:]
    if exc.hint and text.endswith(f" (fix: {exc.hint})"):
        text = text[: -len(f" (fix: {exc.hint})")]
    return text


def _not_activated(model: str) -> FaultInfo:
    # What the gripper itself reports for an action without rACT (0x07 on both models). Raised by the driver before
    # anything is sent, because every command carries rACT = 1 and would activate (sweep the fingers of) a reset gripper.
    return FaultInfo(ACTIVATION_REQUIRED, f"the gripper is not activated ({fault_info(model, ACTIVATION_REQUIRED).meaning}); "
                     "the driver never activates it implicitly", FaultSeverity.PRIORITY,
                     "activate first: activate() / `vtgrasp robotiq activate`")


def _summary(st: GripperStatus) -> str:
    pos = ",".join(f"{k}={f.position}" for k, f in st.fingers.items())
    fault = f" fault=0x{st.fault.code:02X}" if st.fault.is_fault else ""
    return (f"act={int(st.activated)} {st.activation.name.lower()} mode={st.mode.name.lower()} go={int(st.go)} "
            f"motion={st.motion.name.lower()} {pos}{fault}")


class RobotiqGripper(DeviceLifecycle, Gripper):
    """A Robotiq gripper on a serial port (``gripper.type: robotiq``)."""

    config_class = RobotiqConfig

    def __init__(self, config: RobotiqConfig, **deps: Any) -> None:
        if not isinstance(config, RobotiqConfig):
            raise ConfigError("gripper", f"expected a RobotiqConfig, got {type(config).__name__}")
        if deps:
            logger.debug("RobotiqGripper ignores dependencies %s (real hardware needs none)", sorted(deps))
        self.config = config
        self._transport = ModbusRtuTransport(
            port=config.port, slave_id=config.slave_id, baudrate=config.baudrate, timeout_s=config.timeout_s,
            retries=config.retries, low_latency=config.low_latency, receive_mode=config.receive_mode, label=str(self),
        )
        self._status_fc = FC_READ_INPUT if config.status_read == "input" else FC_READ_HOLDING
        self._n_status = STATUS_REGISTERS[config.model]
        self._poller: StatusPoller | None = None
        self._connected = False
        self._last_status: GripperStatus | None = None
        self._status_lock = threading.Lock()
        self._last_sent: GripperCommand | None = None
        self._last_sent_t = 0.0
        self.activations_sent = 0  # activation commands this driver instance has written

    def __str__(self) -> str:
        label = f"{self.config.name}: " if self.config.name else ""
        return f"robotiq-{self.config.model}({label}{self.config.port}, slave {self.config.slave_id})"

    def __repr__(self) -> str:
        return f"RobotiqGripper({self})"

    # --- lifecycle ----------------------------------------------------------------------------------------------------

    def _open(self) -> None:
        self._transport.open()
        try:
            st = self._read_status()
        except HalError as exc:
            raise DeviceInitError(
                f"opened {self.config.port} but no {self.config.model.upper()} gripper answered as slave "
                f"{self.config.slave_id}: {_bare(exc)}", device=str(self),
                hint=exc.hint or "check power, wiring, the model, the slave id and the baud rate (docs/robotiq.md)",
            ) from exc
        self._connected = True
        if self.config.poll_hz > 0:
            self._poller = StatusPoller(self._read_status, rate_hz=self.config.poll_hz, name=str(self), initial=st)
            self._poller.start()
        logger.info("%s: connected: %s", self, _summary(st))

    def _release(self) -> None:
        poller, self._poller = self._poller, None
        if poller is not None:
            poller.stop(timeout_s=self.config.transaction_limit_s + 1.0)
        self._transport.close()
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    # --- extras beyond the interface ----------------------------------------------------------------------------------

    @property
    def transport_stats(self) -> TransportStats:
        return self._transport.stats

    @property
    def poller(self) -> StatusPoller | None:
        return self._poller

    @property
    def last_status(self) -> GripperStatus | None:
        """The newest status this driver has seen (from any read), without I/O."""
        return self._last_status

    # --- bus I/O ------------------------------------------------------------------------------------------------------

    def _read_status(self) -> GripperStatus:
        # Stamped with the time the request was sent: the gripper sampled the registers after it. (The reply's arrival
        # can lag on a loaded host, and a late-arriving old status must not pass for one taken after a command.)
        words, t_sent = self._transport.read_registers_stamped(STATUS_ADDRESS, self._n_status, function=self._status_fc)
        st = decode_status(self.config.model, words, timestamp_s=t_sent)
        with self._status_lock:  # the poller thread and direct reads both land here: keep the newest
            if self._last_status is None or st.timestamp_s >= self._last_status.timestamp_s:
                self._last_status = st
        return st

    def _write(self, cmd: GripperCommand) -> None:
        words = command_words(cmd, self.config.model, auto_release_open=self.config.auto_release_open)
        self._transport.write_registers(COMMAND_ADDRESS, words)
        self._last_sent = cmd
        self._last_sent_t = time.monotonic()  # after the gripper acknowledged the write: statuses requested later follow it

    def _fresh_status(self, after_t: float | None = None) -> GripperStatus:
        """A status measured after ``after_t`` (default: now): the next poller sample, or a bus read."""
        if self._poller is None:
            return self._read_status()
        t = time.monotonic() if after_t is None else after_t
        return self._poller.wait_newer(t, timeout_s=self.config.transaction_limit_s + 2 * self._poller.period_s + 0.05)

    # --- waiting ------------------------------------------------------------------------------------------------------

    def _raise_if_fatal(self, fault: FaultInfo, expected: frozenset[int]) -> None:
        if not fault.is_fault or fault.code in expected:
            return
        if fault.severity == FaultSeverity.MAJOR or (fault.code & 0x0F) == ACTIVATION_REQUIRED:
            raise DeviceFaultError(fault, device=str(self))

    def _wait(
        self,
        done: Callable[[GripperStatus], bool],
        *,
        timeout_s: float,
        what: str,
        deadline: float | None = None,
        expected_faults: frozenset[int] = frozenset(),
        check_faults: bool = True,
    ) -> GripperStatus:
        """Poll fresh statuses until ``done``; ``deadline`` (monotonic) defaults to now + ``timeout_s``, which is what
        errors report."""
        if timeout_s < 0:
            raise ConfigError("timeout_s", f"must be >= 0, got {timeout_s}")
        if deadline is None:
            deadline = time.monotonic() + timeout_s
        after = self._last_sent_t
        pending: FaultInfo | None = None
        while True:
            st = self._fresh_status(after)
            after = st.timestamp_s
            if check_faults:
                self._raise_if_fatal(st.fault, expected_faults)
                pending = st.fault if st.fault.is_fault and st.fault.code not in expected_faults else None
            if done(st):
                return st
            now = time.monotonic()
            if now >= deadline:
                if pending is not None:
                    raise DeviceFaultError(pending, device=str(self))
                raise DeviceTimeoutError(f"{what} did not complete within {timeout_s:.3g} s (last status: {_summary(st)})",
                                         device=str(self), hint="raise the timeout, or check what blocks the gripper")
            if self._poller is None:
                time.sleep(min(self.config.wait_poll_s, max(deadline - now, 0.0)))

    def _command_taken(self, st: GripperStatus) -> bool:
        """Whether ``st`` already reflects the last command (the gripper reads commands at its 200 Hz cycle)."""
        cmd = self._last_sent
        if cmd is None or not cmd.go:
            return True
        if st.timestamp_s - self._last_sent_t >= self.config.command_settle_s:
            return True
        if st.go and st.motion == MotionState.MOVING:
            return True
        return st.go and st.mode == cmd.mode and st.fingers["A"].requested == cmd.fingers.position

    # --- Gripper interface --------------------------------------------------------------------------------------------

    def activate(self, *, force: bool = False, timeout_s: float = 10.0) -> GripperStatus:
        self._require_connected()
        deadline = time.monotonic() + timeout_s
        st = self._fresh_status()
        fault = st.fault
        major = fault.is_fault and fault.severity == FaultSeverity.MAJOR
        if not force:
            if major or (st.activated and fault.code in AUTO_RELEASE_CODES):
                raise DeviceFaultError(fault, device=str(self))
            if st.ready:
                logger.info("%s: already active (%s): nothing sent", self, _summary(st))
                return st
        if force or not st.activated:
            if st.activated or major:
                self.reset(timeout_s=max(deadline - time.monotonic(), 0.0))
            cmd = GripperCommand(fingers=FingerCommand(position=0, speed=0, force=0), mode=self.config.activation_mode,
                                 activate=True, go=False)
            logger.info("%s: activating%s", self, " (forced)" if force else "")
            self._write(cmd)
            self.activations_sent += 1
        else:
            logger.info("%s: activation already in progress (%s): waiting, nothing sent", self, _summary(st))
        return self._wait(lambda s: s.ready, timeout_s=timeout_s, deadline=deadline, what="activation")

    def reset(self, *, timeout_s: float = 2.0) -> GripperStatus:
        self._require_connected()
        self._write(GripperCommand(fingers=FingerCommand(position=0, speed=0, force=0), activate=False, go=False))
        # Faults are not checked: a reset is how major faults are cleared, and the statuses before it takes effect
        # still show them. The returned status shows what remains.
        return self._wait(lambda s: not s.activated and s.activation == ActivationState.RESET, timeout_s=timeout_s,
                          what="reset", check_faults=False)

    def set_mode(self, mode: GripperMode, *, timeout_s: float = 5.0) -> GripperStatus:
        self._require_connected()
        mode = GripperMode(mode)
        if self.config.model == "2f":
            if mode != GripperMode.BASIC:
                raise ConfigError("mode", f"the 2F has only the basic mode, got {mode.name.lower()}")
            return self._fresh_status()
        st = self._fresh_status()
        self._raise_if_fatal(st.fault, frozenset())
        if not st.activated:
            raise DeviceFaultError(_not_activated(self.config.model), device=str(self))
        if st.mode == mode and st.ready:
            return st
        cmd = GripperCommand(
            fingers=FingerCommand(position=0, speed=self.config.default_speed, force=self.config.default_force),
            mode=mode, activate=True, go=True,
        )
        logger.info("%s: mode %s -> %s (the fingers open)", self, st.mode.name.lower(), mode.name.lower())
        self._write(self._clip(cmd))
        return self._wait(lambda s: s.mode == mode and s.ready, timeout_s=timeout_s,
                          what=f"mode change to {mode.name.lower()}")

    def _clip_finger(self, name: str, f: FingerCommand | None) -> FingerCommand | None:
        if f is None:
            return None
        c = self.config
        clipped = FingerCommand(
            position=min(max(f.position, c.position_min), c.position_max),
            speed=min(max(f.speed, c.speed_min), c.speed_max),
            force=min(max(f.force, c.force_min), c.force_max),
        )
        if clipped != f:
            logger.warning("%s: %s command clipped to the configured limits: %s -> %s", self, name, f, clipped)
        return clipped

    def _clip(self, cmd: GripperCommand) -> GripperCommand:
        fingers = self._clip_finger("finger", cmd.fingers)
        assert fingers is not None
        return dataclasses.replace(
            cmd, fingers=fingers, finger_b=self._clip_finger("finger B", cmd.finger_b),
            finger_c=self._clip_finger("finger C", cmd.finger_c), scissor=self._clip_finger("scissor", cmd.scissor),
        )

    def _activation_asked(self) -> bool:
        """The gripper is (being) activated: it says so, or this driver already sent rACT = 1."""
        st = self._last_status  # the poller keeps it current; without one it is the last status read
        return (st is not None and st.activated) or (self._last_sent is not None and self._last_sent.activate)

    def command(self, cmd: GripperCommand) -> GripperCommand:
        """As the interface says; also: a goal (rGTO) for a gripper that is not activated raises DeviceFaultError 0x07
        before anything is sent, because its rACT = 1 would activate the gripper implicitly. A command with rACT = 1 and
        no goal is an explicit activation request and is sent."""
        self._require_connected()
        sent = self._clip(cmd)
        command_to_raw(sent, self.config.model)  # ConfigError now for what the model cannot do (2F modes)
        if sent.activate and sent.go and not self._activation_asked():
            raise DeviceFaultError(_not_activated(self.config.model), device=str(self))
        self._write(sent)
        return sent

    def status(self, *, max_age_s: float | None = None) -> GripperStatus:
        self._require_connected()
        if self._poller is not None:
            return self._poller.latest(max_age_s)
        return self._read_status()

    def wait_for_motion(self, *, timeout_s: float) -> GripperStatus:
        self._require_connected()

        def done(st: GripperStatus) -> bool:
            if not self._command_taken(st):
                return False
            if st.activation in (ActivationState.ACTIVATING, ActivationState.MODE_CHANGING):
                return False
            return not st.go or st.motion != MotionState.MOVING

        return self._wait(done, timeout_s=timeout_s, what="motion")

    def stop(self) -> None:
        self._require_connected()
        # With a poller, its newest sample even if the link is flaky: a stop must still try its write.
        st = self._last_status if self._poller is not None and self._last_status is not None else self._read_status()
        last = self._last_sent

        def hold(name: str, pos: int, prev: FingerCommand | None) -> FingerCommand:
            speed = prev.speed if prev else self.config.default_speed
            force = prev.force if prev else self.config.default_force
            return FingerCommand(position=pos, speed=speed, force=force)

        fingers = st.fingers
        individual = last is not None and last.individual_fingers
        scissor = last is not None and last.individual_scissor
        cmd = GripperCommand(
            fingers=hold("A", fingers["A"].position, last.fingers if last else None),
            mode=st.mode, activate=st.activated, go=False,
            finger_b=hold("B", fingers["B"].position, last.finger_b if last else None) if individual else None,
            finger_c=hold("C", fingers["C"].position, last.finger_c if last else None) if individual else None,
            scissor=hold("S", fingers["S"].position, last.scissor if last else None) if scissor else None,
        )
        self._write(cmd)
        logger.info("%s: stop (%s)", self, _summary(st))

    def auto_release(self, *, timeout_s: float = 5.0) -> GripperStatus:
        self._require_connected()
        st = self._fresh_status()
        if not st.activated:
            raise DeviceFaultError(_not_activated(self.config.model), device=str(self))
        cmd = GripperCommand(
            fingers=FingerCommand(position=st.fingers["A"].requested, speed=self.config.default_speed,
                                  force=self.config.default_force),
            mode=st.mode, activate=True, go=False, auto_release=True,
        )
        logger.warning("%s: automatic release requested; a reset and activation will be needed after it", self)
        self._write(cmd)
        return self._wait(lambda s: (s.fault.code & 0x0F) == 0x0F, timeout_s=timeout_s, what="automatic release",
                          expected_faults=AUTO_RELEASE_CODES)

    @property
    def mode(self) -> GripperMode:
        if self._last_status is None:
            return GripperMode.BASIC
        return self._last_status.mode
