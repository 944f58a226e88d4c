"""The robot install from the package alone: the wheel built from this checkout, installed into a fresh virtual environment
without extras (no torch, no sapien), runs `vtgrasp doctor` and a daemon on emulated hardware through one grasp request.
For the daemon the `ur` extra is added (ur_rtde: the UR driver's state stream, what a UR robot's install has); torch and
sapien stay absent.

The rig: the Robotiq 3F emulator (another process, a pty) for the real Modbus driver, the TakkTile bridge emulator on a
slcan pty for the real CAN reader (a coupler presses fingertip cells while the fingers close, as in test_hardware.py), the
UR controller stand-in (hal.ur.emulator) for the real UR driver, and the replay camera serving one recorded depth frame
(a cylinder on a table, ray-cast here). The daemon uses the default model from inside the installed wheel, its worker in a
process of its own, so the live page's pictures cross the worker's pipe too.

Installing needs the dependencies' wheels: from a wheel cache (``$VTGRASP_WHEELHOUSE``, default
``~/.cache/vtgrasp/wheelhouse``) with ``--no-index``; the first run fills the cache with ``pip download`` (network).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import yaml

from hal.geometry import look_at
from hal.robotiq.emulator import EmulatorConfig, EmulatorProcess
from hal.takktile.emulator_can import TakkTileBridgeEmulator
from hal.types import CameraIntrinsics, DepthFrame
from hal.ur.emulator import EmulatorProcess as URStandIn
from policy.dataset import DatasetWriter, Observation
from runtime.daemon.server import free_port
from tests.runtime.daemon.helpers import eventually
from tests.runtime.daemon.test_hardware import OBJECT_COUNT, Coupler

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
WHEELHOUSE = Path(os.environ.get("VTGRASP_WHEELHOUSE", Path.home() / ".cache" / "vtgrasp" / "wheelhouse"))


def _run(cmd: list[str], *, timeout_s: float = 600, **kw: Any) -> subprocess.CompletedProcess[str]:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout_s, **kw)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} -> {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def build_wheel(out: Path) -> Path:
    """The wheel of this checkout's files (tracked and new ones git does not ignore), built from a clean copy so that no
    stale build/ output of the checkout slips in; links (the default model's) are copied as the files they point to."""
    listed = _run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO).stdout.split("\0")
    src = out / "src"
    for rel in filter(None, listed):
        if (REPO / rel).is_file():  # listed files deleted in the work tree are skipped
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(REPO / rel, src / rel)
    _run([sys.executable, "-m", "pip", "wheel", src, "--no-deps", "--no-build-isolation", "-q", "-w", out / "dist"])
    (wheel,) = (out / "dist").glob("vtgrasp-*.whl")
    return wheel


def pip_install(venv: Path, requirement: str) -> None:
    """Install into ``venv`` from the wheel cache only; a first run (or a new dependency) fills the cache, then again."""
    install = [sys.executable, "-m", "pip", "--python", venv / "bin" / "python", "install", "-q", "--no-compile", "--no-index",
               "--find-links", WHEELHOUSE, requirement]
    if subprocess.run([str(c) for c in install], capture_output=True, timeout=900).returncode != 0:
        WHEELHOUSE.mkdir(parents=True, exist_ok=True)
        _run([sys.executable, "-m", "pip", "download", "-q", "-d", WHEELHOUSE, requirement], timeout_s=900)
        _run(install, timeout_s=900)


def fresh_venv(path: Path, wheel: Path) -> Path:
    """A new virtual environment of the base interpreter with the wheel and its dependencies only (no extras)."""
    _run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", "--without-pip", path])
    pip_install(path, str(wheel))
    return path


def absent(venv: Path, *modules: str) -> list[str]:
    probe = f"import importlib.util; print(','.join(n for n in {modules!r} if importlib.util.find_spec(n) is None))"
    return _run([venv / "bin" / "python", "-c", probe], cwd="/").stdout.strip().split(",")


