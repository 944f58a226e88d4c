"""The daemon's HTTP API (FastAPI; the OpenAPI schema is at ``/openapi.json``, the docs at ``/docs``).

    GET  /status                 state (starting, ready, busy, degraded, fault, stopping), its reason, the job in flight
    GET  /health                 every device: level, reason, staleness, fault code; tactile frames dropped
    POST /grasps                 {"task": "pour", "seed": 3, "max_attempts": 3} -> 202 the job; 409 busy or holding; 503 fault
    GET  /grasps                 the recent jobs, newest first
    GET  /grasps/{id}?wait_s=10  one job; waits up to wait_s for it to finish
    POST /abort                  stop the job in flight at its next safe point
    POST /release                open the fingers (the held object is put down or taken): 202 the job
    POST /recover                reconnect faulted devices; reset and re-activate a gripper after a major fault: 202
    GET  /model                  the model: path, sha256, metadata summary, encoder config, threshold
    PUT  /model                  {"path": "..."}: load, validate, swap for the next grasp; a bad model is refused (422),
                                 a missing file is 404, a file outside api.model_dir 403; the current model stays
    POST /model/rollback         back to the model before the last swap (404 when there is none); a swapped-in model whose
                                 inference fails mid-grasp is replaced by it automatically
    GET  /metrics                Prometheus text format
    GET  /                       the live page (runtime.daemon.live): devices, the job, recent attempts with pictures

With a token configured (always when bound off loopback), every request needs ``Authorization: Bearer <token>``, the
schema and the docs included; without it the answer is 401, before the body is read. Without a token only loopback Host
names are answered, and a browser's cross-origin state-changing request is refused (403); bodies above
``api.max_body_bytes`` get 413; request fields have strict types (``"3"`` is no integer). See runtime.daemon.guard.
Refusals carry ``{"detail": "<why>"}``.
"""

from __future__ import annotations

import asyncio
import hmac
import math
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any, Literal, Protocol

from fastapi import Depends, FastAPI, HTTPException, Path, Query, Request, Response
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from runtime.daemon.errors import ServiceError
from runtime.daemon.guard import RequestGuard
from runtime.daemon.live import create_live_router

TaskName = Literal["carry", "pour", "handover", "open"]
API_VERSION = "1"


def _json_integer(value: Any) -> Any:
    """A JSON integer only: ``"3"`` and ``true`` are refused (lax parsing would read them as 3 and 1 silently); ``3.0``
    is an integer in JSON Schema and stays accepted, ``3.5`` is refused by the int type."""
    if isinstance(value, bool | str | bytes):
        raise ValueError(f"must be a JSON integer, got {type(value).__name__} {value!r}")
    return value


JSON_INTEGER = BeforeValidator(_json_integer)  # after the constraints in Annotated[...], or the schema loses them


class GraspRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    task: TaskName = Field(description="what the object is grasped for; decides the task map and the task-success check")
    seed: Annotated[int, Field(ge=0, le=2**31 - 1), JSON_INTEGER] | None = Field(
        default=None, description="sim only: the scene's seed (default: the next one)")
    max_attempts: Annotated[int, Field(ge=1, le=20), JSON_INTEGER] | None = Field(
        default=None, description="closed grasps to try (default: the config's)")


class ModelSwapRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # a path is a string: 5 is refused, not read as "5"
    path: str = Field(min_length=1, max_length=4096, description="an exported vtgrasp ONNX model file on the robot computer")


class ErrorView(BaseModel):
    # why the request was refused: a sentence, or (422 from request validation) FastAPI's list of field errors
    detail: str | list[dict[str, Any]]


class JobView(BaseModel):
    id: str
    kind: Literal["grasp", "release", "recover"]
    state: Literal["queued", "running", "done"]
    task: str | None
    seed: int | None
    outcome: Literal["success", "failure", "aborted", "error"] | None
    reason: str | None
    attempts: list[dict[str, Any]]
    logged_attempt_ids: list[int]
    observation_id: int | None
    committed: bool | None
    holding: bool | None
    oracle_success: bool | None
    task_success: bool | None
    n_candidates: int | None
    timings_s: dict[str, float]
    abort_requested: bool
    created_wall_s: float
    started_wall_s: float | None
    finished_wall_s: float | None


class AbortView(BaseModel):
    aborting: bool
    job: JobView | None


