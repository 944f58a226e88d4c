"""`vtgrasp grasp --task T [--url URL] [--token T]` and `vtgrasp status [--url URL]`: clients of the daemon's HTTP API.

``grasp`` starts a grasp, waits for its result and prints one JSON object (the job: ``outcome`` "success", "failure",
"aborted" or "error", ``attempts``, ``task``, ...). A refused request (busy, fault, wrong token) or an unreachable daemon
prints the same shape with outcome "error", the reason and the HTTP status. Exit code: 0 success, 1 failure or aborted,
2 refused or unreachable, 3 error (a device or the model failed).

A daemon that is still starting is waited for, up to ``--wait-ready-s`` (default 300 s: a sim daemon's start, shader
compile included, on a loaded two-core machine): a port not open yet (connection refused) and a 503 while the daemon's
state is "starting" are retried, after the answer's ``Retry-After`` when it has one, and the client says on stderr what it
waits for. A fault or a shutdown is not waited for: it is refused at once.

``status`` prints the daemon's status as one JSON object (exit 0), or ``{"state": "unreachable", ...}`` (exit 2).
URL and token default to $VTGRASP_URL (else http://127.0.0.1:8080) and $VTGRASP_TOKEN.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from hal.errors import ConfigError
from hal.tasks import TASKS

DEFAULT_URL = "http://127.0.0.1:8080"
DEFAULT_WAIT_READY_S = 300.0
RETRY_S = 0.5  # between tries when the daemon gives no Retry-After
MAX_RETRY_AFTER_S = 10.0  # a longer Retry-After is capped: the start may finish sooner


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", default=os.environ.get("VTGRASP_URL", DEFAULT_URL), help="daemon URL (default $VTGRASP_URL)")
    p.add_argument("--token", default=os.environ.get("VTGRASP_TOKEN"),
                   help="bearer token (default $VTGRASP_TOKEN; a --token value is visible to every user in `ps`)")
    p.add_argument("--token-file", default=None, help="read the bearer token from this file instead of --token")
    p.add_argument("--request-timeout-s", type=float, default=10.0, help="timeout of each HTTP request")


def register(sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser("grasp", help="ask the daemon for a grasp and wait for the result (prints JSON)")
    g.add_argument("--task", required=True, choices=TASKS)
    g.add_argument("--seed", type=int, default=None, help="sim daemons: the scene's seed")
    g.add_argument("--max-attempts", type=int, default=None, help="closed grasps to try (default: the daemon's)")
    g.add_argument("--timeout-s", type=float, default=300.0, help="give up waiting for the result after this long")
    g.add_argument("--wait-ready-s", type=float, default=DEFAULT_WAIT_READY_S,
                   help=f"wait this long for a daemon that is still starting (port not open, 503 starting; default "
                        f"{DEFAULT_WAIT_READY_S:.0f} s, 0: do not wait)")
    _common(g)
    g.set_defaults(func=grasp)
    s = sub.add_parser("status", help="the daemon's status (prints JSON)")
    _common(s)
    s.set_defaults(func=status)


def _headers(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def _token(args: argparse.Namespace) -> str | None:
    """--token-file wins over --token / $VTGRASP_TOKEN; an unreadable file is a ConfigError (exit 2)."""
    path = getattr(args, "token_file", None)
    if path is None:
        return args.token
    try:
        return Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("--token-file", f"cannot read {path}: {exc}") from exc


def _detail(resp: Any) -> str:
    try:
        return str(resp.json().get("detail", resp.text))
    except ValueError:
        return str(resp.text)


def grasp(args: argparse.Namespace) -> int:
    import httpx

    body: dict[str, Any] = {"task": args.task}
    if args.seed is not None:
        body["seed"] = args.seed
    if args.max_attempts is not None:
        body["max_attempts"] = args.max_attempts
    base = args.url.rstrip("/")

    def refused(reason: str, http_status: int | None) -> int:
        print(json.dumps({"outcome": "error", "task": args.task, "attempts": [], "reason": reason, "http_status": http_status,
                          "url": base}))
        return 2

    try:
        with httpx.Client(headers=_headers(_token(args)), timeout=args.request_timeout_s) as client:
            r = _post_when_ready(client, f"{base}/grasps", body, base=base, wait_s=max(0.0, args.wait_ready_s))
            if isinstance(r, str):
                return refused(r, None)
            if r.status_code != 202:
                return refused(_detail(r), r.status_code)
            job = r.json()
            deadline = time.monotonic() + args.timeout_s
            while job["state"] != "done":
                left = deadline - time.monotonic()
                if left <= 0:
                    return refused(f"no result within {args.timeout_s} s (job {job['id']} still {job['state']})", None)
                wait = min(10.0, left)
                r = client.get(f"{base}/grasps/{job['id']}", params={"wait_s": wait}, timeout=wait + args.request_timeout_s)
                if r.status_code != 200:
                    return refused(_detail(r), r.status_code)
                job = r.json()
                if job["state"] != "done" and r.status_code == 200 and _stopping(client, base):
                    return refused("the daemon is shutting down", 503)
    except httpx.HTTPError as exc:
        return refused(f"cannot reach the daemon at {base}: {exc}", None)
    print(json.dumps(job))
    return {"success": 0, "failure": 1, "aborted": 1}.get(job.get("outcome") or "error", 3)


def _retry_after_s(resp: Any) -> float:
    """The answer's Retry-After in seconds (the delay form; an HTTP date or nothing: the default pause)."""
    try:
        return min(MAX_RETRY_AFTER_S, max(0.1, float(resp.headers.get("retry-after", ""))))
    except ValueError:
        return RETRY_S


