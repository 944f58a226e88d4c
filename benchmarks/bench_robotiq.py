"""Robotiq status rate: transactions per second over a pty against the emulator (in another process), software time per
transaction, and the rate achievable on a real 115200-baud link (wire time from frame sizes + the measured software time),
compared with the gripper's own 200 Hz register update and the 10-100 Hz loops of the open drivers.

    .venv/bin/python benchmarks/bench_robotiq.py [--n 2000]

Measured in one run, on the same machine, so the ratios hold on a noisy shared host:
- "select": this driver's transport (pymodbus client, select()-based receive);
- "pymodbus": the same driver with pymodbus's stock receive loop (1 ms polling plus a settle poll);
- the emulator's own processing per request (in-process, pure), to split the round trip into host and device parts.

A pty has no baud rate, so a round trip over it is software only (driver + kernel + emulator). The last line is one JSON
object with at least ``software_ms_per_transaction`` and ``status_hz_at_115200``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from hal.robotiq import rtu
from hal.robotiq.config import RobotiqConfig
from hal.robotiq.driver import RobotiqGripper
from hal.robotiq.emulator import EmulatorConfig, EmulatorProcess, RobotiqEmulator
from hal.robotiq.registers import GRIPPER_UPDATE_HZ, STATUS_REGISTERS

BAUD = 115200
OPEN_DRIVER_HZ = (10.0, 100.0)  # the loops of the open ROS drivers (hardware-facts.md: "slow loops")


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def measure_status(port: str, receive_mode: str, n: int) -> dict[str, float]:
    g = RobotiqGripper(RobotiqConfig(port=port, receive_mode=receive_mode, timeout_s=0.2, retries=2, low_latency=False))
    g.connect()
    try:
        for _ in range(min(200, n)):
            g.status()
        wall: list[float] = []
        cpu: list[float] = []
        t_start = time.perf_counter()
        for _ in range(n):
            t0, c0 = time.perf_counter(), time.thread_time()
            g.status()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        total = time.perf_counter() - t_start
        assert g.transport_stats.failures == 0
        return {
            "median_ms": statistics.median(wall) * 1e3, "p90_ms": percentile(wall, 0.9) * 1e3,
            "p99_ms": percentile(wall, 0.99) * 1e3, "cpu_median_ms": statistics.median(cpu) * 1e3,
            "hz": n / total, "retries": float(g.transport_stats.retries),
        }
    finally:
        g.close()


def measure_poller(port: str, rate_hz: float, seconds: float) -> float:
    g = RobotiqGripper(RobotiqConfig(port=port, poll_hz=rate_hz, timeout_s=0.2, low_latency=False))
    g.connect()
    try:
        assert g.poller is not None
        s0 = g.poller.samples
        time.sleep(seconds)
        return (g.poller.samples - s0) / seconds
    finally:
        g.close()


def measure_emulator_processing(n: int) -> float:
    emu = RobotiqEmulator("3f", config=EmulatorConfig.fast())
    frame = rtu.read_request(9, 0x07D0, 8)
    for _ in range(100):
        emu.handle_frame(frame)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        emu.handle_frame(frame)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="status transactions per receive mode")
    args = ap.parse_args()

    with EmulatorProcess("3f", config=EmulatorConfig.fast()) as emu:
        assert emu.port is not None
        fast = measure_status(emu.port, "select", args.n)
        stock = measure_status(emu.port, "pymodbus", max(args.n // 4, 200))
        fast2 = measure_status(emu.port, "select", args.n)  # again, to see the drift of a shared machine
        poll_200 = measure_poller(emu.port, 200.0, 1.0)
        poll_500 = measure_poller(emu.port, 500.0, 1.0)
    emu_ms = measure_emulator_processing(args.n)

    software_ms = min(fast["median_ms"], fast2["median_ms"])
    host_ms = max(software_ms - emu_ms, 0.0)
    req, rep = rtu.read_frame_sizes(STATUS_REGISTERS["3f"])
    frames_ms = rtu.frame_time_s(req + rep, BAUD) * 1e3
    gap_ms = 2 * rtu.silent_interval_s(BAUD) * 1e3  # end-of-frame silence after the request and after the reply
    spec_gap_ms = 2 * rtu.silent_interval_s(BAUD, spec_fixed_above_19200=True) * 1e3
    wire_ms = frames_ms + gap_ms
    hz_115200 = 1e3 / (wire_ms + software_ms)
    hz_115200_spec = 1e3 / (frames_ms + spec_gap_ms + software_ms)
    hz_115200_stock = 1e3 / (wire_ms + stock["median_ms"])
    hz_wire_only = 1e3 / wire_ms

    print(f"Robotiq 3F status read (FC03, 8 registers): {req} + {rep} bytes")
    print(f"{'':34s} {'median':>8s} {'p90':>8s} {'p99':>8s} {'cpu':>8s} {'rate':>9s}")
    for name, m in (("pty, select receive (this driver)", fast), ("pty, select receive (again)", fast2),
                    ("pty, pymodbus stock receive", stock)):
        print(f"{name:34s} {m['median_ms']:7.3f}ms {m['p90_ms']:7.3f}ms {m['p99_ms']:7.3f}ms "
              f"{m['cpu_median_ms']:7.3f}ms {m['hz']:7.0f}Hz")
    print(f"stock / select software time: {stock['median_ms'] / software_ms:.1f}x")
    print(f"emulator processing per request (in-process): {emu_ms:.3f} ms -> host share of the round trip ~{host_ms:.3f} ms")
    print(f"wire at {BAUD} baud: frames {frames_ms:.3f} ms + 2 x t3.5 {gap_ms:.3f} ms = {wire_ms:.3f} ms "
          f"(wire alone caps status at {hz_wire_only:.0f} Hz)")
    print(f"achievable status rate at {BAUD}: {hz_115200:.0f} Hz with this driver "
          f"({hz_115200 / GRIPPER_UPDATE_HZ:.2f}x the gripper's {GRIPPER_UPDATE_HZ:.0f} Hz update; "
          f"{hz_115200 / OPEN_DRIVER_HZ[1]:.1f}x to {hz_115200 / OPEN_DRIVER_HZ[0]:.0f}x the open drivers' "
          f"{OPEN_DRIVER_HZ[0]:.0f}-{OPEN_DRIVER_HZ[1]:.0f} Hz loops)")
    print(f"   with the spec's fixed 1.75 ms silences: {hz_115200_spec:.0f} Hz; with pymodbus's stock receive: "
          f"{hz_115200_stock:.0f} Hz; with a 16 ms USB latency timer: < {1e3 / 16:.0f} Hz (set it to 1 ms)")
    print(f"polling thread over the pty: asked 200 Hz -> {poll_200:.0f} Hz, asked 500 Hz -> {poll_500:.0f} Hz")
    print(f"target (software small enough for >= 200 Hz at {BAUD}): {'met' if hz_115200 >= 200 else 'NOT met'}")

    print(json.dumps({
        "software_ms_per_transaction": round(software_ms, 4),
        "status_hz_at_115200": round(hz_115200, 1),
        "status_hz_at_115200_spec_silences": round(hz_115200_spec, 1),
        "status_hz_at_115200_pymodbus_stock_receive": round(hz_115200_stock, 1),
        "wire_ms_per_status": round(wire_ms, 4),
        "pty_status_hz": round(max(fast["hz"], fast2["hz"]), 1),
        "client_cpu_ms_per_transaction": round(min(fast["cpu_median_ms"], fast2["cpu_median_ms"]), 4),
        "emulator_ms_per_request": round(emu_ms, 4),
        "stock_receive_software_ms": round(stock["median_ms"], 4),
        "stock_over_select_ratio": round(stock["median_ms"] / software_ms, 2),
        "poller_hz_at_200": round(poll_200, 1),
        "meets_200hz": hz_115200 >= 200.0,
    }))


if __name__ == "__main__":
    main()
