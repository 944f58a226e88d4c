"""Off loopback a token is required (401 without it), and schema-based fuzzing of every endpoint finds no 500.

One sim daemon bound to 0.0.0.0 with a token, served by uvicorn over real HTTP for the auth checks; schemathesis fuzzes the
same service through the ASGI transport (an app that does not own the service's lifecycle), sending the token.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.generation.modes import GenerationMode
from schemathesis.specs.openapi.checks import negative_data_rejection

from hal.errors import ConfigError
from runtime.daemon.app import create_app
from runtime.daemon.config import sim_config
from runtime.daemon.server import ServerThread
from tests.runtime.daemon.conftest import sim_overrides
from tests.runtime.daemon.helpers import eventually

pytestmark = pytest.mark.sim

TOKEN = "correct-horse-battery"


def test_binding_off_loopback_without_a_token_is_refused(daemon_models: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        sim_config(sim_overrides(daemon_models["plain"], tmp_path, api={"bind": "0.0.0.0:0"}))
    assert info.value.field == "api.token"


@pytest.fixture(scope="module")
def secured(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    log_dir = tmp_path_factory.mktemp("secured") / "grasps"
    cfg = sim_config(sim_overrides(daemon_models["reject"], log_dir, api={"bind": "0.0.0.0:0", "token": TOKEN},
                                   selection={"max_attempts": 1}, sim={"seed": 105}))
    server = ServerThread(cfg).start()
    assert server.service.wait_ready(180)
    url = f"http://127.0.0.1:{server.server.bound_port}"
    good = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0)
    eventually(lambda: good.get("/status").json()["state"] == "ready", timeout_s=60)
    fuzz_app = create_app(server.service, token=TOKEN, manage_service=False)
    yield {"server": server, "url": url, "good": good, "app": fuzz_app}
    good.close()
    server.stop()


@pytest.mark.parametrize("method,path", [("GET", "/status"), ("GET", "/health"), ("POST", "/grasps"), ("GET", "/grasps"),
                                         ("GET", "/grasps/x"), ("POST", "/abort"), ("POST", "/release"), ("POST", "/recover"),
                                         ("GET", "/model"), ("PUT", "/model"), ("POST", "/model/rollback"), ("GET", "/metrics"),
                                         ("GET", "/openapi.json"), ("GET", "/docs"), ("GET", "/redoc"), ("GET", "/")])
def test_every_endpoint_needs_the_token(secured: dict[str, Any], method: str, path: str) -> None:
    with httpx.Client(base_url=secured["url"], timeout=10.0) as anon:
        body = {"task": "pour"} if path == "/grasps" and method == "POST" else ({"path": "/x"} if method == "PUT" else None)
        for headers in ({}, {"Authorization": "Bearer wrong-token-here"}, {"Authorization": f"Basic {TOKEN}"}):
            r = anon.request(method, path, json=body, headers=headers)
            assert r.status_code == 401, (method, path, headers, r.status_code)
            assert r.headers["www-authenticate"] == "Bearer"
    assert secured["server"].service.jobs() == []  # nothing was started by the refused requests


def test_the_token_lets_requests_through(secured: dict[str, Any]) -> None:
    good = secured["good"]
    assert good.get("/status").json()["state"] == "ready"
    assert good.get("/metrics").status_code == 200
    spec = good.get("/openapi.json").json()
    assert "HTTPBearer" in spec["components"]["securitySchemes"]


def test_fuzzing_every_endpoint_finds_no_server_error(secured: dict[str, Any]) -> None:
    # Hypothesis driven directly over schemathesis' per-operation strategies (schemathesis' lazy pytest fixture loader
    # does not work with pytest 9), checking responses against the schema: no 500, documented status codes and bodies.
    from hypothesis import given

    headers = {"Authorization": f"Bearer {TOKEN}"}
    schema = schemathesis.openapi.from_asgi("/openapi.json", secured["app"], headers=headers)  # the schema needs it too
    operations = [r.ok() for r in schema.get_all_operations()]
    assert {f"{op.method.upper()} {op.path}" for op in operations} >= {  # every endpoint of the API is fuzzed
        "GET /status", "GET /health", "POST /grasps", "GET /grasps", "GET /grasps/{job_id}", "POST /abort", "POST /release",
        "POST /recover", "GET /model", "PUT /model", "POST /model/rollback", "GET /metrics"}
    seen: dict[str, set[int]] = {}

    def fuzzer(op: Any, mode: GenerationMode) -> Any:
        # invalid requests must get a 4xx, not a 500; strictness beyond the schema is not asked for: unknown query
        # parameters are ignored (HTTP custom), and the token header is always sent here (401s are tested above)
        excluded = [negative_data_rejection] if mode == GenerationMode.NEGATIVE else []

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def fuzz(case: Any) -> None:
            response = case.call_and_validate(headers=headers, excluded_checks=excluded)
            seen.setdefault(f"{mode.value} {case.method} {case.path}", set()).add(response.status_code)

        return fuzz

    for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):  # schema-valid requests, then invalid ones
        for op in operations:
            fuzzer(op, mode)()
    codes = set().union(*seen.values())
    assert not any(c >= 500 for c in codes) and 422 in codes and 202 in codes and 200 in codes, seen
    negative = set().union(*(v for k, v in seen.items() if k.startswith("negative")))
    assert negative and all(c < 500 for c in negative) and 422 in negative


def test_the_daemon_survived_the_fuzzing(secured: dict[str, Any]) -> None:
    good = secured["good"]
    svc = secured["server"].service
    for job in svc.jobs():
        job.done.wait(60)
    st = good.get("/status").json()
    assert st["state"] in ("ready", "degraded"), st
    assert good.get("/model").json()["version"].startswith("reject.onnx@")  # no fuzzed path replaced the model
