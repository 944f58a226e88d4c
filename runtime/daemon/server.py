"""Serving the API with uvicorn, programmatically: in the main thread until SIGTERM (the daemon), or in a thread (tests).

SIGTERM / SIGINT: the service is told at once (new jobs refused, the job in flight aborted at its next safe point, waiting
clients answered), then uvicorn stops accepting connections, lets open requests finish (``api.graceful_shutdown_s``), and
the app's lifespan shuts the service down (devices closed, log closed). The process then exits 0.

Uvicorn re-raises a captured signal once it has shut down (so a plain ``kill`` ends the process with 143); the daemon
overrides ``capture_signals`` to keep the graceful shutdown and exit 0, as its contract says.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import socket
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import Any

import uvicorn

from runtime.daemon.app import ServiceAPI, create_app
from runtime.daemon.config import DaemonConfig
from runtime.daemon.guard import guarded_protocol
from runtime.daemon.service import DaemonService

log = logging.getLogger(__name__)

HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class DaemonServer(uvicorn.Server):
    """A uvicorn server that tells the service about a shutdown signal before uvicorn starts its own graceful shutdown."""

    def __init__(self, config: uvicorn.Config, service: Any) -> None:
        super().__init__(config)
        self.service = service

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        original = {sig: signal.signal(sig, self.handle_exit) for sig in HANDLED_SIGNALS}
        try:
            yield
        finally:
            for sig, handler in original.items():
                signal.signal(sig, handler)

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        log.info("signal %s: shutting down", signal.Signals(sig).name)
        self.service.begin_shutdown()
        super().handle_exit(sig, frame)

    @property
    def bound_port(self) -> int | None:
        for srv in getattr(self, "servers", []):
            for sock in srv.sockets:
                return int(sock.getsockname()[1])
        return None


def make_server(config: DaemonConfig, *, service: ServiceAPI | None = None, token: str | None = None,
                log_level: str = "warning", split: bool = False, manage_service: bool = True) -> DaemonServer:
    """The service (validating the model: raises when it is missing or invalid) and its uvicorn server, not started.
    ``split``: the service runs in a worker process of its own (:mod:`runtime.daemon.remote`), the API in this one.
    Every secret is read and checked first (a bad ``api.token_file`` raises ConfigError before any device or process is
    started: a worker already running would keep a failed daemon alive)."""
    tok = token if token is not None else config.api.resolved_token()
    svc: ServiceAPI
    if service is not None:
        svc = service
    elif split:
        from runtime.daemon.remote import RemoteService

        svc = RemoteService(config)
    else:
        svc = DaemonService(config)
    api = config.api
    try:
        app = create_app(svc, token=tok, manage_service=manage_service)
        uv = uvicorn.Config(app, host=api.host, port=api.port, log_level=log_level, lifespan="on", access_log=False,
                            timeout_graceful_shutdown=int(max(1, round(api.graceful_shutdown_s))), timeout_keep_alive=5,
                            http=guarded_protocol(header_timeout_s=api.header_timeout_s, max_connections=api.max_connections))
    except BaseException:
        if service is None:
            svc.shutdown()  # never leave a worker process behind a server that will not run
        raise
    return DaemonServer(uv, svc)


def serve(config: DaemonConfig, *, token: str | None = None, log_level: str = "warning", split: bool = True) -> int:
    """Run the daemon in this (main) thread until SIGTERM or SIGINT; returns the exit code. By default the service runs in
    a worker process (``split``), so the API answers whatever the devices are doing."""
    server = make_server(config, token=token, log_level=log_level, split=split)
    server.run()
    return 0


class ServerThread:
    """The daemon's server in a background thread of this process (tests, benchmarks): ``url``, ``stop()``."""

    def __init__(self, config: DaemonConfig, *, service: ServiceAPI | None = None, token: str | None = None,
                 split: bool = False, manage_service: bool = True) -> None:
        self.server = make_server(config, service=service, token=token, split=split, manage_service=manage_service)
        self.service: Any = self.server.service
        self.thread = threading.Thread(target=self.server.run, name="vtgrasp-uvicorn", daemon=True)

    def start(self, *, timeout_s: float = 30.0) -> ServerThread:
        self.thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the daemon's server did not start")
            time.sleep(0.01)
        return self

    @property
    def url(self) -> str:
        host = self.server.config.host
        return f"http://{host}:{self.server.bound_port}"

    def stop(self, *, timeout_s: float = 15.0) -> None:
        self.service.begin_shutdown()
        self.server.should_exit = True
        self.thread.join(timeout=timeout_s)

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free right now (for tests that need to know the port before the server starts)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


__all__ = ["DaemonServer", "ServerThread", "free_port", "make_server", "serve"]
