"""What the driver asks of whatever runs the scenes: local worker processes, Ray tasks, or the calling process itself.

A backend takes :class:`~runtime.collect.scene.SceneTask` values and reports, for each, one :class:`SceneEvent`: ``done``
(the scene was written, complete or recorded as failed by the procedure itself) or ``lost`` (its worker crashed, hung
or was stopped: nothing of the scene was kept, the driver retries it or records it as failed). Backends own their
workers' lifecycles and deadlines; the driver owns the queue, the retries, the progress and the final dataset.
"""

from __future__ import annotations

import abc
import logging
import time
from dataclasses import dataclass

from policy.dataset import DatasetWriter
from runtime.collect.config import CollectConfig
from runtime.collect.scene import SceneCollector, SceneSummary, SceneTask, collect_and_write

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SceneEvent:
    kind: str  # "done" or "lost"
    task: SceneTask
    summary: SceneSummary | None = None  # with "done"
    reason: str = ""  # with "lost": why (crash, hang, stop)


class Backend(abc.ABC):
    """Runs scenes; see the module doc."""

    name: str = ""

    @abc.abstractmethod
    def start(self) -> None:
        """Start the workers (may return before they are ready)."""

    @abc.abstractmethod
    def free_slots(self) -> int:
        """How many more scenes it accepts now."""

    @abc.abstractmethod
    def submit(self, tasks: list[SceneTask]) -> None:
        """Start these scenes (at most ``free_slots()`` of them)."""

    @abc.abstractmethod
    def poll(self, timeout_s: float) -> list[SceneEvent]:
        """Events since the last poll, waiting up to ``timeout_s`` for the first one. Detects crashed and hung workers."""

    @abc.abstractmethod
    def in_flight(self) -> int:
        """Scenes submitted and not yet reported."""

    def workers_ready(self) -> int:
        return 0

    def maintain(self, *, pending: int) -> None:  # noqa: B027 - optional hook
        """Called every loop with the number of queued scenes (restart lost workers while there is work)."""

    @abc.abstractmethod
    def stop(self, *, grace_s: float) -> list[SceneEvent]:
        """Take no more work; let in-flight scenes finish for up to ``grace_s``, then end them (``lost``, "stopped")."""

    @abc.abstractmethod
    def kill(self) -> list[SceneEvent]:
        """End every worker now; in-flight scenes are ``lost``."""

    def finish(self, writer: DatasetWriter) -> dict[str, object]:
        """After the workers are gone: bring what they wrote into ``writer``'s dataset. Returns a JSON-safe report."""
        return {}

    def warm_up_s(self) -> list[float]:
        return []


class InlineBackend(Backend):
    """Scenes run in the calling process, one per poll, written straight into the destination dataset.

    For debugging, tests and one-off small runs: a crash takes the run with it and a hang is not detected. A second Ctrl-C
    interrupts the scene in progress; the scene's transaction rolls back, so nothing partial is kept."""

    name = "inline"

    def __init__(self, config: CollectConfig, writer: DatasetWriter, *, collector: SceneCollector | None = None) -> None:
        self.config = config
        self.writer = writer
        self.collector = collector
        self._own = collector is None
        self._queue: list[SceneTask] = []
        self._warm: list[float] = []

    def start(self) -> None:
        if self.collector is None:
            self.collector = SceneCollector(self.config, name="inline")
        self.collector.reconfigure(self.config)
        if self.collector.warm_s is None:
            self._warm.append(self.collector.warm_up())

    def free_slots(self) -> int:
        return 0 if self._queue else 1

    def submit(self, tasks: list[SceneTask]) -> None:
        self._queue.extend(tasks)

    def in_flight(self) -> int:
        return len(self._queue)

    def workers_ready(self) -> int:
        return 0 if self.collector is None else 1

    def poll(self, timeout_s: float) -> list[SceneEvent]:
        if not self._queue:
            time.sleep(min(timeout_s, 0.05))
            return []
        assert self.collector is not None
        task = self._queue[0]
        summary = collect_and_write(self.collector, self.writer, task)
        self._queue.pop(0)
        return [SceneEvent("done", task, summary=summary)]

    def stop(self, *, grace_s: float) -> list[SceneEvent]:
        lost = [SceneEvent("lost", t, reason="stopped") for t in self._queue]
        self._queue = []
        return lost

    def kill(self) -> list[SceneEvent]:
        return self.stop(grace_s=0.0)

    def finish(self, writer: DatasetWriter) -> dict[str, object]:
        if self._own and self.collector is not None:
            self.collector.close()
            self.collector = None
        return {}

    def warm_up_s(self) -> list[float]:
        return list(self._warm)


__all__ = ["Backend", "InlineBackend", "SceneEvent"]
