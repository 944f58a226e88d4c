"""runtime.daemon.guard, as the daemon serves it: the Host and Origin checks, the token before the body, body and JSON
limits, strict request types, and the connection limits of the HTTP server (issue 19, defects 4, 6, 7, 8, 14, 15).

The service behind the API is a real DaemonService that is never started (no devices): a request the guard lets through
reaches it and is answered by it (503 "still starting" for a job, 200 for the reads), so a 403/401/413/422 here is the
guard's, and a 503 shows the request got past it.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from runtime.daemon.app import create_app
from runtime.daemon.config import sim_config
from runtime.daemon.server import ServerThread
from runtime.daemon.service import DaemonService
from tests.runtime.daemon.conftest import sim_overrides
from tests.runtime.daemon.helpers import eventually

pytestmark = pytest.mark.sim  # the service imports the sim backends (no scene is built)

TOKEN = "guard-test-token-1"
STATE_CHANGING = [("POST", "/release", None), ("POST", "/recover", None), ("POST", "/abort", None),
                  ("POST", "/model/rollback", None), ("POST", "/grasps", {"task": "pour"}), ("PUT", "/model", {"path": "/x"})]


def _server(models: dict[str, Path], tmp: Path, **api: Any) -> ServerThread:
    cfg = sim_config(sim_overrides(models["plain"], tmp / "log", api={"bind": "127.0.0.1:0", **api}))
    token = api.get("token")
    return ServerThread(cfg, service=DaemonService(cfg), token=token, manage_service=False).start()


@pytest.fixture(scope="module")
def open_daemon(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    """No token (the default loopback config) and a quick request deadline."""
    server = _server(daemon_models, tmp_path_factory.mktemp("guard_open"), header_timeout_s=0.5,
                     allowed_hosts=["robot.lan"], allowed_origins=["https://robot.example"])
    yield server
    server.stop()


@pytest.fixture(scope="module")
def token_daemon(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    server = _server(daemon_models, tmp_path_factory.mktemp("guard_token"), token=TOKEN)
    yield server
    server.stop()


def _client(server: ServerThread, **kw: Any) -> httpx.Client:
    return httpx.Client(base_url=server.url, timeout=10.0, **kw)


# ------------------------------------------------------------------------------------------------------ Origin and Host (6)


@pytest.mark.parametrize("method,path,body", STATE_CHANGING)
def test_state_changing_requests_from_a_foreign_origin_are_refused(open_daemon: ServerThread, method: str, path: str,
                                                                   body: Any) -> None:
    with _client(open_daemon) as c:
        for headers in ({"Origin": "http://evil.example"}, {"Origin": "null"}, {"Sec-Fetch-Site": "cross-site"},
                        {"Origin": f"http://localhost:{open_daemon.server.bound_port}"}):  # another origin of this host
            r = c.request(method, path, json=body, headers=headers)
            assert r.status_code == 403 and "cross" in r.json()["detail"], (headers, r.status_code, r.text)
        # the daemon's own origin (its live page), a configured one, and clients that send none get through to the service
        for headers in ({"Origin": open_daemon.url}, {"Origin": "https://robot.example"}, {}):
            r = c.request(method, path, json=body, headers=headers)
            assert r.status_code not in (401, 403), (headers, r.status_code, r.text)
    assert open_daemon.service.jobs() == []  # nothing was started (the service is not running: 503 for the jobs)


def test_reads_from_a_foreign_origin_get_no_cors_grant(open_daemon: ServerThread) -> None:
    with _client(open_daemon) as c:
        r = c.get("/status", headers={"Origin": "http://evil.example"})
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers  # the browser hides the answer


def test_without_a_token_only_loopback_and_allowed_host_names_are_answered(open_daemon: ServerThread) -> None:
    port = open_daemon.server.bound_port
    with _client(open_daemon) as c:
        for host in (f"evil.example:{port}", "rebind.attacker.test", f"192.168.1.20:{port}", ""):
            r = c.get("/status", headers={"Host": host})
            assert r.status_code == 403 and "Host" in r.json()["detail"], host
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", "LOCALHOST", f"robot.lan:{port}", f"[::1]:{port}"):
            assert c.get("/status", headers={"Host": host}).status_code == 200, host


def test_with_a_token_any_host_name_is_answered_with_the_token(token_daemon: ServerThread) -> None:
    with _client(token_daemon, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        assert c.get("/status", headers={"Host": "robot-pc:8080"}).status_code == 200  # the token is the check


# ------------------------------------------------------------------------------------------- the token, the docs (7, 8, 13)


@pytest.mark.parametrize("path", ["/openapi.json", "/docs", "/redoc", "/docs/oauth2-redirect"])
def test_the_schema_and_the_docs_need_the_token(token_daemon: ServerThread, path: str) -> None:
    with _client(token_daemon) as c:
        r = c.get(path)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert c.get(path, headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200


def test_a_non_ascii_credential_is_refused_not_crashed(token_daemon: ServerThread) -> None:
    with _client(token_daemon) as c:
        r = c.get("/status", headers={"Authorization": "Bearer guard-test-tökén".encode()})
    assert r.status_code == 401


async def _call_app(app: Any, method: str, path: str, headers: dict[str, str], chunks: list[bytes]) -> tuple[int, int, Any]:
    """Call the ASGI app directly with a body of ``chunks``; (status, chunks the app pulled, the JSON answer)."""
    pulled = 0
    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        nonlocal pulled
        if pulled >= len(chunks):
            return {"type": "http.disconnect"}
        pulled += 1
        return {"type": "http.request", "body": chunks[pulled - 1], "more_body": pulled < len(chunks)}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method, "path": path,
             "raw_path": path.encode(), "query_string": b"", "root_path": "", "scheme": "http",
             "server": ("127.0.0.1", 8080), "client": ("127.0.0.1", 5000),
             "headers": [(k.lower().encode(), v.encode()) for k, v in {"host": "127.0.0.1:8080", **headers}.items()]}
    await app(scope, receive, send)
    status = next(m["status"] for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return status, pulled, json.loads(body)


def test_the_token_is_checked_before_a_byte_of_the_body_is_read(token_daemon: ServerThread) -> None:
    app = create_app(token_daemon.service, token=TOKEN, manage_service=False)
    chunk = b"x" * (1 << 20)
    declared = {"content-type": "application/json", "content-length": str(400 * len(chunk))}
    status, pulled, _ = asyncio.run(_call_app(app, "POST", "/grasps", declared, [chunk] * 400))  # 400 MB announced
    assert status == 401 and pulled == 0
    status, pulled, _ = asyncio.run(_call_app(app, "POST", "/grasps", {"content-type": "application/json"}, [b"{not json"]))
    assert status == 401 and pulled == 0  # malformed JSON without the token: 401, not 422


def test_bodies_above_the_limit_are_refused_unread(token_daemon: ServerThread) -> None:
    app = create_app(token_daemon.service, token=TOKEN, manage_service=False)
    auth = {"authorization": f"Bearer {TOKEN}", "content-type": "application/json"}
    limit = token_daemon.service.config.api.max_body_bytes
    chunk = b" " * 4096
    status, pulled, answer = asyncio.run(_call_app(app, "POST", "/grasps", {**auth, "content-length": str(10**9)}, [chunk]))
    assert status == 413 and pulled == 0 and str(limit) in answer["detail"]
    chunks = [chunk] * (4 * limit // len(chunk))  # chunked: no length announced, read only up to the limit
    status, pulled, _ = asyncio.run(_call_app(app, "POST", "/grasps", auth, chunks))
    assert status == 413 and pulled * len(chunk) <= limit + len(chunk) < len(chunks) * len(chunk)
    with _client(token_daemon, headers={"Authorization": f"Bearer {TOKEN}"}) as c:  # and over real HTTP
        r = c.put("/model", content=b'{"path": "' + b"a" * (2 * limit) + b'"}', headers={"content-type": "application/json"})
        assert r.status_code == 413


# --------------------------------------------------------------------------------------- non-standard JSON, strict types (4, 15)


@pytest.mark.parametrize("method,path,body", [
    ("POST", "/grasps", '{"task": "pour", "seed": NaN}'),
    ("POST", "/grasps", '{"task": "pour", "seed": Infinity}'),
    ("POST", "/grasps", '{"task": "pour", "max_attempts": -Infinity}'),
    ("POST", "/grasps", '{"task": "pour", "seed": 1e400}'),
    ("POST", "/grasps", '{"task": "\\ud800"}'),
    ("PUT", "/model", '{"path": NaN}'),
    ("PUT", "/model", '{"path": "/models/\\udfff.onnx"}'),
    ("PUT", "/model", '{"path": "m.onnx", "x": [1, {"y": -1e999}]}'),
])
def test_non_standard_json_is_a_422_not_a_500(open_daemon: ServerThread, method: str, path: str, body: str) -> None:
    with _client(open_daemon) as c:
        r = c.request(method, path, content=body.encode(), headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert "not standard JSON" in json.dumps(r.json()["detail"])


@pytest.mark.parametrize("body", [{"task": "pour", "max_attempts": "3"}, {"task": "pour", "max_attempts": True},
                                  {"task": "pour", "seed": False}, {"task": "pour", "seed": "7"},
                                  {"task": "pour", "max_attempts": 2.5}, {"task": 1}])
def test_request_fields_have_strict_types(open_daemon: ServerThread, body: dict[str, Any]) -> None:
    with _client(open_daemon) as c:
        r = c.post("/grasps", json=body)
        assert r.status_code == 422, (body, r.status_code)
        for valid in ({"task": "pour", "seed": 3, "max_attempts": 2}, {"task": "pour", "seed": 3.0}):  # 3.0: a JSON integer
            assert c.post("/grasps", json=valid).status_code == 503  # valid: it reaches the (not started) service
        assert c.put("/model", json={"path": 5}).status_code == 422


# -------------------------------------------------------------------------------------------------- idle connections (14)


def _half_sent(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=30)
    s.sendall(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # the headers never end
    return s


def _closed_by_server(s: socket.socket) -> bool:
    try:
        return s.recv(1024) == b""
    except ConnectionResetError:
        return True


def test_half_sent_requests_are_closed_after_the_deadline(open_daemon: ServerThread) -> None:
    port = open_daemon.server.bound_port
    socks = [_half_sent(port) for _ in range(5)]
    try:
        for s in socks:  # each half-sent request is closed after api.header_timeout_s (recv blocks until then)
            assert _closed_by_server(s)
        eventually(lambda: len(open_daemon.server.server_state.connections) == 0, timeout_s=30)
    finally:
        for s in socks:
            s.close()
    with _client(open_daemon) as c:  # a complete request is answered as before; a long poll is not cut by the deadline
        assert c.get("/status").status_code == 200
        assert c.get("/grasps/nope", params={"wait_s": 1.0}).status_code == 404


def test_connections_beyond_the_cap_are_closed_as_they_arrive(daemon_models: dict[str, Path], tmp_path: Path) -> None:
    server = _server(daemon_models, tmp_path, header_timeout_s=120.0, max_connections=4)  # no deadline within the test
    state = server.server.server_state
    held = [_half_sent(server.server.bound_port) for _ in range(4)]
    try:
        eventually(lambda: len(state.connections) == 4, timeout_s=30)
        for _ in range(3):
            extra = _half_sent(server.server.bound_port)
            assert _closed_by_server(extra)  # refused at once ...
            extra.close()
        assert len(state.connections) == 4  # ... while the four within the cap are still held (their deadline is far)
    finally:
        for s in held:
            s.close()
        eventually(lambda: len(state.connections) == 0, timeout_s=30)
        with _client(server) as c:
            assert c.get("/status").status_code == 200
        server.stop()


def test_a_starting_daemon_says_when_to_ask_again(open_daemon: ServerThread) -> None:
    # the client (runtime/commands/client.py) waits on a 503 "starting" for as long as Retry-After says
    with _client(open_daemon) as c:
        r = c.post("/grasps", json={"task": "pour", "seed": 3})
    assert r.status_code == 503 and "starting" in r.json()["detail"]
    assert r.headers.get("Retry-After") == "2"