class StatusView(BaseModel):
    state: Literal["starting", "ready", "busy", "degraded", "fault", "stopping", "stopped"]
    reason: str | None
    health: Literal["ok", "degraded", "fault"]
    health_reasons: list[str]
    job: dict[str, Any] | None
    holding: bool | None
    mode: Literal["sim", "robot", "mixed"]
    model: str
    strategy: str
    jobs: int
    session: str
    uptime_s: float
    start_error: str | None
    age_s: float = 0.0  # how old this status is: 0 in one process; the worker's last snapshot when split (remote)
    pid: int | None = None  # the process that owns the devices (the worker process when split)
    model_loading: str | None = None  # the model file a PUT /model is loading and warming up right now, if any


class HealthView(BaseModel):
    level: Literal["ok", "degraded", "fault"]
    reasons: list[str]
    devices: dict[str, dict[str, Any]]
    tactile_dropped_fraction: float


class ModelView(BaseModel):
    path: str
    sha256: str
    version: str
    loaded_wall_s: float
    format_version: int | None
    created_utc: str | None
    threshold: float
    has_task_head: bool
    input_shape: list[int]
    channel_names: list[str]
    encoder_config: dict[str, Any]
    training: dict[str, Any]
    lineage: list[dict[str, Any]]
    fallback: dict[str, str] | None = None  # the model before the last swap (POST /model/rollback returns to it)


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    texts = {400: "malformed request (an invalid Content-Length)", 401: "missing or wrong bearer token",
             403: "a foreign Host (no token) or a cross-origin request; PUT /model: the model is outside api.model_dir",
             404: "no such job or model file", 409: "busy (one job at a time) or holding an object",
             413: "request body above api.max_body_bytes", 422: "invalid request, or the model was refused",
             503: "starting, shutting down, or a device fault",
             504: "the worker process did not answer within api.worker_call_timeout_s (a slow model load goes on)"}
    # every call may meet a malformed or refused request, a daemon shutting down, or (split) a worker not answering
    return {c: {"model": ErrorView, "description": texts[c]} for c in sorted({400, 403, 413, 503, 504, *codes})}


