"""Environment checks behind `vtgrasp doctor`: each check says what it found and, when it fails, what to do.

A check is *required* (its failure makes doctor exit non-zero) or advisory (a warning: serial/CAN/I2C devices are only present on
the robot computer; the simulator is only needed for sim work).
"""

from __future__ import annotations

import glob
import importlib
import importlib.metadata
import os
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
# = runtime.daemon.config.DEFAULT_MODEL_PATH (package data, in the wheel too), not imported: doctor must run with packages missing
DEFAULT_MODEL = Path(__file__).resolve().parent / "daemon" / "models" / "vtgrasp-default.onnx"

# module, distribution, minimum version, required, fix
PACKAGES: tuple[tuple[str, str, str, bool, str], ...] = (
    ("numpy", "numpy", "1.26", True, "pip install vtgrasp"),
    ("scipy", "scipy", "1.11", True, "pip install vtgrasp"),
    ("cv2", "opencv-python-headless", "4.8", True, "pip install vtgrasp"),
    ("yaml", "PyYAML", "6.0", True, "pip install vtgrasp"),
    ("pinocchio", "pin", "2.7", True, "pip install vtgrasp (Pinocchio comes as the 'pin' wheel)"),
    ("pymodbus", "pymodbus", "3.10", True, "pip install 'pymodbus>=3.10,<3.17'"),
    ("serial", "pyserial", "3.5", True, "pip install vtgrasp"),
    ("can", "python-can", "4.3", True, "pip install vtgrasp"),
    ("smbus2", "smbus2", "0.4", True, "pip install vtgrasp"),
    ("filterpy", "filterpy", "1.4", True, "pip install vtgrasp"),
    ("onnxruntime", "onnxruntime", "1.17", True, "pip install vtgrasp"),
    ("fastapi", "fastapi", "0.110", True, "pip install vtgrasp"),
    ("uvicorn", "uvicorn", "0.29", True, "pip install vtgrasp"),
    ("sapien", "sapien", "3.0", False, "pip install 'vtgrasp[sim]' (simulation and sim-mode tests)"),
    ("torch", "torch", "2.13", False, "pip install 'vtgrasp[train]' (training and fine-tuning only)"),
    ("ray", "ray", "2.9", False, "pip install 'vtgrasp[cluster]' (collection on a Ray cluster only)"),
    ("pyrealsense2", "pyrealsense2", "2.54", False, "pip install 'vtgrasp[realsense]' (RealSense camera only)"),
    ("rtde_control", "ur_rtde", "1.5", False, "pip install 'vtgrasp[ur]' (UR arm only)"),
)


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    required: bool
    detail: str
    fix: str = ""

    @property
    def status(self) -> str:
        return "ok" if self.ok else ("FAIL" if self.required else "warn")

    def to_dict(self) -> dict[str, object]:
        return {**asdict(self), "status": self.status}


def _version_tuple(v: str) -> tuple[int, ...]:
    out = []
    for part in v.split("+")[0].split("."):
        digits = "".join(ch for ch in part if ch.isdigit())
        if not digits:
            break
        out.append(int(digits))
    return tuple(out)


def check_package(module: str, dist: str, minimum: str, required: bool, fix: str) -> Check:
    try:
        importlib.import_module(module)
    except Exception as exc:  # noqa: BLE001 - any import failure (missing .so, bad wheel) is what doctor reports
        return Check(f"python:{dist}", False, required, f"cannot import {module}: {exc}", fix)
    try:
        version = importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    if version != "unknown" and _version_tuple(version) < _version_tuple(minimum):
        return Check(f"python:{dist}", False, required, f"{dist} {version} < {minimum}", fix)
    return Check(f"python:{dist}", True, required, f"{dist} {version}")


def check_python() -> Check:
    v = sys.version_info
    ok = (3, 10) <= (v.major, v.minor) < (3, 13)
    return Check("python", ok, True, f"Python {v.major}.{v.minor}.{v.micro}",
                 "use Python 3.10-3.12 (sapien 3.0.3 and the pinned torch have wheels for these)")


_VULKAN_PROBE = """
from hal.sim.sapien_setup import import_sapien
sapien = import_sapien()
scene = sapien.Scene()
cam = scene.add_camera("probe", 32, 24, 1.0, 0.01, 10.0)
scene.update_render(); cam.take_picture(); cam.get_picture("Position")
import os
print(os.environ.get("VK_ICD_FILENAMES", "loader default"))
"""


