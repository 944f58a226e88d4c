"""The hardware path: the daemon with the real Robotiq driver on the Robotiq emulator (another process, a pty), the real
TakkTile CAN reader on the bridge emulator (python-can's virtual bus), and the simulated camera and arm.

A coupler thread plays the object: while the emulated fingers close on it (the emulator stops them at count 120, object
detected), three fingertip cells are pressed on the bridge, before the stop is reported, as a real object presses the cells
before the fingers stall on it; when they open, the cells are released. Fault injection on the emulators: Modbus silence
mid-grasp, a gripper fault code, tactile frames dropped on the link, a stalled bridge.

The timeouts here are loose on purpose (the tests run on loaded machines): each test waits for states, never for a time, and
an autouse fixture puts the rig back (faults cleared, object released) so one failure cannot cascade into the next test.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from hal.robotiq.emulator import EmulatorConfig, EmulatorProcess
from hal.takktile.emulator_can import TakkTileBridgeEmulator
from policy.dataset import DatasetReader, LabelSource, check_dataset
from runtime.daemon.config import config_from_mapping
from runtime.daemon.server import ServerThread
from tests.runtime.daemon.helpers import eventually

pytestmark = pytest.mark.sim

OBJECT_COUNT = 120  # the emulated object stops the closing fingers here
PRESSED = ("taxel_a_distal_1", "taxel_b_distal_1", "taxel_c_distal_1")


class Coupler:
    """Presses the fingertip cells while the emulated fingers are closed on the object; can cut the Modbus link instead."""

    def __init__(self, emu: EmulatorProcess, bridge: TakkTileBridgeEmulator) -> None:
        self.emu, self.bridge = emu, bridge
        self.silence_on_close = False
        self.silenced = threading.Event()
        self._stop = threading.Event()
        self._pressed = False
        self._thread = threading.Thread(target=self._run, name="coupler", daemon=True)

    def start(self) -> Coupler:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.silenced.is_set():
                snap = self.emu.snapshot()
                fingers = min(snap["positions"][f] for f in "ABC")
                closing = min(snap["requested"][f] for f in "ABC") > OBJECT_COUNT
                if self.silence_on_close and fingers > 20:
                    self.emu.go_silent()  # the cable is cut while the fingers close
                    self.silenced.set()
                elif closing and fingers > 20 and not self._pressed:
                    for cell in PRESSED:
                        self.bridge.press(cell, 8.0)
                    self._pressed = True
                elif fingers < 20 and self._pressed:
                    self.bridge.release()
                    self._pressed = False
            time.sleep(0.005)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.fixture(scope="module")
def rig(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    log_dir = tmp_path_factory.mktemp("hardware") / "grasps"
    # strokes of 0.4..1.5 s: the fingers spend a few hundred ms closing, so the coupler presses the cells well before they stop
    mechanics = EmulatorConfig(activation_time_s=0.08, mode_change_time_s=0.05, stroke_time_fast_s=0.4, stroke_time_slow_s=1.5,
                               stall_time_s=0.015)
    with EmulatorProcess("3f", config=mechanics) as emu, TakkTileBridgeEmulator(channel="daemon-hw-test") as bridge:
        emu.place_object(OBJECT_COUNT)
        coupler = Coupler(emu, bridge).start()
        cfg = config_from_mapping({
            "gripper": {"type": "robotiq", "port": emu.port, "timeout_s": 0.25, "retries": 1},
            "tactile": {"type": "takktile", "bus": bridge.bus_string},
            "camera": {"type": "sim"},
            "arm": {"type": "sim"},
            "model": {"path": str(daemon_models["commit"])},
            "log": {"dir": str(log_dir), "durable": False},
            "api": {"bind": "127.0.0.1:0"},
            "executor": {"gripper_timeout_s": 6.0},
            "health": {"probe_period_s": 0.1, "camera_probe_period_s": 30.0, "reconnect_period_s": 0.5,
                       "tactile_timeout_s": 1.0, "drop_window_frames": 100},
            "sim": {"seed": 105},
        })
        server = ServerThread(cfg).start()
        assert server.service.wait_ready(180)
        client = httpx.Client(base_url=server.url, timeout=30.0)
        try:
            eventually(lambda: client.get("/status").json()["state"] == "ready", timeout_s=60)
            yield {"emu": emu, "bridge": bridge, "coupler": coupler, "server": server, "client": client, "log_dir": log_dir}
        finally:
            client.close()
            server.stop()
            coupler.stop()


@pytest.fixture(autouse=True)
def back_to_ready(rig: dict[str, Any]) -> Iterator[None]:
    """After each test: faults cleared, links restored, the object released, the daemon ready again."""
    yield
    c, emu, bridge, coupler = rig["client"], rig["emu"], rig["bridge"], rig["coupler"]
    coupler.silence_on_close = False
    emu.set_fault(0)
    emu.come_back()
    coupler.silenced.clear()
    bridge.set_drop_probability(0.0)
    eventually(lambda: _state(c) in ("ready", "degraded"), timeout_s=60)
    if c.get("/status").json()["holding"]:
        rel = c.post("/release")
        assert rel.status_code == 202, rel.text
        eventually(lambda: c.get(f"/grasps/{rel.json()['id']}").json()["state"] == "done", timeout_s=60)
    eventually(lambda: _state(c) == "ready", timeout_s=60)


def _grasp(c: httpx.Client, **body: Any) -> dict[str, Any]:
    r = c.post("/grasps", json={"task": "carry", **body})
    assert r.status_code == 202, r.text
    job = r.json()
    for _ in range(60):
        job = c.get(f"/grasps/{job['id']}", params={"wait_s": 5}).json()
        if job["state"] == "done":
            return job
    raise AssertionError("the grasp did not finish")


def _state(c: httpx.Client) -> str:
    return str(c.get("/status").json()["state"])


def test_the_hardware_path_grasps_holds_and_releases(rig: dict[str, Any]) -> None:
    c, emu = rig["client"], rig["emu"]
    st = c.get("/status").json()
    assert st["mode"] == "mixed" and st["holding"] is False
    assert c.get("/health").json()["devices"]["gripper"]["device"].startswith("robotiq-3f(")
    job = _grasp(c)
    assert job["outcome"] == "success", job["reason"]
    closed = [a for a in job["attempts"] if a["skipped"] is None]
    assert closed[-1]["object_detected"] is True and closed[-1]["n_contacts"] >= len(PRESSED)
    assert closed[-1]["held"] is True and closed[-1]["oracle_success"] is None  # no oracle for a real gripper
    assert job["holding"] is True and c.get("/status").json()["holding"] is True
    snap = emu.snapshot()
    assert snap["mode"] == 1 and min(snap["positions"][f] for f in "ABC") >= OBJECT_COUNT - 2  # pinch, closed on the object
    # holding the object: a new grasp would open the fingers first, so it is refused until the object is released
    r = c.post("/grasps", json={"task": "pour"})
    assert r.status_code == 409 and "release" in r.json()["detail"]
    rel = c.post("/release").json()
    for _ in range(40):
        rel = c.get(f"/grasps/{rel['id']}", params={"wait_s": 2}).json()
        if rel["state"] == "done":
            break
    assert rel["kind"] == "release" and rel["outcome"] == "success"
    assert c.get("/status").json()["holding"] is False
    assert max(emu.snapshot()["positions"][f] for f in "ABC") < 5
    with DatasetReader(rig["log_dir"]) as r:
        a = r.attempt(job["logged_attempt_ids"][-1])
        assert a.labels.source == LabelSource.GRIPPER_DETECTION and a.labels.grasp_success is True
        assert a.labels.task == "carry" and a.labels.task_success is None  # a person labels the task on the robot
        assert int(a.tactile.contact.sum()) >= len(PRESSED) and r.observation(a.observation_id).source == "sim"


def test_modbus_silence_mid_grasp_faults_then_recovers(rig: dict[str, Any]) -> None:
    c, emu, coupler = rig["client"], rig["emu"], rig["coupler"]
    coupler.silence_on_close = True
    try:
        job = _grasp(c)
    finally:
        coupler.silence_on_close = False
    assert coupler.silenced.is_set()
    assert job["outcome"] == "error" and job["reason"].startswith("gripper:"), job["reason"]
    eventually(lambda: _state(c) == "fault", timeout_s=10)
    st = c.get("/status").json()
    assert "gripper" in st["reason"] and ("timeout" in st["reason"] or "failed" in st["reason"])
    refused = c.post("/grasps", json={"task": "carry"})
    assert refused.status_code == 503 and "gripper" in refused.json()["detail"]
    assert c.get("/metrics").text.count('vtgrasp_device_health{device="gripper"} 2.0') == 1
    emu.come_back()
    coupler.silenced.clear()
    eventually(lambda: c.get("/health").json()["devices"]["gripper"]["level"] == "ok", timeout_s=20)
    # after an error mid-grasp the daemon trusts the gripper's own report: it closed on the object, so it holds it
    eventually(lambda: c.get("/status").json()["holding"] is True, timeout_s=10)
    assert c.post("/grasps", json={"task": "carry"}).status_code == 409
    rel = c.post("/release").json()
    eventually(lambda: c.get(f"/grasps/{rel['id']}").json()["state"] == "done", timeout_s=20)
    eventually(lambda: _state(c) == "ready", timeout_s=20)


def test_a_major_fault_code_refuses_grasps_until_it_clears(rig: dict[str, Any]) -> None:
    c, emu = rig["client"], rig["emu"]
    emu.set_fault(0x0E)  # 3F: scissor interference for more than 20 s, a major fault
    eventually(lambda: _state(c) == "fault", timeout_s=10)
    g = c.get("/health").json()["devices"]["gripper"]
    assert g["level"] == "fault" and g["fault_code"] == 0x0E and "0x0E" in g["reason"]
    r = c.post("/grasps", json={"task": "carry"})
    assert r.status_code == 503 and "0x0E" in r.json()["detail"]
    emu.set_fault(0)
    eventually(lambda: _state(c) == "ready", timeout_s=10)
    emu.set_fault(0x09)  # communication chip not ready: minor, the gripper goes on
    eventually(lambda: _state(c) == "degraded", timeout_s=10)
    assert "0x09" in c.get("/status").json()["reason"]
    emu.set_fault(0)
    eventually(lambda: _state(c) == "ready", timeout_s=10)


def test_dropped_tactile_frames_degrade_then_recover(rig: dict[str, Any]) -> None:
    c, bridge = rig["client"], rig["bridge"]
    bridge.set_drop_probability(0.3)
    try:
        eventually(lambda: "drops frames" in (c.get("/health").json()["devices"]["tactile"]["reason"]), timeout_s=15)
        assert _state(c) == "degraded" and c.get("/health").json()["tactile_dropped_fraction"] > 0.05
    finally:
        bridge.set_drop_probability(0.0)
    eventually(lambda: c.get("/health").json()["devices"]["tactile"]["level"] == "ok", timeout_s=20)
    eventually(lambda: _state(c) == "ready", timeout_s=10)


def test_a_stalled_bridge_is_a_tactile_fault_until_frames_come_back(rig: dict[str, Any]) -> None:
    c, bridge = rig["client"], rig["bridge"]
    bridge.stall(4.0)  # well past health.tactile_timeout_s (1 s)
    eventually(lambda: c.get("/health").json()["devices"]["tactile"]["level"] == "fault", timeout_s=10)
    assert "no new frame" in c.get("/status").json()["reason"]
    eventually(lambda: _state(c) == "ready", timeout_s=20)


def test_every_logged_attempt_is_intact(rig: dict[str, Any]) -> None:
    report = check_dataset(rig["log_dir"])
    assert report.ok, report.problems
    with DatasetReader(rig["log_dir"]) as r:
        assert not r.skipped and len(list(r.attempts())) >= 1
