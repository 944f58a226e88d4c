"""Errors of a collection run, by phase: starting the workers, resuming a dataset. Scene-level problems are not errors of
the run: a scene that cannot be collected is recorded as failed and the run goes on."""

from __future__ import annotations

from hal.errors import ConfigError, VtgraspError


class CollectError(VtgraspError):
    """A collection run could not go on."""


class WorkerStartError(CollectError):
    """No worker could start (the simulator or its renderer is unusable on this machine): the run stops."""

    def __init__(self, message: str) -> None:
        super().__init__(message, hint="run `vtgrasp doctor` (SAPIEN and its Vulkan device) and try --workers 0 to see the error")


class ResumeError(ConfigError):
    """The output directory holds a different collection (or none) than the one asked to resume or start."""


__all__ = ["CollectError", "ResumeError", "WorkerStartError"]
