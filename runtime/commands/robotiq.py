"""``vtgrasp robotiq``: talk to a Robotiq gripper over Modbus RTU; ``vtgrasp robotiq-emulator``: serve an emulated one.

``vtgrasp robotiq --port PORT [--model 3f|2f] [--slave-id 9] [--timeout-s S] [--wait-s W]
status|activate|reset|open|close [--mode pinch] [--position N --speed N --force N] [--force-activate]``

stdout is one JSON object, the decoded status after the action; errors go to stderr. Exit codes: 0 success, 3 device fault
(the message names the fault and what to do), 2 communication failure (the message names the port and what was tried) or
bad arguments. Bounded: each bus transaction gives up after 3 attempts of ``--timeout-s`` S; all waits for the gripper
(activation, mode change, motion) share one budget of ``--wait-s`` W; so a command ends within about W + 3 x S (the
worst case is a transaction that fails just after the waits), whatever the device does.

``vtgrasp robotiq-emulator --model 3f|2f --pty`` prints the path of its port (and nothing else) on the first line of
stdout and serves until SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import threading
import time
from types import FrameType

ACTIONS = ("status", "activate", "reset", "open", "close")
MODES = ("basic", "pinch", "wide", "scissor")
RETRIES = 2  # fixed for the CLI so that --timeout-s bounds every transaction at (RETRIES + 1) x S


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "robotiq", help="read or drive a Robotiq 3F / 2F gripper over Modbus RTU",
        description="Read or drive a Robotiq gripper. Prints the decoded status as one JSON object. "
                    "Exit 0 ok, 2 communication failure, 3 device fault.")
    p.add_argument("action", choices=ACTIONS)
    p.add_argument("--port", required=True, help="serial device, e.g. /dev/serial/by-id/usb-FTDI_... or /dev/ttyUSB0")
    p.add_argument("--model", choices=("3f", "2f"), default="3f")
    p.add_argument("--slave-id", type=int, default=9, help="Modbus unit id (default 9)")
    p.add_argument("--baudrate", type=int, default=115200)
    p.add_argument("--timeout-s", type=float, default=0.1, help="reply timeout per attempt; 3 attempts per transaction")
    p.add_argument("--wait-s", type=float, default=15.0,
                   help="longest total wait for activation, mode change and motion (default 15)")
    p.add_argument("--mode", choices=MODES, help="grasping mode to set first (3F; activate/open/close)")
    p.add_argument("--position", type=int, help="goal 0..255 (default: 0 for open, 255 for close)")
    p.add_argument("--speed", type=int, default=255, help="0..255 (default 255)")
    p.add_argument("--force", type=int, default=150, help="0..255 (default 150)")
    p.add_argument("--force-activate", action="store_true",
                   help="activate even if already active (reset first; needed after a major fault). "
                        "This sweeps the fingers and drops what they hold.")
    p.set_defaults(func=run_robotiq)

    e = subparsers.add_parser(
        "robotiq-emulator", help="serve an emulated Robotiq gripper (Modbus RTU) on a pty or a serial port",
        description="Prints the port path on the first line, then serves until SIGTERM/SIGINT.")
    e.add_argument("--model", choices=("3f", "2f"), default="3f")
    e.add_argument("--slave-id", type=int, default=9)
    where = e.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="serve on a new pty pair")
    where.add_argument("--serial", metavar="PORT", help="serve on this serial port")
    e.add_argument("--link", help="path of the symlink to the pty (default: one in a new temp dir)")
    e.add_argument("--baudrate", type=int, default=115200, help="with --serial")
    e.add_argument("--fast", action="store_true", help="timings scaled down about 20x (for tests)")
    e.add_argument("--activation-time-s", type=float, help="override the activation time")
    e.add_argument("--reply-delay-s", type=float, help="processing delay before each reply")
    e.set_defaults(func=run_emulator)


class _Budget:
    """One shared budget for every wait of a command."""

    def __init__(self, seconds: float) -> None:
        self.deadline = time.monotonic() + seconds

    def left(self) -> float:
        return max(self.deadline - time.monotonic(), 0.0)


def _quiet_vendor_logs(verbose: int) -> None:
    # pymodbus logs every failed attempt at ERROR; our error message already says what was tried.
    if verbose < 2:
        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


def run_robotiq(args: argparse.Namespace) -> int:
    from hal.errors import ConfigError
    from hal.robotiq.config import RobotiqConfig
    from hal.robotiq.driver import RobotiqGripper
    from hal.types import FingerCommand, GripperMode

    _quiet_vendor_logs(getattr(args, "verbose", 0))
    if args.mode and args.action in ("status", "reset"):
        raise ConfigError("--mode", f"applies to activate, open and close, not {args.action}")
    if args.wait_s < 0:
        raise ConfigError("--wait-s", f"must be >= 0, got {args.wait_s}")
    mode = GripperMode[args.mode.upper()] if args.mode else None
    goal = None
    if args.action in ("open", "close"):
        position = args.position if args.position is not None else (0 if args.action == "open" else 255)
        goal = FingerCommand(position=position, speed=args.speed, force=args.force)  # validated before any I/O
    config = RobotiqConfig(port=args.port, model=args.model, slave_id=args.slave_id, baudrate=args.baudrate,
                           timeout_s=args.timeout_s, retries=RETRIES)
    budget = _Budget(args.wait_s)
    with RobotiqGripper(config) as gripper:
        if args.action == "status":
            st = gripper.status()
        elif args.action == "reset":
            st = gripper.reset(timeout_s=budget.left())
        elif args.action == "activate":
            st = gripper.activate(force=args.force_activate, timeout_s=budget.left())
            if mode is not None:
                st = gripper.set_mode(mode, timeout_s=budget.left())
        else:
            assert goal is not None
            if mode is not None:
                gripper.set_mode(mode, timeout_s=budget.left())
            st = gripper.move(goal.position, speed=goal.speed, force=goal.force, timeout_s=budget.left())
    print(json.dumps(st.to_dict()))
    return 0


def run_emulator(args: argparse.Namespace) -> int:
    from hal.robotiq.emulator import EmulatorConfig, RobotiqEmulator

    config = EmulatorConfig.fast() if args.fast else EmulatorConfig()
    overrides = {k: v for k, v in (("activation_time_s", args.activation_time_s), ("reply_delay_s", args.reply_delay_s))
                 if v is not None}
    if overrides:
        config = dataclasses.replace(config, **overrides)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    emulator = RobotiqEmulator(args.model, slave_id=args.slave_id, config=config)
    try:
        port = emulator.serve_pty(link=args.link) if args.pty else emulator.serve_serial(args.serial, baudrate=args.baudrate)
        print(port, flush=True)
        logging.getLogger(__name__).info("%s serving on %s until SIGTERM", emulator, port)
        while not stop.wait(0.5):
            pass
    finally:
        emulator.close()
    return 0