def check_vulkan(timeout_s: float = 60.0) -> Check:
    """SAPIEN can create a renderer and take a picture (in a subprocess: a broken driver may abort the process)."""
    fix = "run scripts/install-system-deps.sh (Mesa lavapipe >= 24.3; Debian 12 takes it from bookworm-backports)"
    try:
        importlib.import_module("sapien")
    except ImportError:
        return Check("vulkan:sapien", False, False, "sapien not installed; rendering not checked", "pip install 'vtgrasp[sim]'")
    try:
        out = subprocess.run([sys.executable, "-c", _VULKAN_PROBE], capture_output=True, text=True, timeout=timeout_s,
                             cwd=str(REPO_ROOT))
    except subprocess.TimeoutExpired:
        return Check("vulkan:sapien", False, True, f"SAPIEN render probe did not finish in {timeout_s:.0f} s", fix)
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        return Check("vulkan:sapien", False, True, f"SAPIEN cannot render: {last}", fix)
    return Check("vulkan:sapien", True, True, f"SAPIEN renders (Vulkan ICD: {out.stdout.strip()[-80:]})")


def check_serial_ports() -> list[Check]:
    ports = sorted(set(glob.glob("/dev/ttyUSB*") + glob.glob("/dev/ttyACM*") + glob.glob("/dev/serial/by-id/*")))
    if not ports:
        return [Check("serial", False, False, "no USB serial port visible (Robotiq RS-485 adapter)",
                      "plug in the adapter; see docs/robotiq.md")]
    checks = [Check("serial", True, False, f"ports: {', '.join(ports)}")]
    for p in ports:
        if not os.access(p, os.R_OK | os.W_OK):
            checks.append(Check(f"serial:{p}", False, False, "no read/write permission",
                                "add your user to the 'dialout' group (sudo usermod -aG dialout $USER) and log in again"))
    for lt in glob.glob("/sys/bus/usb-serial/devices/*/latency_timer"):
        value = Path(lt).read_text().strip()
        if value != "1":
            dev = Path(lt).parent.name
            checks.append(Check(f"serial:{dev}:latency", False, False, f"FTDI latency timer {value} ms (triples the Modbus cycle)",
                                f"echo 1 | sudo tee {lt}  (or the udev rule in docs/robotiq.md)"))
    return checks


def check_can() -> Check:
    ifaces = sorted(Path(p).name for p in glob.glob("/sys/class/net/*can*"))
    slcan = sorted(glob.glob("/dev/ttyACM*"))
    if ifaces:
        return Check("can", True, False, f"CAN interfaces: {', '.join(ifaces)}")
    return Check("can", False, False, "no SocketCAN interface" + (f" (slcan candidates: {', '.join(slcan)})" if slcan else ""),
                 "bring the adapter up: sudo ip link set can0 up type can bitrate 1000000; see docs/takktile.md")


def check_i2c() -> Check:
    buses = sorted(glob.glob("/dev/i2c-*"))
    if not buses:
        return Check("i2c", False, False, "no /dev/i2c-* bus", "sudo modprobe i2c-dev (or enable I2C on the board); see docs/takktile.md")
    bad = [b for b in buses if not os.access(b, os.R_OK | os.W_OK)]
    if bad:
        return Check("i2c", False, False, f"no permission on {', '.join(bad)}", "add your user to the 'i2c' group")
    return Check("i2c", True, False, f"I2C buses: {', '.join(buses)}")


def check_model(path: Path = DEFAULT_MODEL) -> Check:
    if not path.is_file():
        return Check("model:default", False, True, f"default model missing: {path}",
                     "git checkout models/vtgrasp-default.onnx, or rebuild it with scripts/build_default_model.sh")
    try:
        import onnxruntime as ort

        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        inputs = [i.name for i in sess.get_inputs()]
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises several unrelated types for a bad file
        return Check("model:default", False, True, f"{path} does not load in onnxruntime: {exc}",
                     "restore it from git or rebuild it with scripts/build_default_model.sh")
    return Check("model:default", True, True, f"{path.name} loads (inputs: {', '.join(inputs)})")


def run_checks(*, vulkan: bool = True) -> list[Check]:
    checks = [check_python()]
    checks += [check_package(*spec) for spec in PACKAGES]
    if vulkan:
        checks.append(check_vulkan())
    checks += check_serial_ports()
    checks.append(check_can())
    checks.append(check_i2c())
    checks.append(check_model())
    return checks
