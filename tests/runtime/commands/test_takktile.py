"""`vtgrasp takktile-emulator --slcan-pty` in one process, the real slcan reader (library and CLI) in others."""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hal.layout import load_layout
from hal.takktile.array import TakkTileArray
from hal.takktile.config import TakkTileConfig
from tests.hal.conformance import check_tactile

ROOT = Path(__file__).resolve().parents[3]
CLI = [sys.executable, "-m", "runtime.cli"]


def first_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    if not sel.select(timeout_s):
        raise AssertionError(f"the emulator printed nothing within {timeout_s} s")
    return proc.stdout.readline().strip()


@pytest.fixture(params=[None, "takktile_3f_default.json"], ids=["default-layout", "30-cell-layout"])
def emulator(request: pytest.FixtureRequest):
    killed = "taxel_a_proximal_1"
    layout_args = [] if request.param is None else ["--layout", request.param]
    proc = subprocess.Popen(
        [*CLI, "takktile-emulator", "--slcan-pty", "--cells", "28", "--kill", killed, *layout_args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        port = first_line(proc, 20.0)
        yield proc, port, killed, request.param
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_slcan_over_a_pty_across_processes(emulator) -> None:
    proc, port, killed, layout_file = emulator
    assert port.startswith("/dev/") and os.path.exists(port), port
    layout = load_layout(layout_file)  # emulator and readers all use this one (the default, or the 30-cell file pinned)
    layout_args = [] if layout_file is None else ["--layout", layout_file]
    n = layout.n_taxels
    assert n > 28  # cells 28.. are not wired: the test needs some
    k = layout.names().index(killed)
    # the library reader in this process
    with TakkTileArray(TakkTileConfig(bus=f"can:slcan:{port}", slcan_settle_s=0.0, layout=layout_file)) as array:
        assert array.layout.layout_id == layout.layout_id
        check_tactile(array)
        f = array.read(timeout_s=1.0)
        assert f.n_taxels == n and not f.valid[k] and not f.valid[28:].any() and f.valid.sum() == 27
    # the CLI reader in a third process
    out = subprocess.run(
        [*CLI, "takktile", "--bus", f"can:slcan:{port}", "--slcan-settle", "0", *layout_args, "read", "--frames", "5",
         "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=30,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 5
    frames = [json.loads(line) for line in lines]
    assert all({"seq", "timestamp_s", "pressure_kpa", "contact"} <= set(f) for f in frames)
    assert [f["seq"] for f in frames] == sorted({f["seq"] for f in frames})
    for f in frames:
        assert len(f["pressure_kpa"]) == n and len(f["contact"]) == n
        assert f["pressure_kpa"][k] is None and f["pressure_kpa"][n - 1] is None  # dead and unwired: null, never 0
        assert all(p is None for p in f["pressure_kpa"][28:])
        assert all(isinstance(c, bool) for c in f["contact"])
        assert all(90.0 < p < 110.0 for p in f["pressure_kpa"] if p is not None)
    info = subprocess.run(
        [*CLI, "takktile", "--bus", f"can:slcan:{port}", "--slcan-settle", "0", *layout_args, "info"],
        cwd=ROOT, capture_output=True, text=True, timeout=30,
    )
    assert info.returncode == 0, info.stderr
    doc = json.loads(info.stdout)
    assert doc["n_taxels"] == n and doc["layout_id"] == layout.layout_id
    assert len(doc["alive"]) == 27 and killed not in doc["alive"] and doc["coefficients"][killed] is None
    # SIGTERM ends the emulator cleanly
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=5) == 0


def test_cli_errors_exit_2() -> None:
    out = subprocess.run([*CLI, "takktile", "--bus", "i2c:97", "read", "--frames", "1"], cwd=ROOT,
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "/dev/i2c-97" in out.stderr
    out = subprocess.run([*CLI, "takktile", "--bus", "usb:1", "info"], cwd=ROOT, capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 2 and "bus" in out.stderr
