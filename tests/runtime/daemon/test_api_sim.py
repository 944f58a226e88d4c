"""Sim mode end to end through the HTTP API: one daemon (uvicorn in a thread, real HTTP) for the module.

The daemon starts with a model whose threshold commits every closed grasp, is hot-swapped to one that rejects every grasp,
and is stopped at the end; the attempt log is then checked record by record.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from policy.dataset import DatasetReader, LabelSource, check_dataset
from runtime.cli import main as cli_main
from runtime.daemon.config import sim_config
from runtime.daemon.server import ServerThread
from tests.runtime.daemon.conftest import sim_overrides
from tests.runtime.daemon.helpers import eventually

pytestmark = pytest.mark.sim

OUTCOMES = {"success", "failure", "aborted", "error"}


@pytest.fixture(scope="module")
def daemon(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    log_dir = tmp_path_factory.mktemp("api_sim") / "grasps"
    cfg = sim_config(sim_overrides(daemon_models["commit"], log_dir, sim={"seed": 103}))
    server = ServerThread(cfg).start()
    assert server.service.wait_ready(180)
    client = httpx.Client(base_url=server.url, timeout=30.0)
    eventually(lambda: client.get("/status").json()["state"] == "ready", timeout_s=60)
    state: dict[str, Any] = {"server": server, "client": client, "log_dir": log_dir, "logged": [], "models": daemon_models}
    yield state
    client.close()
    server.stop()


def _wait(client: httpx.Client, job_id: str) -> dict[str, Any]:
    for _ in range(60):
        job = client.get(f"/grasps/{job_id}", params={"wait_s": 5}).json()
        if job["state"] == "done":
            return job
    raise AssertionError(f"job {job_id} did not finish")


def test_status_health_and_model(daemon: dict[str, Any]) -> None:
    c = daemon["client"]
    st = c.get("/status").json()
    assert st["state"] == "ready" and st["mode"] == "sim" and st["model"].startswith("commit.onnx@")
    h = c.get("/health").json()
    assert h["level"] == "ok" and set(h["devices"]) == {"gripper", "tactile", "camera", "arm", "log"}
    assert all(d["level"] == "ok" for d in h["devices"].values())
    assert h["devices"]["gripper"]["device"].startswith("SimGripper")
    m = c.get("/model").json()
    assert m["threshold"] == 0.0 and m["encoder_config"]["view"] == "full" and m["input_shape"] == [2, 30, 40]
    assert c.get("/openapi.json").json()["paths"]["/grasps"]["post"]


def test_a_grasp_end_to_end_one_at_a_time(daemon: dict[str, Any]) -> None:
    c = daemon["client"]
    r = c.post("/grasps", json={"task": "pour"})
    assert r.status_code == 202
    job = r.json()
    assert job["state"] in ("queued", "running") and job["task"] == "pour"
    busy = c.post("/grasps", json={"task": "carry"})
    assert busy.status_code == 409 and "one job at a time" in busy.json()["detail"]
    job = _wait(c, job["id"])
    assert job["outcome"] in OUTCOMES and job["outcome"] != "error", job["reason"]
    assert job["seed"] == 103  # the config's first scene
    if job["n_candidates"]:
        assert job["committed"] is True  # threshold 0: the first closed grasp is lifted
        lifted = [a for a in job["attempts"] if a["lifted"]]
        assert len(lifted) == 1 and isinstance(lifted[0]["oracle_success"], bool)
        assert job["outcome"] == ("success" if lifted[0]["held"] else "failure")
        assert 0.0 < lifted[0]["success_probability"] < 1.0 and lifted[0]["decision_ms"] > 0
    assert len(job["logged_attempt_ids"]) == len([a for a in job["attempts"] if a["skipped"] is None])
    daemon["logged"] += job["logged_attempt_ids"]
    listed = c.get("/grasps").json()
    assert listed[0]["id"] == job["id"]


def test_cli_grasp_and_status(daemon: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    url = daemon["server"].url
    assert cli_main(["status", "--url", url]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["state"] == "ready"
    code = cli_main(["grasp", "--task", "carry", "--seed", "105", "--url", url])
    out = json.loads(capsys.readouterr().out)
    assert {"outcome", "attempts", "task"} <= set(out) and out["task"] == "carry" and out["seed"] == 105
    assert out["outcome"] in OUTCOMES and code == {"success": 0, "failure": 1, "aborted": 1, "error": 3}[out["outcome"]]
    daemon["logged"] += out["logged_attempt_ids"]
    assert cli_main(["status", "--url", "http://127.0.0.1:9"]) == 2  # nothing listens there
    assert json.loads(capsys.readouterr().out)["state"] == "unreachable"


def test_bad_requests_are_refused_not_crashed(daemon: dict[str, Any]) -> None:
    c = daemon["client"]
    assert c.post("/grasps", json={"task": "juggle"}).status_code == 422
    assert c.post("/grasps", json={"task": "pour", "seed": -1}).status_code == 422
    assert c.post("/grasps", json={"task": "pour", "colour": "red"}).status_code == 422
    assert c.get("/grasps/nope").status_code == 404
    assert c.post("/abort").json() == {"aborting": False, "job": None}


def test_a_bad_model_is_refused_and_the_current_one_stays(daemon: dict[str, Any], tmp_path: Path) -> None:
    c = daemon["client"]
    before = c.get("/model").json()
    good = daemon["models"]["reject"]
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    flipped = tmp_path / "flipped.onnx"
    data = bytearray(good.read_bytes())
    data[len(data) // 2] ^= 0xFF
    flipped.write_bytes(bytes(data))
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model at all")
    for bad, code in ((tmp_path / "missing.onnx", 404), (truncated, 422), (flipped, 422), (garbage, 422), (tmp_path, 404)):
        r = c.put("/model", json={"path": str(bad)})
        assert r.status_code == code, bad
        assert before["version"] in r.json()["detail"]  # says the current one stays
    assert c.get("/model").json()["sha256"] == before["sha256"]


def test_hot_swap_then_a_rejecting_model_tries_several_grasps(daemon: dict[str, Any]) -> None:
    c = daemon["client"]
    r = c.put("/model", json={"path": str(daemon["models"]["reject"])})
    assert r.status_code == 200 and r.json()["threshold"] == 1.0
    assert c.get("/status").json()["model"].startswith("reject.onnx@")
    job = _wait(c, c.post("/grasps", json={"task": "handover", "seed": 109, "max_attempts": 2}).json()["id"])
    assert job["outcome"] in ("failure", "error") and job["committed"] in (False, None)
    closed = [a for a in job["attempts"] if a["skipped"] is None]
    assert len(closed) <= 2 and not any(a["lifted"] for a in job["attempts"])
    daemon["logged"] += job["logged_attempt_ids"]


def test_abort_mid_grasp(daemon: dict[str, Any]) -> None:
    c = daemon["client"]
    job = c.post("/grasps", json={"task": "open", "seed": 105, "max_attempts": 5}).json()
    # the rejecting model: after the first closed grasp is released, abort while the next ones are being tried
    eventually(lambda: len(c.get(f"/grasps/{job['id']}").json()["attempts"]) >= 1, timeout_s=30)
    r = c.post("/abort").json()
    assert r["aborting"] and r["job"]["id"] == job["id"] and r["job"]["abort_requested"]
    job = _wait(c, job["id"])
    assert job["outcome"] == "aborted" and not any(a["lifted"] for a in job["attempts"])
    assert 1 <= len(job["attempts"]) < 5
    daemon["logged"] += job["logged_attempt_ids"]
    assert c.get("/status").json()["state"] in ("ready", "degraded")


def test_metrics(daemon: dict[str, Any]) -> None:
    text = daemon["client"].get("/metrics").text
    assert 'vtgrasp_grasps_total{outcome="aborted",task="open"} 1.0' in text
    assert "vtgrasp_decision_seconds_count" in text and 'vtgrasp_device_health{device="gripper"} 0.0' in text
    assert 'vtgrasp_device_staleness_seconds{device="tactile"}' in text and 'vtgrasp_state{state="ready"} 1.0' in text
    assert "vtgrasp_logged_attempts_total" in text


def test_stop_closes_everything_and_every_logged_attempt_is_in_the_dataset(daemon: dict[str, Any]) -> None:
    server = daemon["server"]
    server.stop()
    st = server.service.status()
    assert st["state"] == "stopped"
    assert not any(server.service.hal.is_connected(c) for c in ("gripper", "tactile", "camera", "arm"))
    report = check_dataset(daemon["log_dir"])
    assert report.ok, report.problems
    with DatasetReader(daemon["log_dir"]) as r:
        attempts = {a.id: a for a in r.attempts()}
        assert sorted(attempts) == sorted(daemon["logged"]) and not r.skipped
        for a in attempts.values():
            assert a.labels.source in (LabelSource.SIM_ORACLE, LabelSource.UNLABELLED)
            assert (a.labels.source == LabelSource.SIM_ORACLE) == bool(a.meta["lifted"])
            assert a.prediction is not None and a.prediction.model_version.split("@")[0] in ("commit.onnx", "reject.onnx")
            obs = r.observation(a.observation_id)
            assert obs.source == "sim" and a.labels.task in obs.heatmaps and obs.objects


def test_copy_of_the_log_reads_after_stop(daemon: dict[str, Any], tmp_path: Path) -> None:
    dest = tmp_path / "copy"
    shutil.copytree(daemon["log_dir"], dest)
    assert check_dataset(dest).ok
