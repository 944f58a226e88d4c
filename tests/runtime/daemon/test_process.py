"""`vtgrasp daemon --sim` as its own process, with the real CLI clients: killed with SIGKILL while it logs (nothing
reported as logged is lost or corrupted), restarted on the same log, then stopped with SIGTERM mid-grasp and in the middle
of a model load whose warm-up would take hours (exit 0 within 10 s, the worker not aborted: issue 19, defect 16).

Two daemon processes in all (each pays the simulator's one-time shader compile), so the module is marked slow.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from policy.dataset import DatasetReader, check_dataset
from runtime.daemon.server import free_port
from tests.runtime.daemon.helpers import eventually, slow_model

pytestmark = [pytest.mark.sim, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[3]


class Daemon:
    def __init__(self, model: Path, log_dir: Path, out: Path, *extra: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.out = out
        cmd = [sys.executable, "-m", "runtime.cli", "daemon", "--sim", "--bind", f"127.0.0.1:{self.port}", "--model", str(model),
               "--log-dir", str(log_dir), *extra]
        self.log = open(out, "wb")  # noqa: SIM115 (closed in stop)
        # a session of its own: the API process and its worker process form one process group, killed together below
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        self.client = httpx.Client(base_url=self.url, timeout=10.0)

    def wait_ready(self) -> None:
        def ready() -> bool:
            assert self.proc.poll() is None, self.out.read_text()[-3000:]
            try:
                return bool(self.client.get("/status").json()["state"] == "ready")
            except httpx.HTTPError:
                return False

        eventually(ready, timeout_s=240, poll_s=0.2)

    def cli(self, *args: str) -> tuple[int, dict[str, Any]]:
        r = subprocess.run([sys.executable, "-m", "runtime.cli", *args, "--url", self.url], cwd=REPO, capture_output=True,
                           text=True, timeout=120)
        return r.returncode, json.loads(r.stdout)

    def close(self) -> None:
        self.client.close()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        self.log.close()


@pytest.fixture(scope="module")
def shared(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    d = tmp_path_factory.mktemp("process")
    state: dict[str, Any] = {"log_dir": d / "grasps", "dir": d, "logged": [], "daemons": []}
    yield state
    for dmn in state["daemons"]:
        dmn.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its parent) is not alive
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _logged(daemon: Daemon) -> list[int]:
    ids: list[int] = []
    for job in daemon.client.get("/grasps", params={"limit": 200}).json():
        ids += job["logged_attempt_ids"]
    return ids


def test_sigkill_while_logging_loses_no_logged_attempt(shared: dict[str, Any], daemon_models: dict[str, Path]) -> None:
    dmn = Daemon(daemon_models["reject"], shared["log_dir"], shared["dir"] / "a.log", "--seed", "105")
    shared["daemons"].append(dmn)
    dmn.wait_ready()
    code, st = dmn.cli("status")
    assert code == 0 and st["state"] == "ready" and st["mode"] == "sim"
    code, out = dmn.cli("grasp", "--task", "pour", "--max-attempts", "2")
    assert {"outcome", "attempts", "task"} <= set(out) and out["task"] == "pour" and out["outcome"] in ("failure", "error")
    assert code == (1 if out["outcome"] == "failure" else 3)
    # keep it logging (every closed grasp is rejected and logged), then kill it without warning in the middle of a job
    job = dmn.client.post("/grasps", json={"task": "carry", "max_attempts": 6, "seed": 104}).json()
    eventually(lambda: len(dmn.client.get(f"/grasps/{job['id']}").json()["logged_attempt_ids"]) >= 1, timeout_s=60)
    reported = _logged(dmn)
    worker = dmn.client.get("/status").json()["pid"]
    assert worker != dmn.proc.pid  # the service (and the log writer) live in the worker process
    os.killpg(dmn.proc.pid, signal.SIGKILL)  # the API process and the worker, mid-job, without warning
    dmn.proc.wait(10)
    assert dmn.proc.returncode == -signal.SIGKILL
    eventually(lambda: not _alive(worker), timeout_s=10)
    report = check_dataset(shared["log_dir"])
    assert report.ok, report.problems
    with DatasetReader(shared["log_dir"]) as r:
        ids = set(r.attempt_ids())
        assert set(reported) <= ids  # everything the API reported as logged survived the kill
        assert not r.skipped
        for a in r.attempts():
            assert r.observation(a.observation_id).frame.depth_m.shape == (480, 640)
    shared["logged"] = sorted(ids)


def test_restart_on_the_same_log_then_sigterm_mid_grasp_exits_0_within_10_s(shared: dict[str, Any],
                                                                            daemon_models: dict[str, Path]) -> None:
    dmn = Daemon(daemon_models["commit"], shared["log_dir"], shared["dir"] / "b.log", "--seed", "103")
    shared["daemons"].append(dmn)
    dmn.wait_ready()
    code, out = dmn.cli("grasp", "--task", "handover")
    assert out["outcome"] in ("success", "failure") and out["task"] == "handover" and isinstance(out["attempts"], list)
    # the API in front of the worker process answers like the in-process one, errors included
    c = dmn.client
    st = c.get("/status").json()
    assert st["pid"] != dmn.proc.pid and 0.0 <= st["age_s"] < 2.0 and st["model"].startswith("commit.onnx@")
    assert c.get("/grasps/nope").status_code == 404
    assert c.put("/model", json={"path": str(shared["dir"] / "none.onnx")}).status_code == 404
    assert c.post("/grasps", json={"task": "pour", "seed": -3}).status_code == 422
    assert c.get("/health").json()["devices"]["camera"]["level"] in ("ok", "degraded")
    assert 'vtgrasp_grasps_total{outcome="' in c.get("/metrics").text
    assert c.get("/grasps").json()[0]["task"] == "handover"
    job = dmn.client.post("/grasps", json={"task": "open", "seed": 105}).json()
    eventually(lambda: dmn.client.get(f"/grasps/{job['id']}").json()["state"] == "running", timeout_s=30, poll_s=0.01)
    # and a model load in flight whose warm-up inference would take hours
    endless = slow_model(daemon_models["plain"], shared["dir"] / "endless.onnx", trips=2**40)
    put: dict[str, Any] = {}

    def load() -> None:
        try:
            put["r"] = httpx.put(f"{dmn.url}/model", json={"path": str(endless)}, timeout=60.0)
        except httpx.HTTPError as exc:
            put["error"] = exc

    loader = threading.Thread(target=load)
    loader.start()
    eventually(lambda: dmn.client.get("/status").json()["model_loading"] == str(endless), timeout_s=30, poll_s=0.01)
    worker = dmn.client.get("/status").json()["pid"]
    t0 = time.monotonic()
    os.kill(dmn.proc.pid, signal.SIGTERM)
    rc = dmn.proc.wait(30)
    took = time.monotonic() - t0
    loader.join(30)
    assert rc == 0, dmn.out.read_text()[-3000:]
    assert took < 10.0, f"took {took:.1f} s to stop"
    assert not _alive(worker)  # the worker process stopped with it
    text = dmn.out.read_text()
    assert "shutdown requested" in text and "worker stopped" in text
    assert "terminate called" not in text  # the worker left cleanly, not from inside onnxruntime
    assert "r" not in put or put["r"].status_code == 503  # the load was cancelled (or the connection closed with it)
    report = check_dataset(shared["log_dir"])
    assert report.ok, report.problems
    with DatasetReader(shared["log_dir"]) as r:
        ids = set(r.attempt_ids())
        assert set(shared["logged"]) <= ids and set(out["logged_attempt_ids"]) <= ids  # the first session's too
        sessions = {a.meta["session"] for a in r.attempts()}
        assert len(sessions) == 2
