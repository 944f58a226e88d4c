"""The split daemon (API process + worker process) under a slow call (issue 19, defects 1, 5, 16).

A valid model whose warm-up takes far longer than the relay's timeout (an ONNX Loop folded into the output times zero,
sized on this machine): the PUT /model that loads it ends with 504; while it loads, abort, the model, the jobs and the
metrics are answered at once and with their own replies; the late reply of the load is dropped, not handed to a later
call; and a shutdown during such a load stops the worker cleanly (exit code 0) within the documented 10 s.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from policy.predictor import GraspPredictor
from runtime.daemon.config import sim_config
from runtime.daemon.server import ServerThread
from tests.runtime.daemon.conftest import sim_overrides
from tests.runtime.daemon.helpers import eventually, slow_model

pytestmark = [pytest.mark.sim, pytest.mark.slow]

CALL_TIMEOUT_S = 2.0
SLOW_LOAD_S = 8.0  # the warm-up's length, measured on this machine at the start (longer when it gets busier)


def _trips_for(src: Path, tmp: Path, seconds: float) -> int:
    """Loop trips for a warm-up of about ``seconds`` here (measured, not a timing assertion)."""
    probe = GraspPredictor(slow_model(src, tmp / "probe.onnx", trips=20_000), warmup_runs=1)
    x = np.zeros((1, *probe.input_shape), np.float32)
    t0 = time.perf_counter()
    probe.predict(x)
    return max(100_000, int(20_000 * seconds / max(time.perf_counter() - t0, 1e-4)))


@pytest.fixture(scope="module")
def remote(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    d = tmp_path_factory.mktemp("remote")
    trips = _trips_for(daemon_models["plain"], d, SLOW_LOAD_S)
    slow = slow_model(daemon_models["plain"], d / "slow.onnx", trips=trips)
    cfg = sim_config(sim_overrides(daemon_models["plain"], d / "log", model={"warmup_runs": 1},
                                   api={"worker_call_timeout_s": CALL_TIMEOUT_S, "worker_nice": 0}))  # as measured
    server = ServerThread(cfg, split=True).start()
    # The simulated devices start in the worker after the model opens; SAPIEN's scene building and first renders hold
    # the worker's interpreter lock for seconds on a loaded CPU (a real device's driver does not), which would make the
    # quick calls below miss their 2 s as a side effect of the start-up, not of the slow load under test.
    assert server.service.wait_ready(240), "the simulated devices did not come up"
    client = httpx.Client(base_url=server.url, timeout=30.0)
    state = {"server": server, "client": client, "slow": slow, "trips": trips, "dir": d, "models": daemon_models}
    yield state
    client.close()
    server.stop()


def _put_in_background(url: str, path: Path) -> tuple[threading.Thread, dict[str, Any]]:
    out: dict[str, Any] = {}

    def put() -> None:
        try:
            with httpx.Client(base_url=url, timeout=120.0) as c:
                out["response"] = c.put("/model", json={"path": str(path)})
        except httpx.HTTPError as exc:  # the server went away (the shutdown test)
            out["error"] = exc

    t = threading.Thread(target=put, name="slow-put")
    t.start()
    return t, out


def _loading(c: httpx.Client) -> str | None:
    return c.get("/status").json().get("model_loading")


def _answers_are_its_own(c: httpx.Client, version_prefix: str) -> None:
    """Each call gets a reply of its own shape (a mixed-up reply would be another call's answer, or a 500)."""
    r = c.post("/abort")
    assert r.status_code == 200 and r.json() == {"aborting": False, "job": None}
    m = c.get("/model")
    assert m.status_code == 200 and m.json()["version"].startswith(version_prefix)
    jobs = c.get("/grasps")
    assert jobs.status_code == 200 and isinstance(jobs.json(), list)
    metrics = c.get("/metrics")
    assert metrics.status_code == 200 and "vtgrasp_state" in metrics.text
    assert c.get("/grasps/nope").status_code == 404


def test_a_slow_swap_ends_504_while_other_calls_are_answered_with_their_own_replies(remote: dict[str, Any]) -> None:
    c, slow = remote["client"], remote["slow"]
    put, out = _put_in_background(remote["server"].url, slow)
    eventually(lambda: _loading(c) == str(slow), timeout_s=60)
    _answers_are_its_own(c, "plain.onnx@")  # during the load (defect 5: abort does not queue behind it)
    assert _loading(c) == str(slow)  # the load was still running while all of that was answered
    put.join(120)
    r = out["response"]
    assert r.status_code == 504 and "did not answer swap_model" in r.json()["detail"]
    _answers_are_its_own(c, "plain.onnx@")  # after the timeout, the load still running
    # the load ends: its reply comes back late and is dropped; the swap itself took effect, as the 504 said it may
    eventually(lambda: _loading(c) is None, timeout_s=200, poll_s=0.2)
    eventually(lambda: c.get("/model").json()["version"].startswith("slow.onnx@"), timeout_s=30)
    for _ in range(3):
        _answers_are_its_own(c, "slow.onnx@")
    assert c.post("/model/rollback").json()["version"].startswith("plain.onnx@")


def test_a_shutdown_during_a_slow_load_stops_the_worker_cleanly_within_10_s(remote: dict[str, Any]) -> None:
    server, c = remote["server"], remote["client"]
    assert server.service.wait_ready(240)  # the simulator is up: the shutdown below waits for no start-up
    slower = slow_model(remote["models"]["plain"], remote["dir"] / "slower.onnx", trips=20 * remote["trips"])
    put, out = _put_in_background(server.url, slower)
    eventually(lambda: _loading(c) == str(slower), timeout_s=60)
    proc = server.service._proc
    t0 = time.monotonic()
    server.stop()  # what SIGTERM does: the service told at once, then uvicorn's graceful shutdown and the lifespan's
    proc.join(30)
    took = time.monotonic() - t0
    put.join(30)
    assert proc.exitcode == 0, f"worker exit code {proc.exitcode}"  # not killed, not aborted ("terminate called")
    assert took < 10.0, f"took {took:.1f} s to stop"
    if "response" in out:  # the load was cancelled: the PUT is answered (503), not left to time out
        assert out["response"].status_code == 503 and "cancelled" in out["response"].json()["detail"]