def _post_when_ready(client: Any, url: str, body: dict[str, Any], *, base: str, wait_s: float) -> Any:
    """POST ``body`` once the daemon has started, waiting for up to ``wait_s``. Returns the response, or why it gave up.

    Readiness is asked of ``GET /status`` (idempotent, so a try that times out can be repeated): while it is refused (the
    port is not open yet), times out (a starting worker can hold the interpreter for seconds) or says "starting", the
    client waits. The POST itself is sent once per start-up wait; a 503 from it while the daemon still starts waits again."""
    import httpx

    deadline = time.monotonic() + wait_s
    said: set[str] = set()

    def wait(why: str, pause_s: float) -> bool:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        if why not in said:  # once per reason: a log stays readable
            said.add(why)
            print(f"waiting for the daemon at {base}: {why} (up to {left:.0f} s more, --wait-ready-s)", file=sys.stderr,
                  flush=True)
        time.sleep(min(pause_s, left))
        return True

    def gave_up(why: str) -> str:
        return f"{why} (waited {wait_s:.0f} s for it to start, --wait-ready-s)" if wait_s else why

    while True:
        try:
            st = client.get(f"{base}/status")
        except httpx.ConnectError as exc:
            if wait("its port is not open yet (connection refused): starting?", RETRY_S):
                continue
            return gave_up(f"cannot reach the daemon at {base}: {exc}")
        except httpx.TimeoutException as exc:
            if wait("it does not answer yet (busy starting?)", RETRY_S):
                continue
            return gave_up(f"the daemon at {base} does not answer: {exc}")
        if st.status_code == 200 and _state(st) == "starting":
            if wait("it is starting (its devices connect, the simulator compiles its shaders)", _retry_after_s(st)):
                continue
            return gave_up(f"the daemon at {base} is still starting")
        r = client.post(url, json=body)
        if r.status_code == 503 and "starting" in _detail(r):
            if wait(f"it is starting ({_detail(r)})", _retry_after_s(r)):
                continue
            return gave_up(f"the daemon at {base} is still starting: {_detail(r)}")
        if said:
            print(f"the daemon at {base} is ready", file=sys.stderr, flush=True)
        return r


def _state(resp: Any) -> str | None:
    try:
        return str(resp.json().get("state"))
    except (ValueError, AttributeError):
        return None


def _stopping(client: Any, base: str) -> bool:
    r = client.get(f"{base}/status")
    return r.status_code == 200 and r.json().get("state") in ("stopping", "stopped")


def status(args: argparse.Namespace) -> int:
    import httpx

    base = args.url.rstrip("/")
    try:
        r = httpx.get(f"{base}/status", headers=_headers(_token(args)), timeout=args.request_timeout_s)
    except httpx.HTTPError as exc:
        print(json.dumps({"state": "unreachable", "reason": f"cannot reach the daemon at {base}: {exc}", "url": base}))
        return 2
    if r.status_code != 200:
        print(json.dumps({"state": "unreachable", "reason": _detail(r), "http_status": r.status_code, "url": base}))
        return 2
    print(json.dumps(r.json()))
    return 0