def cylinder_frame(*, centre_xy: tuple[float, float] = (0.35, 0.0), radius_m: float = 0.035, height_m: float = 0.12,
                   width: int = 320, height: int = 240) -> DepthFrame:
    """A depth frame ray-cast from a camera looking down at an upright cylinder on the table (z = 0)."""
    K = CameraIntrinsics.from_fov(width, height, np.deg2rad(58.0))
    T = look_at([centre_xy[0], centre_xy[1] - 0.45, 0.55], [centre_xy[0], centre_xy[1], 0.04])
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    d = (np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K.K).T) @ T[:3, :3].T  # camera z of o + t d is t
    o = T[:3, 3]
    t_best = np.where(d[..., 2] < 0, -o[2] / np.where(d[..., 2] < 0, d[..., 2], -1.0), np.inf)  # the table
    ox, oy = o[0] - centre_xy[0], o[1] - centre_xy[1]
    a, b = d[..., 0] ** 2 + d[..., 1] ** 2, 2 * (ox * d[..., 0] + oy * d[..., 1])
    disc = b * b - 4 * a * (ox**2 + oy**2 - radius_m**2)
    t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    z_side = o[2] + t_side * d[..., 2]
    t_best = np.where((disc >= 0) & (t_side > 0) & (z_side >= 0) & (z_side <= height_m), np.minimum(t_side, t_best), t_best)
    t_top = (height_m - o[2]) / np.where(d[..., 2] < 0, d[..., 2], -1.0)
    on_top = (o[0] + t_top * d[..., 0] - centre_xy[0]) ** 2 + (o[1] + t_top * d[..., 1] - centre_xy[1]) ** 2 <= radius_m**2
    t_best = np.where((d[..., 2] < 0) & on_top, np.minimum(t_top, t_best), t_best)
    valid = np.isfinite(t_best) & (t_best < 3.0)
    return DepthFrame(depth_m=np.where(valid, t_best, 0.0).astype(np.float32), valid=valid, timestamp_s=0.0, seq=0,
                      intrinsics=K, T_world_camera=T)


def write_replay(path: Path) -> Path:
    with DatasetWriter(path) as w, w.scene("cylinder", seed=0):
        w.add_observation(Observation(frame=cylinder_frame(), scene_id="cylinder", source="real", heatmaps={}, objects=(),
                                      seed=None, meta={}))
    return path


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("wheel")
    wheel = build_wheel(d)
    return {"wheel": wheel, "venv": fresh_venv(d / "venv", wheel)}


@pytest.fixture(scope="module")
def robot_venv(built: dict[str, Path]) -> Path:
    return built["venv"]


def test_the_installed_wheel_has_the_model_and_neither_torch_nor_sapien(robot_venv: Path) -> None:
    probe = ("import json; from runtime.daemon.config import DEFAULT_MODEL_PATH as m; "
             "from runtime.daemon.live import STATIC_DIR as s; print(json.dumps({'model': str(m), 'model_ok': m.is_file(), "
             "'static': sorted(p.name for p in s.iterdir())}))")
    out = json.loads(_run([robot_venv / "bin" / "python", "-c", probe], cwd="/").stdout)
    assert out["model_ok"] and out["model"].startswith(str(robot_venv)), out  # inside the venv, not the checkout
    assert {"index.html", "live.js", "live.css"} <= set(out["static"])
    assert absent(robot_venv, "torch", "sapien", "rtde_receive") == ["torch", "sapien", "rtde_receive"]  # no extra at all
    r = subprocess.run([robot_venv / "bin" / "vtgrasp", "doctor", "--json", "--no-vulkan"], capture_output=True,
                       text=True, timeout=120, cwd="/")
    checks = {c["name"]: c for c in json.loads(r.stdout)["checks"]}
    assert r.returncode == 0, r.stdout
    assert checks["model:default"]["ok"] and not checks["python:torch"]["ok"] and not checks["python:sapien"]["ok"]


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[dict[str, Any]]:
    mechanics = EmulatorConfig(activation_time_s=0.08, mode_change_time_s=0.05, stroke_time_fast_s=0.4, stroke_time_slow_s=1.5,
                               stall_time_s=0.015)
    host = f"127.{100 + os.getpid() % 100}.{os.getpid() // 100 % 250}.200"  # the UR stand-in's fixed ports on an own address
    with EmulatorProcess("3f", config=mechanics) as emu, TakkTileBridgeEmulator(slcan_pty=True) as bridge, URStandIn(host) as ur:
        emu.place_object(OBJECT_COUNT)
        coupler = Coupler(emu, bridge).start()
        try:
            yield {"emu": emu, "bridge": bridge, "ur": ur, "replay": write_replay(tmp_path / "replay")}
        finally:
            coupler.stop()


