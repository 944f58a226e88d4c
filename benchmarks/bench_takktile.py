"""TakkTile reader: array-logic time per frame (vectorised vs a per-cell loop) and the I2C / CAN cycle budgets.

    .venv/bin/python benchmarks/bench_takktile.py

Processing = MPL115A2 compensation + validity + calibration + Kalman drift + contact hysteresis, on frames of emulated
cells with noise, drift and presses, for 30 taxels (the default layout) and 120 (a synthetic layout; one I2C bus
addresses at most 16 strips, so 120 taxels is a processing-scaling figure only). Both implementations run in this process
on the same frames; medians of repeated batches.

I2C: one real read cycle of the I2C transport against the fake TakkStrip bus; its transactions give the wire time at
400 kHz and 1 MHz (plus the 1.6 ms conversion wait), and again with an assumed 50 us host overhead per transaction.
CAN: the bridge frames of a 30-cell cycle at 1 Mbit/s, worst-case bit stuffing.

The last line is one JSON object with process_us_per_frame_30 and i2c_cycle_hz_1mhz_30 among its keys.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hal.layout import Taxel, TaxelLayout, load_layout  # noqa: E402
from hal.takktile import can_protocol, mpl115a2  # noqa: E402
from hal.takktile.emulator_cells import CellBank  # noqa: E402
from hal.takktile.emulator_i2c import FakeTakkStripBus  # noqa: E402
from hal.takktile.i2c_transport import I2CTransport, cycle_time_s  # noqa: E402
from hal.takktile.processing import ProcessingConfig, TaxelProcessor  # noqa: E402

HOST_OVERHEAD_S = 50e-6


def synthetic_layout(n: int) -> TaxelLayout:
    base = load_layout()
    taxels = tuple(
        Taxel(index=i, name=f"taxel_syn_{i}", strip=f"syn{i // 5}", finger="A", phalanx="proximal", link="l",
              bus_index=i // 5, cell=i % 5)
        for i in range(n)
    )
    return TaxelLayout(layout_id=f"synthetic-{n}", description="benchmark", urdf=base.urdf, cell_pitch_m=0.008,
                       strips=(), taxels=taxels)


def frames_for(layout: TaxelLayout, n_frames: int) -> tuple[CellBank, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    bank = CellBank(layout, seed=1, noise_kpa=0.15)
    rng = np.random.default_rng(2)
    bank.set_drift(rng.uniform(-0.03, 0.03, layout.n_taxels), walk_kpa_per_sqrt_s=0.01)
    out = []
    for k in range(n_frames):
        if k % 50 == 0:
            bank.press_all(np.where(rng.random(layout.n_taxels) < 0.2, rng.uniform(2, 10, layout.n_taxels), 0.0))
        out.append(bank.sample(k * 0.01))
    return bank, out


def time_processing(layout: TaxelLayout, impl: str, frames, coefficients, *, batch: int, repeats: int) -> float:
    proc = TaxelProcessor(layout, coefficients, ProcessingConfig(implementation=impl))
    # warm up and tare like a real run
    warm = [proc.process(p, t, a, timestamp_s=k * 0.01, seq=k) for k, (p, t, a) in enumerate(frames[:20])]
    proc.tare(warm)
    k = 20
    for _ in range(batch):  # untimed warm-up batch (caches, numpy dispatch)
        p, t, a = frames[k % len(frames)]
        proc.process(p, t, a, timestamp_s=k * 0.01, seq=k)
        k += 1
    per_frame = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(batch):
            p, t, a = frames[k % len(frames)]
            proc.process(p, t, a, timestamp_s=k * 0.01, seq=k)
            k += 1
        per_frame.append((time.perf_counter() - t0) / batch)
    return statistics.median(per_frame) * 1e6


def main() -> None:
    results: dict[str, float] = {}
    print("TakkTile array logic per frame (codec + validity + Kalman drift + contact), median of batches")
    print(f"{'taxels':>7} {'vectorised us':>14} {'per-cell loop us':>17} {'speed-up':>9}")
    for n in (30, 120):
        layout = load_layout() if n == 30 else synthetic_layout(n)
        bank, frames = frames_for(layout, 400)
        vec = time_processing(layout, "vectorised", frames, bank.coefficients, batch=200, repeats=15)
        loop = time_processing(layout, "per_cell", frames, bank.coefficients, batch=10, repeats=9)
        results[f"process_us_per_frame_{n}"] = round(vec, 1)
        results[f"per_cell_us_per_frame_{n}"] = round(loop, 1)
        results[f"speedup_{n}"] = round(loop / vec, 1)
        print(f"{n:7d} {vec:14.1f} {loop:17.1f} {loop / vec:8.1f}x")
    print(f"budget of a 1 kHz loop: 1000 us; vectorised 30 taxels uses {results['process_us_per_frame_30'] / 10:.1f}% of it")

    layout = load_layout()
    bus = FakeTakkStripBus(layout, seed=3)
    tr = I2CTransport(layout, bus=bus)
    tr.open()
    bus.clear_log()
    t0 = time.perf_counter()
    tr.read_cycle()
    host_cycle_s = time.perf_counter() - t0
    tx = list(bus.transactions)
    wait = tr.conversion_wait_s
    print(f"\nI2C read cycle of 30 cells: {len(tx)} transactions, conversion wait {wait * 1e3:.1f} ms")
    print(f"{'SCL':>8} {'wire ms':>8} {'Hz':>7} {'+50us/tx ms':>12} {'Hz':>7}")
    for hz, key in ((4e5, "400khz"), (1e6, "1mhz")):
        wire = cycle_time_s(tx, bus_hz=hz, conversion_wait_s=wait)
        host = cycle_time_s(tx, bus_hz=hz, conversion_wait_s=wait, per_transaction_overhead_s=HOST_OVERHEAD_S)
        results[f"i2c_cycle_ms_{key}_30"] = round(wire * 1e3, 3)
        results[f"i2c_cycle_hz_{key}_30"] = round(1.0 / wire, 1)
        results[f"i2c_cycle_hz_{key}_30_host_overhead"] = round(1.0 / host, 1)
        print(f"{hz / 1e3:6.0f}k {wire * 1e3:8.3f} {1 / wire:7.1f} {host * 1e3:12.3f} {1 / host:7.1f}")
    print(f"(the emulated cycle took {host_cycle_s * 1e3:.1f} ms here, wait included: Python transport + emulator)")

    n_frames = -(-30 // can_protocol.CELLS_PER_DATA_FRAME)
    bits = n_frames * can_protocol.frame_bits(8) + can_protocol.frame_bits(8)
    load = bits * 100 / 1e6
    results["can_frames_per_cycle_30"] = n_frames + 1
    results["can_bus_load_1mbit_30_at_100hz"] = round(load, 3)
    results["can_max_cycle_hz_1mbit_30"] = round(1e6 / bits, 1)
    print(f"\nCAN bridge, 30 cells: {n_frames + 1} frames ({bits} bits worst case) per cycle; "
          f"at 100 Hz {load * 100:.1f}% of 1 Mbit/s; at most {1e6 / bits:.0f} cycles/s")
    results["mpl115a2_kpa_per_count"] = round(
        abs(float(mpl115a2.pressure_kpa(400, 498, mpl115a2.DATASHEET_COEFFICIENTS)
                  - mpl115a2.pressure_kpa(401, 498, mpl115a2.DATASHEET_COEFFICIENTS))), 4)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
