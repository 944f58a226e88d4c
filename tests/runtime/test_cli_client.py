"""`vtgrasp grasp` against a daemon that is still starting: it waits (bounded by --wait-ready-s) and says so, instead of
answering 503. The issue's own commands: `vtgrasp daemon --sim --bind 127.0.0.1:P &` then at once `vtgrasp grasp --task carry`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.daemon.server import free_port

CLI = [sys.executable, "-m", "runtime.cli"]


def _grasp(url: str, *extra: str, cwd: Path, timeout_s: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, "grasp", "--task", "carry", "--url", url, *extra], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout_s)


def test_a_port_that_never_opens_is_waited_for_within_the_bound_only(tmp_path: Path) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    r = _grasp(url, "--wait-ready-s", "1", cwd=tmp_path)
    out = json.loads(r.stdout)
    assert r.returncode == 2 and out["outcome"] == "error" and "waited 1 s" in out["reason"], r.stdout
    assert "waiting for the daemon" in r.stderr and "connection refused" in r.stderr
    r = _grasp(url, "--wait-ready-s", "0", cwd=tmp_path)
    assert r.returncode == 2 and "waiting" not in r.stderr and "cannot reach the daemon" in json.loads(r.stdout)["reason"]


@pytest.mark.sim
@pytest.mark.slow
def test_grasp_right_after_starting_the_daemon_gets_the_outcome_not_503(tmp_path: Path) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = open(tmp_path / "daemon.log", "wb")  # noqa: SIM115 (closed below)
    # the shipped default model, as a new user runs it; the attempt log lands in tmp_path (runs/daemon under the cwd)
    daemon = subprocess.Popen([*CLI, "daemon", "--sim", "--bind", f"127.0.0.1:{port}"], cwd=tmp_path, stdout=log,
                              stderr=subprocess.STDOUT, start_new_session=True)
    try:
        r = _grasp(url, cwd=tmp_path, timeout_s=600)  # at once: the port is not even open yet
        assert r.returncode in (0, 1), f"exit {r.returncode}: {r.stdout} {r.stderr}\n{(tmp_path / 'daemon.log').read_text()[-3000:]}"
        job = json.loads(r.stdout)
        assert job["outcome"] in ("success", "failure") and job["task"] == "carry" and job["state"] == "done"
        assert "waiting for the daemon at" in r.stderr and "is ready" in r.stderr
    finally:
        if daemon.poll() is None:
            os.killpg(daemon.pid, signal.SIGTERM)
            try:
                daemon.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(daemon.pid, signal.SIGKILL)
                daemon.wait(10)
        log.close()