def test_a_daemon_from_the_wheel_grasps_on_emulated_hardware(built: dict[str, Path], rig: dict[str, Any], tmp_path: Path) -> None:
    # the UR driver reads the arm's state through ur_rtde, the `ur` extra: the one vendor library a UR robot's install adds
    robot_venv = built["venv"]
    pip_install(robot_venv, f"{built['wheel']}[ur]")
    assert absent(robot_venv, "torch", "sapien", "rtde_receive") == ["torch", "sapien"]
    port = free_port()
    cfg = {
        "gripper": {"type": "robotiq", "port": rig["emu"].port, "timeout_s": 0.25, "retries": 1},
        "tactile": {"type": "takktile", "bus": rig["bridge"].bus_string},
        "camera": {"type": "replay", "dataset_path": str(rig["replay"])},
        "arm": {"type": "ur", "host": rig["ur"].host, "control": "urscript", "acceleration_m_s2": 3.0},
        "api": {"bind": f"127.0.0.1:{port}"},
        "selection": {"max_attempts": 1},
        "executor": {"gripper_timeout_s": 6.0},
        "health": {"tactile_timeout_s": 1.0, "camera_probe_period_s": 30.0},
        "log": {"dir": str(tmp_path / "grasps"), "durable": False},
    }
    if not (REPO / "models" / "vtgrasp-taskmap.onnx").is_file():  # no task-map model shipped (yet): task-blind ranking
        cfg["task_map"] = {"source": "none"}
    (tmp_path / "daemon.yaml").write_text(yaml.safe_dump(cfg), encoding="utf-8")
    log = open(tmp_path / "daemon.log", "wb")  # noqa: SIM115 (closed below)
    daemon = subprocess.Popen([robot_venv / "bin" / "vtgrasp", "daemon", "--config", tmp_path / "daemon.yaml"],
                              cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30.0)

    def state() -> str | None:
        assert daemon.poll() is None, (tmp_path / "daemon.log").read_text()[-4000:]
        try:
            return str(client.get("/status").json()["state"])
        except httpx.HTTPError:
            return None

    try:
        eventually(lambda: state() == "ready", timeout_s=120, poll_s=0.2)
        status = client.get("/status").json()
        assert status["mode"] == "robot" and client.get("/model").json()["path"].startswith(str(robot_venv))
        r = client.post("/grasps", json={"task": "carry"})
        assert r.status_code == 202, r.text
        job = r.json()
        eventually(lambda: client.get(f"/grasps/{job['id']}").json()["state"] == "done", timeout_s=180, poll_s=0.2)
        job = client.get(f"/grasps/{job['id']}").json()
        assert job["outcome"] in ("success", "failure"), (job, (tmp_path / "daemon.log").read_text()[-4000:])
        closed = [a for a in job["attempts"] if a["skipped"] is None]
        assert closed and closed[0]["success_probability"] is not None and closed[0]["decision_ms"] > 0, job
        # the live page across the worker's pipe: the attempt's view and its pictures
        views = client.get("/live/state").json()["views"]
        assert views and views[0]["job_id"] == job["id"], views
        pic = client.get(views[-1]["picture_urls"]["scene"])
        assert pic.status_code == 200 and pic.content[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        client.close()
        if daemon.poll() is None:
            os.killpg(daemon.pid, signal.SIGTERM)
            try:
                daemon.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(daemon.pid, signal.SIGKILL)
                daemon.wait(10)
        log.close()
