"""PUT /model against hostile model files (issue 19, defects 3, 9, 10, 11): every metadata field is checked before a model
is accepted (a refused model never replaces the current one, and GET /model keeps answering), the checksum is required,
model files are size-capped before they are read, and what a caller sends is escaped in the log.

A real DaemonService that is never started (no devices: a swap needs none), behind the real app and server."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from runtime.daemon.config import sim_config
from runtime.daemon.server import ServerThread
from runtime.daemon.service import DaemonService
from tests.runtime.daemon.conftest import sim_overrides
from tests.runtime.daemon.helpers import rewrite_metadata

pytestmark = pytest.mark.sim  # the service imports the sim backends (no scene is built)


@pytest.fixture(scope="module")
def swap(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    d = tmp_path_factory.mktemp("swap")
    cfg = sim_config(sim_overrides(daemon_models["plain"], d / "log", model={"warmup_runs": 1}))
    server = ServerThread(cfg, service=DaemonService(cfg), manage_service=False).start()
    client = httpx.Client(base_url=server.url, timeout=60.0)
    yield {"server": server, "client": client, "dir": d, "models": daemon_models}
    client.close()
    server.stop()


def _refused_and_kept(swap: dict[str, Any], path: Path, code: int = 422) -> str:
    c = swap["client"]
    before = c.get("/model").json()
    r = c.put("/model", json={"path": str(path)})
    assert r.status_code == code, r.text
    detail = r.json()["detail"]
    assert before["version"] in detail  # says the current one stays ...
    after = c.get("/model")
    assert after.status_code == 200 and after.json()["sha256"] == before["sha256"]  # ... and it did; GET /model answers
    assert swap["server"].service.model.sha256 == before["sha256"]
    return str(detail)


@pytest.mark.parametrize("name,change,words", [
    ("negative", lambda m: {**m, "threshold": -1}, "'threshold' must be a number in [0, 1]"),
    ("nan", lambda m: {**m, "threshold": float("nan")}, "not valid JSON"),
    ("string", lambda m: {**m, "threshold": "abc"}, "'threshold' must be a number in [0, 1]"),
    ("above_one", lambda m: {**m, "threshold": 1.01}, "'threshold'"),
    ("no_checksum", lambda m: {k: v for k, v in m.items() if k != "graph_sha256"}, "lacks 'graph_sha256'"),
    ("bad_checksum", lambda m: {**m, "graph_sha256": "0" * 64}, "checksum"),
    ("lineage", lambda m: {**m, "lineage": "trained"}, "'lineage'"),
    ("created", lambda m: {**m, "created_utc": 20261216}, "'created_utc'"),
    ("encoder", lambda m: {**m, "encoder_config": None}, "encoder config"),
    ("shape", lambda m: {**m, "inputs": [{**m["inputs"][0], "shape": ["batch", 2, 30, 41]}]}, "input shape"),
])
def test_a_model_with_bad_metadata_is_refused_and_the_current_one_stays(swap: dict[str, Any], name: str, change: Any,
                                                                        words: str) -> None:
    bad = rewrite_metadata(swap["models"]["plain"], swap["dir"] / f"{name}.onnx", change)
    assert words in _refused_and_kept(swap, bad)


def test_a_good_model_still_swaps_in(swap: dict[str, Any]) -> None:
    c = swap["client"]
    r = c.put("/model", json={"path": str(swap["models"]["commit"])})
    assert r.status_code == 200 and r.json()["threshold"] == 0.0
    assert c.post("/model/rollback").json()["version"].startswith("plain.onnx@")


def test_model_files_above_the_limit_are_refused_unread(swap: dict[str, Any]) -> None:
    huge = swap["dir"] / "huge.onnx"
    with open(huge, "wb") as f:
        f.truncate(2 * 2**30)  # 2 GB, sparse: refused from its size (it was read whole: 9.9 s and 2.6 GB)
    assert "above the limit" in _refused_and_kept(swap, huge)


def test_what_a_caller_sends_is_escaped_in_the_log(swap: dict[str, Any], caplog: pytest.LogCaptureFixture) -> None:
    forged = swap["dir"] / "x.onnx\n2026-12-16 16:00:00 CRITICAL runtime.daemon: the gripper is on fire"
    forged.write_bytes(b"\x08\x07not a model")
    with caplog.at_level(logging.INFO, logger="runtime.daemon"):
        _refused_and_kept(swap, forged)
    lines = [r.getMessage() for r in caplog.records if r.name.startswith("runtime.daemon")]
    assert any("x.onnx\\n2026-12-16" in m for m in lines), lines  # logged, escaped ...
    assert not any("\n" in m for m in lines)  # ... on one line each: no forged entry
