"""The daemon as two processes: the API process (uvicorn) and the worker process (the service: devices, model, log).

Why: one Python process shares one interpreter lock. Some device calls hold it for a long time inside C code (a SAPIEN
render on the CPU holds it for about 100 ms per frame; a vendor SDK call may too), and while it is held no request can be
answered. With the service in a process of its own, the API process only relays: ``GET /status`` and ``GET /health`` are
answered from the last snapshot the worker pushed (every ``SNAPSHOT_PERIOD_S``, and at once on every change), so they stay
fast whatever the devices do; ``age_s`` in the status says how old the snapshot is. Every other call is a request to the
worker over a pipe and answers as the in-process service would, errors included.

Calls carry an id and their replies the same id: a thread of the API process hands each reply to the call waiting for it,
and a reply nobody waits for any more (its call gave up after ``api.worker_call_timeout_s`` with 504) is dropped, so a slow
call can never hand its answer to a later one. In the worker, quick calls are answered by the command loop at once and a
model swap runs on a thread of its own (one at a time), so abort, status and the job calls never queue behind a slow load.

Lifecycle: :class:`RemoteService` starts the worker (``spawn``) and waits for it to open the model: a missing or invalid
model raises ConfigError in the API process before it serves anything. ``begin_shutdown`` / ``shutdown`` are relayed; the
worker then stops the job safely, closes the devices and the log and exits. If the API process dies (even SIGKILL), the
worker sees its pipe close and shuts down the same way. The worker ignores SIGINT (a Ctrl-C reaches the whole process
group; the API process handles it) and treats SIGTERM as a shutdown request (systemd may signal the whole group). A
shutdown cancels a model load in flight (onnxruntime stops the warm-up inference), and the worker leaves with ``os._exit``
once its devices and log are closed, so no thread still inside native code can abort the process on its way out.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import queue
import signal
import threading
import time
from typing import Any

from hal.errors import ConfigError, VtgraspError
from runtime.daemon.config import DaemonConfig
from runtime.daemon.errors import ERRORS, NotReady, RemoteError, ServiceError, WorkerTimeout
from runtime.daemon.service import DaemonService

log = logging.getLogger(__name__)

SNAPSHOT_PERIOD_S = 0.05
START_TIMEOUT_S = 120.0  # opening and warming up the model (the devices connect after, in the worker's own thread)
SLOW_CALLS = ("swap_model",)  # run off the command loop (a model load and its warm-up may take long)
CALLS = ("submit", "job_info", "job_list", "abort_job", "model_info", "swap_model", "rollback_model", "metrics_text",
         "begin_shutdown", "shutdown", "attempt_views")


# --------------------------------------------------------------------------------------------------------------------- worker


def _snapshot(service: DaemonService) -> dict[str, Any]:
    with service._lock:  # the current job, read consistently with the status
        cur = service._current
    return {"status": service.status(), "health": service.health_report(), "current": None if cur is None else cur.to_dict(),
            "stopping": service.stopping, "t": time.monotonic()}


def _publisher(service: DaemonService, conn: multiprocessing.connection.Connection, stop: threading.Event) -> None:
    last: Any = None
    next_full = 0.0
    while not stop.is_set():
        snap = _snapshot(service)
        key = (snap["status"]["state"], snap["status"]["reason"], snap["health"]["level"], snap["current"])
        now = time.monotonic()
        if key != last or now >= next_full:  # on every change at once, else at a steady rate so age_s stays honest
            try:
                conn.send(snap)
            except (OSError, EOFError, BrokenPipeError):
                return
            last, next_full = key, now + SNAPSHOT_PERIOD_S
        stop.wait(0.01)


def worker_main(config: DaemonConfig, commands: multiprocessing.connection.Connection,
                updates: multiprocessing.connection.Connection, log_level: int) -> None:
    """The worker process: the service, answering the API process's requests until shutdown or until the pipe closes."""
    logging.basicConfig(level=log_level, format="%(asctime)s %(levelname)s %(name)s [worker]: %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if config.api.worker_nice:
        os.nice(config.api.worker_nice)  # before any thread starts: the device, render and reader threads inherit it
    try:
        service = DaemonService(config)
    except (VtgraspError, OSError, ValueError) as exc:
        commands.send(("error", type(exc).__name__, getattr(exc, "field", None), str(exc)))
        return
    signal.signal(signal.SIGTERM, lambda sig, frame: service.begin_shutdown())
    service.start()
    commands.send(("started", service.model.version))
    stop = threading.Event()
    pub = threading.Thread(target=_publisher, args=(service, updates, stop), name="vtgrasp-publisher", daemon=True)
    pub.start()
    send_lock = threading.Lock()  # replies come from the command loop and from the slow-call thread

    def reply(message: tuple[Any, ...]) -> None:
        with send_lock:
            try:
                commands.send(message)
            except (OSError, EOFError, BrokenPipeError):
                pass  # the API process is gone; the command loop sees it and shuts down

    def answer(call_id: int, method: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        try:
            result = getattr(service, method)(*args, **kwargs)
        except ServiceError as exc:
            reply(("err", call_id, type(exc).__name__, exc.message))
        except Exception as exc:  # reported to the API process as a 500, never a dead worker; logged here
            log.exception("call %s failed", method)
            reply(("err", call_id, "RemoteError", f"{type(exc).__name__}: {exc}"))
        else:
            reply(("ok", call_id, result))

    slow: queue.Queue[tuple[int, str, tuple[Any, ...], dict[str, Any]] | None] = queue.Queue()

    def slow_calls() -> None:
        while (item := slow.get()) is not None:
            answer(*item)

    slow_thread = threading.Thread(target=slow_calls, name="vtgrasp-slow-calls", daemon=True)
    slow_thread.start()
    try:
        while True:
            try:
                call_id, method, args, kwargs = commands.recv()
            except (EOFError, OSError):
                log.warning("the API process is gone: shutting down")
                break
            if method not in CALLS:
                reply(("err", call_id, "RemoteError", f"unknown call {method!r}"))
            elif method in SLOW_CALLS:
                slow.put((call_id, method, args, kwargs))
            else:
                answer(call_id, method, args, kwargs)
            if method == "shutdown":
                break
    finally:
        service.shutdown()  # cancels a model load in flight (begin_shutdown), stops the job, closes devices and log
        slow.put(None)
        slow_thread.join(timeout=2.0)
        stop.set()
        pub.join(timeout=1.0)
        for c in (commands, updates):
            c.close()
        logging.shutdown()
    # Everything that must persist is closed. A normal interpreter exit would run native static destructors while a
    # daemon thread may still be inside onnxruntime or the renderer ("terminate called"): leave at once instead.
    os._exit(0)


# --------------------------------------------------------------------------------------------------------------------- API side


class _Pending:
    """A call waiting for its reply."""

    def __init__(self) -> None:
        self.call_id = 0
        self.done = threading.Event()
        self.reply: tuple[Any, ...] | None = None


class RemoteService:
    """The service in a worker process, with the interface :func:`runtime.daemon.app.create_app` uses."""

    def __init__(self, config: DaemonConfig, *, log_level: int = logging.INFO) -> None:
        from runtime.daemon.model import check_model_file

        check_model_file(config.model.path)  # the common mistake, reported before a process is spawned
        self.config = config
        ctx = multiprocessing.get_context("spawn")
        cmd_parent, cmd_child = ctx.Pipe(duplex=True)
        upd_parent, upd_child = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=worker_main, args=(config, cmd_child, upd_child, log_level), name="vtgrasp-worker",
                                 daemon=False)
        self._proc.start()
        cmd_child.close()
        upd_child.close()
        self._cmd = cmd_parent
        self._upd = upd_parent
        self.call_timeout_s = float(config.api.worker_call_timeout_s)
        self._send_lock = threading.Lock()  # one writer on the pipe at a time; nobody holds it while waiting for a reply
        self._calls_lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}  # call id -> the call waiting for its reply
        self._unawaited: set[int] = set()  # calls sent without waiting (begin_shutdown): their replies are dropped quietly
        self._next_id = 0
        self._snap: dict[str, Any] | None = None
        self._snap_cond = threading.Condition()
        self._closed = False
        if not self._cmd.poll(START_TIMEOUT_S):
            self._proc.kill()
            raise ConfigError("model.path", f"the worker did not open the model within {START_TIMEOUT_S} s")
        try:
            first = self._cmd.recv()
        except EOFError:
            self._proc.join(5)
            raise ConfigError("daemon", f"the worker process exited at start (exit code {self._proc.exitcode})") from None
        if first[0] == "error":
            _, kind, field, message = first
            self._proc.join(10)
            prefix = f"config field '{field}': "
            raise ConfigError(field or "daemon", message[len(prefix):] if message.startswith(prefix) else f"{kind}: {message}")
        self.model_version = first[1]
        self._receiver = threading.Thread(target=self._receive, name="vtgrasp-snapshots", daemon=True)
        self._receiver.start()
        self._replies = threading.Thread(target=self._receive_replies, name="vtgrasp-replies", daemon=True)
        self._replies.start()

    def __str__(self) -> str:
        return f"RemoteService(pid {self._proc.pid})"

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def _receive(self) -> None:
        while True:
            try:
                snap = self._upd.recv()
            except (EOFError, OSError, TypeError):
                return
            with self._snap_cond:
                self._snap = snap
                self._snap_cond.notify_all()

    def _receive_replies(self) -> None:
        """Hand each reply to the call waiting for it (by id); drop the replies of calls that gave up."""
        while True:
            try:
                reply = self._cmd.recv()
            except (EOFError, OSError, TypeError):  # TypeError: closed by shutdown() while a worker still answered
                break
            with self._calls_lock:
                pending = self._pending.pop(reply[1], None)
                unawaited = reply[1] in self._unawaited
                self._unawaited.discard(reply[1])
            if pending is None:
                if not unawaited:
                    log.warning("dropped a late reply of the worker (call %s: its caller gave up)", reply[1])
                continue
            pending.reply = reply
            pending.done.set()
        with self._calls_lock:  # the worker is gone: every waiting call ends now, not at its timeout
            self._closed = True
            waiting, self._pending = list(self._pending.values()), {}
        for pending in waiting:
            pending.done.set()

    def _snapshot(self, timeout_s: float = 10.0) -> dict[str, Any]:
        with self._snap_cond:
            if self._snap is None:
                self._snap_cond.wait(timeout_s)
            if self._snap is None:
                raise RemoteError("the worker has sent no status yet")
            return self._snap

    def _send(self, method: str, args: tuple[Any, ...], kwargs: dict[str, Any], *, wait: bool) -> _Pending | None:
        pending = _Pending() if wait else None
        with self._calls_lock:
            if self._closed:
                raise NotReady("the daemon is shutting down")
            self._next_id += 1
            call_id = self._next_id
            if pending is not None:
                self._pending[call_id] = pending
            else:
                self._unawaited.add(call_id)
        try:
            with self._send_lock:
                self._cmd.send((call_id, method, args, kwargs))
        except (EOFError, OSError, BrokenPipeError) as exc:
            with self._calls_lock:
                self._closed = True
                self._pending.pop(call_id, None)
            raise NotReady(f"the worker process is gone ({exc or 'pipe closed'})") from exc
        if pending is not None:
            pending.call_id = call_id
        return pending

    def _call(self, method: str, *args: Any, timeout_s: float | None = None, **kwargs: Any) -> Any:
        timeout = self.call_timeout_s if timeout_s is None else timeout_s
        pending = self._send(method, args, kwargs, wait=True)
        assert pending is not None
        if not pending.done.wait(timeout):
            with self._calls_lock:
                self._pending.pop(pending.call_id, None)
            if not pending.done.is_set():  # (the reply may have come in between: then it is used)
                raise WorkerTimeout(f"the worker did not answer {method} within {timeout:g} s "
                                    f"(api.worker_call_timeout_s); it may still finish: check GET /model or /grasps")
        reply = pending.reply
        if reply is None:
            raise NotReady("the worker process is gone (pipe closed)")
        if reply[0] == "ok":
            return reply[2]
        raise ERRORS.get(reply[2], RemoteError)(reply[3])

    # --- the API's interface -------------------------------------------------------------------------------------------

    def start(self) -> RemoteService:
        return self  # the worker starts its service at spawn

    @property
    def stopping(self) -> bool:
        return self._closed or bool(self._snap is not None and self._snap["stopping"])

    def wait_ready(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            snap = self._snap
            if snap is not None and snap["status"]["state"] not in ("starting",):
                return True
            time.sleep(0.05)
        return False

    def status(self) -> dict[str, Any]:
        snap = self._snapshot()
        out = {**snap["status"], "age_s": round(max(0.0, time.monotonic() - snap["t"]), 4)}
        if not self._proc.is_alive():  # the last snapshot of a worker that is gone must not read as a live state
            out.update(state="stopped", reason=f"the worker process exited (exit code {self._proc.exitcode})")
        return out

    def health_report(self) -> dict[str, Any]:
        return dict(self._snapshot()["health"])

    def submit(self, kind: str, **fields: Any) -> dict[str, Any]:
        return dict(self._call("submit", kind, **fields))

    def job_info(self, job_id: str) -> dict[str, Any]:
        cur = self._snapshot()["current"]
        if cur is not None and cur["id"] == job_id and cur["state"] != "done":
            return dict(cur)  # the job in flight: from the snapshot, no round trip while it runs
        return dict(self._call("job_info", job_id))

    def job_list(self, limit: int = 20) -> list[dict[str, Any]]:
        return list(self._call("job_list", limit))

    def abort_job(self) -> dict[str, Any] | None:
        out = self._call("abort_job")
        return None if out is None else dict(out)

    def model_info(self) -> dict[str, Any]:
        return dict(self._call("model_info"))

    def swap_model(self, path: str) -> dict[str, Any]:
        return dict(self._call("swap_model", path))

    def rollback_model(self) -> dict[str, Any]:
        return dict(self._call("rollback_model"))

    def metrics_text(self) -> bytes:
        return bytes(self._call("metrics_text"))

    def attempt_views(self, limit: int = 8, pictures: bool = False) -> list[dict[str, Any]]:
        return list(self._call("attempt_views", limit, pictures=pictures))  # the live page caches the pictures it got

    @property
    def metrics_content_type(self) -> str:
        from runtime.daemon.metrics import DaemonMetrics

        return DaemonMetrics.content_type

    def begin_shutdown(self) -> None:
        """Tell the worker, without waiting for its answer (this runs in the signal handler, on the event loop)."""
        try:
            self._send("begin_shutdown", (), {}, wait=False)
        except NotReady as exc:
            log.warning("could not relay the shutdown to the worker: %s", exc)

    def shutdown(self, *, timeout_s: float = 8.0) -> bool:
        """Stop the worker safely (its job aborted at a safe point, devices and log closed) and wait for it to exit."""
        if not self._closed:
            try:
                self._call("shutdown", timeout_s=timeout_s)
            except (NotReady, RemoteError) as exc:
                log.warning("shutdown of the worker: %s", exc)
            with self._calls_lock:
                self._closed = True
        self._proc.join(timeout=timeout_s)
        finished = not self._proc.is_alive()
        if not finished:
            log.error("the worker did not exit within %.1f s: terminating it", timeout_s)
            self._proc.terminate()
            self._proc.join(2.0)
        for c in (self._cmd, self._upd):
            c.close()
        return finished


__all__ = ["RemoteError", "RemoteService", "WorkerTimeout", "worker_main"]
