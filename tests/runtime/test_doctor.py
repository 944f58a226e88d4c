"""`vtgrasp doctor`: every check reports, a missing required piece fails with a fix, the exit code follows."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from runtime.doctor import check_model, check_package


def test_missing_package_fails_with_fix() -> None:
    c = check_package("vtgrasp_not_a_module", "vtgrasp-not-a-dist", "1.0", True, "pip install it")
    assert not c.ok and c.status == "FAIL" and c.fix == "pip install it" and "cannot import" in c.detail
    c = check_package("numpy", "numpy", "999.0", False, "upgrade")
    assert c.status == "warn" and "< 999.0" in c.detail


def test_corrupt_model_is_reported(tmp_path: Path) -> None:
    bad = tmp_path / "m.onnx"
    bad.write_bytes(b"\x08\x07not an onnx model")
    c = check_model(bad)
    assert not c.ok and c.required and "does not load" in c.detail
    assert not check_model(tmp_path / "absent.onnx").ok


def test_doctor_json_and_exit_code() -> None:
    exe = Path(sys.executable).with_name("vtgrasp")
    out = subprocess.run([str(exe), "doctor", "--json", "--no-vulkan"], capture_output=True, text=True, timeout=120)
    doc = json.loads(out.stdout)
    names = {c["name"] for c in doc["checks"]}
    assert {"python", "python:pymodbus", "python:pin", "model:default", "serial", "can", "i2c"} <= names
    failed = [c for c in doc["checks"] if c["status"] == "FAIL"]
    assert doc["ok"] == (not failed)
    assert out.returncode == (1 if failed else 0)
    assert all(c["fix"] for c in doc["checks"] if not c["ok"])
