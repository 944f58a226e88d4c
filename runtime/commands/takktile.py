"""`vtgrasp takktile` (read, tare, info) and `vtgrasp takktile-emulator` (a TakkTile CAN bridge on an slcan pty).

    vtgrasp takktile --bus i2c:1 read --frames 10
    vtgrasp takktile --bus can:slcan:/dev/ttyACM0 read --frames 100 --json     # one JSON frame per line
    vtgrasp takktile --bus can:socketcan:can0 tare --frames 100
    vtgrasp takktile --bus can:slcan:PORT info
    vtgrasp takktile-emulator --slcan-pty [--cells N]                          # first line: the pty path; SIGTERM ends it
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from typing import Any

from hal.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("takktile", help="read, tare and inspect TakkTile taxels over I2C or a CAN bridge")
    p.add_argument("--bus", required=True,
                   help="i2c:N | can:slcan:PORT | can:socketcan:can0 | can:virtual:CH | can:IFACE:CHANNEL")
    p.add_argument("--layout", default=None, help="taxel layout JSON (default: the shipped default, 60 taxels across the pads)")
    p.add_argument("--calibration", default=None, help="per-taxel calibration JSON")
    p.add_argument("--rate", type=float, default=100.0, help="sampling rate in Hz (default 100)")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for each frame (default 1)")
    p.add_argument("--connect-timeout", type=float, default=2.0, help="seconds to wait for the bridge / the strips")
    p.add_argument("--can-bitrate", type=int, default=1_000_000, help="CAN bitrate where the adapter takes one")
    p.add_argument("--can-base-id", type=lambda s: int(s, 0), default=0x540, help="bridge base id (default 0x540)")
    p.add_argument("--slcan-settle", type=float, default=0.1, help="seconds to wait after opening an slcan port")
    tsub = p.add_subparsers(dest="takktile_command", metavar="ACTION", required=True)
    r = tsub.add_parser("read", help="print frames")
    r.add_argument("--frames", type=int, default=10, help="how many frames (0: until interrupted)")
    r.add_argument("--json", action="store_true", help="one JSON object per frame per line")
    r.add_argument("--tare", action="store_true", help="tare (median of 100 frames, pads free) before reading")
    r.set_defaults(func=read)
    t = tsub.add_parser("tare", help="take the baseline (median of N frames, nothing touching) and print it")
    t.add_argument("--frames", type=int, default=100)
    t.set_defaults(func=tare)
    i = tsub.add_parser("info", help="alive cells, coefficients and link counters as JSON")
    i.set_defaults(func=info)

    e = sub.add_parser("takktile-emulator", help="emulate a TakkTile CAN bridge (slcan on a pty, or a python-can bus)")
    where = e.add_mutually_exclusive_group(required=True)
    where.add_argument("--slcan-pty", action="store_true", help="serve as an slcan adapter on a new pty; prints its path")
    where.add_argument("--interface", help="a python-can interface to serve on instead (e.g. socketcan)")
    e.add_argument("--channel", default="vcan0", help="channel for --interface")
    e.add_argument("--cells", type=int, default=None, help="how many cells of the layout are wired (default all)")
    e.add_argument("--layout", default=None, help="taxel layout JSON (default: the shipped default, 60 taxels across the pads)")
    e.add_argument("--rate", type=float, default=100.0, help="cycles per second until a host asks otherwise")
    e.add_argument("--seed", type=int, default=0, help="seed of the cells' coefficients and noise")
    e.add_argument("--noise-kpa", type=float, default=0.1)
    e.add_argument("--drift-kpa-per-s", type=float, default=0.0)
    e.add_argument("--drop-probability", type=float, default=0.0, help="probability that any frame is lost")
    e.add_argument("--press", action="append", default=[], metavar="TAXEL=KPA", help="press a cell (repeatable)")
    e.add_argument("--kill", action="append", default=[], metavar="TAXEL[:MODE]",
                   help="dead cell, MODE nack|stuck|zeros|ones (repeatable)")
    e.add_argument("--can-base-id", type=lambda s: int(s, 0), default=0x540)
    e.set_defaults(func=emulator)


def _open(args: argparse.Namespace) -> Any:
    from hal.takktile.array import TakkTileArray
    from hal.takktile.config import TakkTileConfig

    cfg = TakkTileConfig(
        bus=args.bus, layout=args.layout, calibration=args.calibration, rate_hz=args.rate,
        connect_timeout_s=args.connect_timeout, can_bitrate=args.can_bitrate, can_base_id=args.can_base_id,
        slcan_settle_s=args.slcan_settle,
    )
    array = TakkTileArray(cfg)
    array.connect()
    return array


def _line(frame: Any, names: list[str]) -> str:
    valid = int(frame.valid.sum())
    touching = [names[i] for i, c in enumerate(frame.contact) if c]
    deltas = [float(d) for d in frame.delta_kpa if math.isfinite(float(d))]
    peak = max(deltas) if deltas else float("nan")
    return (f"seq {frame.seq:6d}  t {frame.timestamp_s:12.3f}  valid {valid:3d}/{frame.n_taxels}  "
            f"dropped {frame.dropped_before:3d}  max delta {peak:7.2f} kPa  contact {touching}")


def read(args: argparse.Namespace) -> int:
    if args.frames < 0:
        raise ConfigError("--frames", "must be >= 0")
    array = _open(args)
    try:
        if args.tare:
            array.tare(n_frames=100, timeout_s=max(5.0, 200.0 / args.rate))
        names = array.layout.names()
        k = 0
        while args.frames == 0 or k < args.frames:
            frame = array.read(timeout_s=args.timeout)
            print(json.dumps(frame.to_dict()) if args.json else _line(frame, names), flush=True)
            k += 1
    finally:
        array.close()
    return 0


def tare(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise ConfigError("--frames", "must be >= 1")
    array = _open(args)
    try:
        array.tare(n_frames=args.frames, timeout_s=args.frames / args.rate * 3 + 2.0)
        baseline = array.baseline_kpa
        doc = {
            "frames": args.frames,
            "baseline_kpa": {n: (None if not math.isfinite(float(b)) else round(float(b), 4))
                             for n, b in zip(array.layout.names(), baseline, strict=True)},
            "health": array.health(),
        }
    finally:
        array.close()
    print(json.dumps(doc))
    return 0


def info(args: argparse.Namespace) -> int:
    array = _open(args)
    try:
        array.read(timeout_s=args.timeout)
        coefficients = array.coefficients
        doc = {
            "bus": args.bus,
            "layout_id": array.layout.layout_id,
            "n_taxels": array.layout.n_taxels,
            "alive": [t.name for t in array.layout.taxels if coefficients[t.index] is not None],
            "coefficients": {t.name: (None if coefficients[t.index] is None else coefficients[t.index].to_dict())
                             for t in array.layout.taxels},
            "health": array.health(),
        }
    finally:
        array.close()
    print(json.dumps(doc))
    return 0


def emulator(args: argparse.Namespace) -> int:
    from hal.layout import load_layout
    from hal.takktile.emulator_can import TakkTileBridgeEmulator
    from hal.takktile.emulator_cells import DEAD_MODES

    layout = load_layout(args.layout)
    bridge = TakkTileBridgeEmulator(
        layout, interface=args.interface or "virtual", channel=args.channel, slcan_pty=bool(args.slcan_pty),
        base_id=args.can_base_id, rate_hz=args.rate, seed=args.seed, cells=args.cells, noise_kpa=args.noise_kpa,
    )
    for item in args.press:
        name, _, kpa = item.partition("=")
        try:
            bridge.press(name, float(kpa))
        except (KeyError, ValueError) as exc:
            raise ConfigError("--press", f"expected TAXEL=KPA with a taxel of the layout, got {item!r}") from exc
    for item in args.kill:
        name, _, mode = item.partition(":")
        if (mode or "nack") not in DEAD_MODES:
            raise ConfigError("--kill", f"mode must be one of {DEAD_MODES}, got {mode!r}")
        try:
            bridge.kill_cell(name, mode or "nack")
        except KeyError as exc:
            raise ConfigError("--kill", f"no taxel {name!r} in the layout") from exc
    if args.drift_kpa_per_s:
        bridge.set_drift(args.drift_kpa_per_s)
    if args.drop_probability:
        bridge.set_drop_probability(args.drop_probability)
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    bridge.start()
    try:
        print(bridge.port if args.slcan_pty else bridge.bus_string, flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        bridge.stop()
    print(json.dumps({"stopped": True, **bridge.stats()}), file=sys.stderr)
    return 0
