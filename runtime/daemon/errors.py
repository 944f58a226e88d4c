"""The refusals of the daemon's service, each with the HTTP status the API answers (the app maps them once, by
``http_status``; the worker process sends them by class name, :data:`ERRORS`), and :func:`for_log`."""

from __future__ import annotations

import json


class ServiceError(Exception):
    """A request the service refuses; ``http_status`` is what the API answers."""

    http_status = 400

    def __init__(self, message: str) -> None:
        self.message = message
        super().__init__(message)


class InvalidRequest(ServiceError):
    """A request the schema lets through but the service cannot do (a seed for a robot, an unknown task)."""

    http_status = 422


class Busy(ServiceError):
    http_status = 409


class NotReady(ServiceError):
    http_status = 503
    retry_after_s: int | None = None  # sent as Retry-After: how long a client should wait before asking again


class Starting(NotReady):
    """The daemon is still starting (its devices connect, the simulator compiles its shaders): ask again shortly."""

    retry_after_s = 2


class UnknownJob(ServiceError):
    http_status = 404


class ModelRejected(ServiceError):
    http_status = 422


class ModelNotFound(ModelRejected):
    http_status = 404


class Forbidden(ModelRejected):
    http_status = 403


class RemoteError(ServiceError):
    """The worker process failed a request in an unexpected way (a bug)."""

    http_status = 500


class WorkerTimeout(RemoteError):
    """The worker process did not answer a call in time (its late answer, if any, is dropped)."""

    http_status = 504


ERRORS: dict[str, type[ServiceError]] = {c.__name__: c for c in (ServiceError, InvalidRequest, Busy, NotReady, Starting, UnknownJob,
                                                                  ModelRejected, ModelNotFound, Forbidden, RemoteError,
                                                                  WorkerTimeout)}


def for_log(value: object) -> str:
    """``value`` as one printable ASCII line: what a caller sent (a path with a newline) cannot forge a log line."""
    return json.dumps(str(value), ensure_ascii=True)[1:-1]


__all__ = ["ERRORS", "Busy", "Forbidden", "InvalidRequest", "ModelNotFound", "ModelRejected", "NotReady", "RemoteError", "Starting",
           "ServiceError", "UnknownJob", "WorkerTimeout", "for_log"]
