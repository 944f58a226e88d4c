"""What every request to the daemon passes before the API sees it, and the connection limits of its HTTP server.

:class:`RequestGuard` (ASGI middleware, outermost after the error handler) checks, in this order, each refusal with
``{"detail": "<why>"}``:

1. **Host** (403), when the daemon has no token: the Host header must name a loopback address, the bound address or one
   of ``api.allowed_hosts``. Without a token, a web page the robot computer's browser opens could otherwise reach the
   API through DNS rebinding (a name of the attacker's resolving to 127.0.0.1). With a token the token is the check: a
   browser never sends it to a page that does not know it.
2. **Origin** (403) of state-changing requests (anything but GET, HEAD, OPTIONS): a browser's cross-site request (the
   ``Origin`` header, or ``Sec-Fetch-Site: cross-site``) is refused unless it is the daemon's own origin (the live page
   it serves) or in ``api.allowed_origins``. Clients that are not browsers send no Origin and are not affected.
3. **Token** (401, ``WWW-Authenticate: Bearer``) on every path (the schema and the docs too), before a byte of the body
   is read.
4. **Body size** (413): a declared ``Content-Length`` above ``api.max_body_bytes`` is refused unread; a chunked body is
   read only up to the limit.
5. **Strict JSON** (422): a body that Python's parser would accept but JSON does not have (NaN, Infinity, a number that
   overflows a float, a lone UTF-16 surrogate) is refused, so no such value reaches the API or its error messages.

:class:`GuardedH11Protocol` is the server's HTTP protocol: a connection must deliver a complete request within
``api.header_timeout_s`` (slow and idle half-sent requests are closed), and connections beyond ``api.max_connections``
are closed as they arrive.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from hal.strict_json import NonStandardJSON, loads_strict

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"})
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})


def strict_json_problem(body: bytes) -> str | None:
    """Why ``body`` is not standard JSON in a way Python's own parser would let through, or None (also None for a body
    that is not JSON at all: FastAPI reports that itself, as it always did)."""
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        return None
    try:
        loads_strict(text)
    except NonStandardJSON as exc:
        return str(exc)
    except (ValueError, RecursionError):
        return None
    return None


def host_name(host_header: str) -> str:
    """The name in a Host header, lower case, without the port: ``[::1]:8080`` -> ``::1``, ``Robot:80`` -> ``robot``."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1:].partition("]")[0]
    if h.count(":") == 1:
        h = h.partition(":")[0]
    return h.rstrip(".")


def _is_loopback_name(name: str) -> bool:
    if name in LOOPBACK_NAMES or name.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