def _json_safe(value: Any) -> Any:
    """``value`` with what JSON cannot carry replaced (NaN -> "nan", a lone surrogate escaped): a refusal that quotes
    the rejected input must never fail to serialise (that was a 500)."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            return value.encode("utf-8", "backslashreplace").decode("utf-8")
        return value
    if isinstance(value, dict):
        return {str(_json_safe(k)): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


class ServiceAPI(Protocol):
    """What the API needs of the service: :class:`~runtime.daemon.service.DaemonService` in this process, or
    :class:`~runtime.daemon.remote.RemoteService` in front of a worker process. Every value is plain JSON-safe data."""

    @property
    def config(self) -> Any: ...

    @property
    def stopping(self) -> bool: ...

    def start(self) -> Any: ...
    def shutdown(self, *, timeout_s: float = 8.0) -> bool: ...
    def status(self) -> dict[str, Any]: ...
    def health_report(self) -> dict[str, Any]: ...
    def submit(self, kind: str, **fields: Any) -> dict[str, Any]: ...
    def job_info(self, job_id: str) -> dict[str, Any]: ...
    def job_list(self, limit: int = 20) -> list[dict[str, Any]]: ...
    def abort_job(self) -> dict[str, Any] | None: ...
    def model_info(self) -> dict[str, Any]: ...
    def swap_model(self, path: str) -> dict[str, Any]: ...
    def rollback_model(self) -> dict[str, Any]: ...
    def metrics_text(self) -> bytes: ...

    @property
    def metrics_content_type(self) -> str: ...


def create_app(service: ServiceAPI, *, token: str | None = None, manage_service: bool = True) -> FastAPI:
    """The API in front of ``service``. With ``manage_service`` the app's lifespan starts and shuts the service down.
    Status and health are answered on the event loop (cheap reads); every other call runs in a worker thread, so a call
    that waits for the worker (a model load, a remote call) never holds up the status endpoint."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if manage_service:
            service.start()
        try:
            yield
        finally:
            if manage_service:
                await asyncio.to_thread(service.shutdown)

    bearer = HTTPBearer(auto_error=False, description="the daemon's token (api.token / --token)")

    def authorize(creds: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
        if token is None:
            return
        if creds is None or creds.scheme.lower() != "bearer" or not hmac.compare_digest(creds.credentials.encode(), token.encode()):
            raise HTTPException(status_code=401, detail="missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})

    # responses: what the guard and the relay may answer on any route, the included ones (the live page) too
    app = FastAPI(title="vtgrasp daemon", version=API_VERSION, lifespan=lifespan, dependencies=[Depends(authorize)],
                  responses=_errors(401),
                  description="Task-aware tactile-visual grasping on the robot: request grasps, watch devices, swap models.")
    app.state.service = service
    api = service.config.api
    # before routing, the docs and the schema: Host, Origin, the token, the body's size and its JSON (runtime.daemon.guard)
    app.add_middleware(RequestGuard, token=token, bind_host=api.host, allowed_hosts=api.allowed_hosts,
                       allowed_origins=api.allowed_origins, max_body_bytes=api.max_body_bytes)

    @app.exception_handler(ServiceError)  # every refusal of the service, mapped once by its http_status
    async def service_error(request: Request, exc: ServiceError) -> JSONResponse:
        retry = getattr(exc, "retry_after_s", None)
        headers = {"Retry-After": str(retry)} if retry is not None else None
        return JSONResponse(status_code=exc.http_status, content={"detail": exc.message}, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": _json_safe(jsonable_encoder(exc.errors()))})

    common = _errors(401)

    @app.get("/status", response_model=StatusView, responses=common, summary="daemon state")
    async def status() -> dict[str, Any]:
        return service.status()

    @app.get("/health", response_model=HealthView, responses=common, summary="device health")
    async def health() -> dict[str, Any]:
        return service.health_report()

    @app.post("/grasps", response_model=JobView, status_code=202, responses=_errors(401, 409, 422, 503),
              summary="start a grasp for a task")
    async def start_grasp(req: GraspRequest) -> dict[str, Any]:
        return await asyncio.to_thread(service.submit, "grasp", task=req.task, seed=req.seed, max_attempts=req.max_attempts)

    @app.get("/grasps", response_model=list[JobView], responses=common, summary="recent jobs, newest first")
    async def list_jobs(limit: int = Query(default=20, ge=1, le=200)) -> list[dict[str, Any]]:
        return await asyncio.to_thread(service.job_list, limit)

    @app.get("/grasps/{job_id}", response_model=JobView, responses=_errors(401, 404, 422), summary="one job (optionally wait)")
    async def get_job(
        job_id: str = Path(min_length=1, max_length=64),
        wait_s: float = Query(default=0.0, ge=0.0, le=service.config.api.max_wait_s,
                              description="wait up to this long for the job to finish"),
    ) -> dict[str, Any]:
        job = await asyncio.to_thread(service.job_info, job_id)
        deadline = time.monotonic() + wait_s
        while job["state"] != "done" and not service.stopping and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
            job = await asyncio.to_thread(service.job_info, job_id)
        return job

    @app.post("/abort", response_model=AbortView, responses=common, summary="abort the job in flight")
    async def abort() -> dict[str, Any]:
        job = await asyncio.to_thread(service.abort_job)
        return {"aborting": job is not None, "job": job}

    @app.post("/release", response_model=JobView, status_code=202, responses=_errors(401, 409, 503),
              summary="open the fingers (put down / hand over the held object)")
    async def release() -> dict[str, Any]:
        return await asyncio.to_thread(service.submit, "release")

    @app.post("/recover", response_model=JobView, status_code=202, responses=_errors(401, 409, 503),
              summary="reconnect faulted devices; reset a gripper after a major fault")
    async def recover() -> dict[str, Any]:
        return await asyncio.to_thread(service.submit, "recover")

    @app.get("/model", response_model=ModelView, responses=common, summary="the model in use")
    async def model() -> dict[str, Any]:
        return await asyncio.to_thread(service.model_info)

    @app.put("/model", response_model=ModelView, responses=_errors(401, 403, 404, 422),
             summary="load, validate and swap the model")
    async def swap_model(req: ModelSwapRequest) -> dict[str, Any]:
        return await asyncio.to_thread(service.swap_model, req.path)

    @app.post("/model/rollback", response_model=ModelView, responses=_errors(401, 404),
              summary="go back to the model in use before the last swap")
    async def rollback_model() -> dict[str, Any]:
        return await asyncio.to_thread(service.rollback_model)

    @app.get("/metrics", responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}, **common},
             response_class=Response, summary="Prometheus metrics")
    async def metrics() -> Response:
        return Response(content=await asyncio.to_thread(service.metrics_text), media_type=service.metrics_content_type)

    app.include_router(create_live_router(service), dependencies=[Depends(authorize)])  # the live page: the API's token rule
    return app


__all__ = ["create_app"]
