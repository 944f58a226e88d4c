"""The same scenes as Ray tasks on an existing Ray cluster: each task writes a shard, the driver merges it.

A task collects ``scenes_per_task`` scenes into a fresh shard in a temporary directory of the node it runs on (one
committed transaction per scene, exactly as a local worker writes), closes it and returns the shard's bytes with the scene
summaries through Ray's object store. The driver writes the bytes to ``<out>/shards/ray-<n>/``, merges that shard into
``<out>`` (atomically, without duplicates) and deletes it. Nothing assumes a filesystem shared between the nodes.

Ray worker processes live across tasks, so each keeps its simulator (and its compiled shaders) in a module-level cache and
pays the warm-up once. Ray's own task retries are off (``max_retries=0``): a task whose worker crashed comes back as an error,
one that runs past its deadline is cancelled (``ray.cancel(force=True)`` kills its worker); either way its scenes come
back to the driver as ``lost``, which retries them (as single-scene tasks) or records them as failed.

Every node needs vtgrasp with the ``sim`` and ``cluster`` extras installed (and a Vulkan device: lavapipe on CPU nodes).
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from hal.errors import BackendUnavailableError
from policy.dataset import DatasetWriter, WriterConfig, merge_into, shard_path
from policy.dataset.schema import DB_NAME, SHARDS_DIR
from runtime.collect.backend import Backend, SceneEvent
from runtime.collect.config import CollectConfig, PoolConfig, RayConfig
from runtime.collect.errors import CollectError
from runtime.collect.pool import remove_if_empty
from runtime.collect.scene import SceneCollector, SceneSummary, SceneTask, collect_and_write

log = logging.getLogger(__name__)

_COLLECTORS: dict[str, SceneCollector] = {}  # per Ray worker process: config JSON -> its warm simulator


def import_ray() -> ModuleType:
    try:
        import ray
    except ImportError as exc:
        raise BackendUnavailableError(f"Ray is not importable: {exc}", hint="pip install 'vtgrasp[cluster]'") from exc
    return ray


def collect_batch(config: dict[str, Any], tasks: list[SceneTask]) -> tuple[list[SceneSummary], bytes, float | None]:
    """Body of a Ray task: collect ``tasks`` into a new shard; returns (summaries, the shard's bytes, warm-up seconds paid)."""
    key = json.dumps(config, sort_keys=True)
    warm = None
    collector = _COLLECTORS.get(key)
    if collector is None:
        collector = SceneCollector(CollectConfig.from_dict(config), name=f"ray-{uuid.uuid4().hex[:6]}")
        warm = collector.warm_up()
        _COLLECTORS[key] = collector
    tmp = Path(tempfile.mkdtemp(prefix="vtgrasp-shard-"))
    try:
        with DatasetWriter(tmp, WriterConfig(durable=False)) as writer:
            summaries = [collect_and_write(collector, writer, t) for t in tasks]
        data = (tmp / DB_NAME).read_bytes()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summaries, data, warm


@dataclass
class _Flight:
    tasks: list[SceneTask]
    deadline: float
    submitted: float


class RayBackend(Backend):
    """Scenes as Ray tasks (see the module doc). Connects with ``ray.init(address)`` unless Ray is already initialised."""

    name = "ray"

    def __init__(self, out: str | Path, config: CollectConfig, pool: PoolConfig, ray_config: RayConfig,
                 writer: DatasetWriter) -> None:
        self.out = Path(out)
        self.config = config
        self.pool = pool
        self.rc = ray_config
        self.writer = writer
        self.ray = import_ray()
        self._remote: Any = None
        self._flights: dict[Any, _Flight] = {}
        self._stopping = False
        self._warm: list[float] = []
        self._max_in_flight = 1
        self._merged: list[dict[str, Any]] = []
        self._we_initialised = False
        self.cancelled = 0
        self.failed_tasks = 0

    def start(self) -> None:
        ray = self.ray
        if not ray.is_initialized():
            try:
                ray.init(address=self.rc.address, log_to_driver=False, configure_logging=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise CollectError(f"cannot connect to the Ray cluster at {self.rc.address!r}: {exc}",
                                   hint="start one (`ray start --head`) or give its address: --ray HOST:6379 or "
                                        "ray://HOST:10001") from exc
            self._we_initialised = True
        cpus = float(ray.cluster_resources().get("CPU", 1.0))
        self._max_in_flight = self.rc.max_in_flight or max(1, int(cpus // self.rc.cpus_per_task))
        self._remote = ray.remote(collect_batch).options(num_cpus=self.rc.cpus_per_task, max_retries=0)
        log.info("ray: %.0f CPUs in the cluster, up to %d tasks of %d scenes in flight", cpus, self._max_in_flight,
                 self.rc.scenes_per_task)

    def _timeout(self, n: int) -> float:
        if self.rc.task_timeout_s is not None:
            return self.rc.task_timeout_s
        return self.pool.startup_timeout_s + n * self.pool.scene_timeout_s

    def free_slots(self) -> int:
        if self._stopping:
            return 0
        return max(0, self._max_in_flight - len(self._flights)) * self.rc.scenes_per_task

    def workers_ready(self) -> int:
        """The cluster's task slots (Ray starts its workers on demand; their warm-up is part of the first tasks)."""
        return self._max_in_flight if self._remote is not None else 0

    def in_flight(self) -> int:
        return sum(len(f.tasks) for f in self._flights.values())

    def submit(self, tasks: list[SceneTask]) -> None:
        n = self.rc.scenes_per_task
        cfg = self.config.to_dict()
        for i in range(0, len(tasks), n):
            batch = tasks[i : i + n]
            ref = self._remote.remote(cfg, batch)
            now = time.monotonic()
            self._flights[ref] = _Flight(tasks=batch, deadline=now + self._timeout(len(batch)), submitted=now)

    def _merge(self, data: bytes) -> None:
        shard = shard_path(self.out, f"ray-{uuid.uuid4().hex[:12]}")
        shard.mkdir(parents=True)
        try:
            (shard / DB_NAME).write_bytes(data)
            report = merge_into(self.writer, shard)
            self._merged.append({k: v for k, v in report.to_dict().items() if k != "source"})
            if report.corrupt:
                log.warning("ray shard with %d damaged rows kept at %s", len(report.corrupt), shard)
                return
        except BaseException:
            log.warning("ray shard kept at %s (merge did not finish)", shard)
            raise
        shutil.rmtree(shard, ignore_errors=True)

    def poll(self, timeout_s: float) -> list[SceneEvent]:
        ray = self.ray
        events: list[SceneEvent] = []
        if not self._flights:
            time.sleep(timeout_s)
            return events
        ready, _ = ray.wait(list(self._flights), num_returns=len(self._flights), timeout=timeout_s)
        for ref in ready:
            flight = self._flights.pop(ref)
            try:
                summaries, data, warm = ray.get(ref, timeout=60.0)
            except ray.exceptions.RayError as exc:
                self.failed_tasks += 1
                reason = f"ray task failed: {type(exc).__name__}: {str(exc).strip().splitlines()[0][:200]}"
                log.warning("%s (scenes %s)", reason, [t.scene_id for t in flight.tasks])
                events += [SceneEvent("lost", t, reason=reason) for t in flight.tasks]
                continue
            if warm is not None:
                self._warm.append(float(warm))
            self._merge(data)
            by_id = {s.scene_id: s for s in summaries}
            for t in flight.tasks:
                s = by_id.get(t.scene_id)
                events.append(SceneEvent("done", t, summary=s) if s is not None else SceneEvent("lost", t, reason="no summary"))
        now = time.monotonic()
        for ref, flight in list(self._flights.items()):
            if now > flight.deadline:
                self.cancelled += 1
                log.warning("ray task with scenes %s hung (%.0f s); cancelling it", [t.scene_id for t in flight.tasks],
                            now - flight.submitted)
                ray.cancel(ref, force=True)
                del self._flights[ref]
                events += [SceneEvent("lost", t, reason=f"ray task hung (no result within {now - flight.submitted:.0f} s)")
                           for t in flight.tasks]
        return events

    def stop(self, *, grace_s: float) -> list[SceneEvent]:
        self._stopping = True
        events: list[SceneEvent] = []
        end = time.monotonic() + grace_s
        while self._flights and time.monotonic() < end:
            events += self.poll(min(0.25, max(0.0, end - time.monotonic())))
        events += self.kill()
        return events

    def kill(self) -> list[SceneEvent]:
        self._stopping = True
        events: list[SceneEvent] = []
        for ref, flight in list(self._flights.items()):
            self.ray.cancel(ref, force=True)
            events += [SceneEvent("lost", t, reason="stopped") for t in flight.tasks]
        self._flights.clear()
        return events

    def finish(self, writer: DatasetWriter) -> dict[str, object]:
        remove_if_empty(self.out / SHARDS_DIR)
        if self._we_initialised:
            self.ray.shutdown()
        return {"tasks_merged": len(self._merged), "tasks_failed": self.failed_tasks, "tasks_cancelled": self.cancelled,
                "duplicate_scenes": sum(len(m["duplicate_scenes"]) for m in self._merged),
                "corrupt_rows": sum(len(m["corrupt"]) for m in self._merged)}

    def warm_up_s(self) -> list[float]:
        return list(self._warm)


__all__ = ["RayBackend", "collect_batch", "import_ray"]