class RequestGuard:
    """See the module docstring. ``token`` None: no token check, and the Host check is on."""

    def __init__(self, app: ASGIApp, *, token: str | None, bind_host: str, allowed_hosts: Iterable[str] = (),
                 allowed_origins: Iterable[str] = (), max_body_bytes: int = 64 * 1024) -> None:
        self.app = app
        self.token = None if token is None else token.encode("ascii")
        self.hosts = {host_name(h) for h in allowed_hosts}
        if bind_host not in WILDCARD_HOSTS:
            self.hosts.add(host_name(bind_host if ":" not in bind_host else f"[{bind_host}]"))
        self.origins = {o.lower() for o in allowed_origins}
        self.max_body_bytes = int(max_body_bytes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers: dict[bytes, bytes] = {}
        for k, v in scope.get("headers", []):
            headers.setdefault(bytes(k).lower(), bytes(v))
        refusal = self._refusal(str(scope.get("method", "GET")).upper(), headers)
        if refusal is not None:
            await _respond(send, *refusal)
            return
        body, problem = await self._read_body(headers, receive)
        if problem is not None:
            await _respond(send, *problem)
            return
        if body and _is_json(headers.get(b"content-type", b"")):
            why = strict_json_problem(body)
            if why is not None:
                await _respond(send, 422, [{"type": "json_invalid", "loc": ["body"], "input": None,
                                            "msg": f"not standard JSON: {why}"}], {})
                return
        await self.app(scope, _replay(body, receive), send)

    def _refusal(self, method: str, headers: dict[bytes, bytes]) -> tuple[int, Any, dict[str, str]] | None:
        host = headers.get(b"host", b"").decode("latin-1")
        if self.token is None:
            name = host_name(host)
            if not (_is_loopback_name(name) or name in self.hosts):
                return 403, (f"Host {host!r} is not this daemon's address; without a token only loopback names and "
                             "api.allowed_hosts are answered"), {}
        if method not in SAFE_METHODS:
            origin = headers.get(b"origin", b"").decode("latin-1").strip().lower()
            site = headers.get(b"sec-fetch-site", b"").decode("latin-1").strip().lower()
            own = {f"http://{host.lower()}", f"https://{host.lower()}"}
            if origin and origin not in own and origin not in self.origins:
                return 403, f"cross-origin request from {origin!r} refused (add it to api.allowed_origins if it is yours)", {}
            if not origin and site == "cross-site":
                return 403, "cross-site request refused", {}
        if self.token is not None:
            scheme, _, cred = headers.get(b"authorization", b"").partition(b" ")
            if scheme.lower() != b"bearer" or not hmac.compare_digest(cred.strip(), self.token):
                return 401, "missing or wrong bearer token", {"www-authenticate": "Bearer"}
        return None

    async def _read_body(self, headers: dict[bytes, bytes], receive: Receive) -> tuple[bytes, tuple[int, Any, dict] | None]:
        too_big = (413, f"request body above {self.max_body_bytes} bytes", {"connection": "close"})
        declared = headers.get(b"content-length")
        if declared is not None:
            try:
                if int(declared) > self.max_body_bytes:
                    return b"", too_big
            except ValueError:
                return b"", (400, "invalid Content-Length", {"connection": "close"})
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                break
            chunk = bytes(message.get("body", b""))
            size += len(chunk)
            if size > self.max_body_bytes:
                return b"", too_big
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        return b"".join(chunks), None


def _is_json(content_type: bytes) -> bool:
    ct = content_type.split(b";", 1)[0].strip().lower()
    return not ct or ct == b"application/json" or ct.endswith(b"+json")  # FastAPI parses a body without a type as JSON


def _replay(body: bytes, receive: Receive) -> Receive:
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()  # then the real channel: a disconnect while the app waits (long polls)

    return replay


async def _respond(send: Send, status: int, detail: Any, headers: dict[str, str]) -> None:
    body = json.dumps({"detail": detail}).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    raw += [(k.encode(), v.encode()) for k, v in headers.items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline for each request and a cap on open connections (module docstring).
    ``header_timeout_s`` and ``max_connections`` are class attributes: :func:`guarded_protocol` makes the subclass."""

    header_timeout_s: float = 10.0
    max_connections: int = 64

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._request_deadline: asyncio.TimerHandle | None = None
        if len(self.connections) > self.max_connections:
            transport.close()  # refused as it arrives: it never holds a slot
            return
        self._arm()

    def _arm(self) -> None:
        self._disarm()
        self._request_deadline = self.loop.call_later(self.header_timeout_s, self._too_slow)

    def _disarm(self) -> None:
        timer = getattr(self, "_request_deadline", None)
        if timer is not None:
            timer.cancel()
            self._request_deadline = None

    def _too_slow(self) -> None:
        self._request_deadline = None
        if self.conn.their_state is not h11.DONE and not self.transport.is_closing():
            self.transport.close()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self.conn.their_state is h11.DONE:  # the whole request is in: the app takes it from here (long polls too)
            self._disarm()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm()  # the next request on this keep-alive connection gets its own deadline

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


def guarded_protocol(*, header_timeout_s: float, max_connections: int) -> type[GuardedH11Protocol]:
    return type("GuardedH11Protocol", (GuardedH11Protocol,),
                {"header_timeout_s": float(header_timeout_s), "max_connections": int(max_connections)})


__all__ = ["GuardedH11Protocol", "RequestGuard", "guarded_protocol", "host_name", "strict_json_problem"]
