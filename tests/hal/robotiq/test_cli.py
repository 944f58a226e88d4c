"""`vtgrasp robotiq` and `vtgrasp robotiq-emulator` as a user runs them: one JSON object on stdout, exit 0 / 2 / 3."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hal.robotiq.emulator import EmulatorProcess

REPO = Path(__file__).resolve().parents[3]
CLI = [sys.executable, "-m", "runtime.cli"]


def vtgrasp(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout_s)


def one_json(out: str) -> dict:
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


@pytest.fixture
def cli_emulator() -> Iterator[tuple[subprocess.Popen[str], str]]:
    proc = subprocess.Popen([*CLI, "robotiq-emulator", "--model", "3f", "--pty", "--fast"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    port = proc.stdout.readline().strip()
    yield proc, port
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


def test_emulator_command_and_a_session(cli_emulator: tuple[subprocess.Popen[str], str]) -> None:
    proc, port = cli_emulator
    assert os.path.exists(port), "the first line is the port path"
    st = one_json(vtgrasp("robotiq", "--port", port, "status").stdout)
    assert st["model"] == "3f" and st["activated"] is False and set(st["fingers"]) == {"A", "B", "C", "S"}
    r = vtgrasp("robotiq", "--port", port, "activate", "--mode", "pinch")
    assert r.returncode == 0, r.stderr
    st = one_json(r.stdout)
    assert st["ready"] and st["mode"] == "pinch"
    r = vtgrasp("robotiq", "--port", port, "close", "--position", "100", "--speed", "200", "--force", "50")
    st = one_json(r.stdout)
    assert r.returncode == 0 and st["fingers"]["A"]["position"] == 100 and st["motion"] == "at_target"
    assert st["mode"] == "pinch"  # close without --mode keeps the gripper's mode
    again = one_json(vtgrasp("robotiq", "--port", port, "activate").stdout)
    assert again["fingers"]["A"]["position"] == 100  # a second activate is a no-op: nothing moved
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0 and out == "" and not os.path.exists(port)  # nothing more than the first line


@pytest.fixture(scope="module")
def emu() -> Iterator[EmulatorProcess]:
    from hal.robotiq.emulator import EmulatorConfig

    with EmulatorProcess("3f", config=EmulatorConfig.fast()) as e:
        yield e


def test_device_fault_exits_3_naming_the_fault(emu: EmulatorProcess) -> None:
    emu.power_cycle()
    assert emu.port
    r = vtgrasp("robotiq", "--port", emu.port, "close")
    assert r.returncode == 3 and r.stdout == "" and "not activated" in r.stderr and "0x07" in r.stderr
    assert vtgrasp("robotiq", "--port", emu.port, "activate").returncode == 0
    emu.set_fault(0x0D)
    r = vtgrasp("robotiq", "--port", emu.port, "activate")
    assert r.returncode == 3 and "0x0D" in r.stderr and "activation fault" in r.stderr and "--force-activate" in r.stderr
    r = vtgrasp("robotiq", "--port", emu.port, "activate", "--force-activate")
    assert r.returncode == 0 and one_json(r.stdout)["ready"] and emu.activation_count() == 2


def test_communication_failure_exits_2_naming_port_and_attempts(emu: EmulatorProcess, tmp_path: Path) -> None:
    emu.power_cycle()
    assert emu.port
    emu.go_silent()
    r = vtgrasp("robotiq", "--port", emu.port, "--timeout-s", "0.05", "status")
    assert r.returncode == 2 and r.stdout == ""
    assert emu.port in r.stderr and "3 attempt(s)" in r.stderr and "no reply within 0.05 s" in r.stderr
    assert "pymodbus" not in r.stderr.lower().split("error:")[0]  # no vendor log noise before our message
    emu.come_back()
    missing = str(tmp_path / "ttyUSB7")
    r = vtgrasp("robotiq", "--port", missing, "status")
    assert r.returncode == 2 and missing in r.stderr and "does not exist" in r.stderr
    r = vtgrasp("robotiq", "--port", emu.port, "--slave-id", "3", "--timeout-s", "0.05", "status")
    assert r.returncode == 2 and "slave 3" in r.stderr


def test_bad_arguments_exit_2_before_any_io(emu: EmulatorProcess) -> None:
    emu.power_cycle()
    assert emu.port
    for args in (["status", "--mode", "pinch"], ["close", "--position", "300"], ["--slave-id", "0", "status"]):
        r = vtgrasp("robotiq", "--port", emu.port, *args)
        assert r.returncode == 2 and r.stdout == "", args
    assert emu.request_log() == []


def test_2f_over_the_cli() -> None:
    from hal.robotiq.emulator import EmulatorConfig

    with EmulatorProcess("2f", config=EmulatorConfig.fast()) as emu:
        assert emu.port
        assert vtgrasp("robotiq", "--port", emu.port, "--model", "2f", "activate").returncode == 0
        emu.place_object(140)
        st = one_json(vtgrasp("robotiq", "--port", emu.port, "--model", "2f", "close").stdout)
        assert st["model"] == "2f" and st["object_detected"] and st["fingers"]["A"]["position"] == 140
        r = vtgrasp("robotiq", "--port", emu.port, "--model", "2f", "close", "--mode", "pinch")
        assert r.returncode == 2 and "basic" in r.stderr
