"""The collection driver: which scenes are left, who runs them, retries, progress, Ctrl-C, and the one dataset at the end.

:func:`run_collection` is what ``vtgrasp collect`` calls:

1. ``<out>/collect.json`` pins the :class:`CollectConfig` of the dataset. A new run refuses a directory that already holds
   data; ``resume=True`` refuses one collected with a different config (``scenes`` may grow).
2. Shards a killed run left behind are merged first; then every scene index ``0 .. scenes-1`` whose scene is not complete
   in ``<out>`` is queued (failed scenes are tried again). Scene ids follow from (seed, index), so nothing is collected twice.
3. A backend runs the scenes: local worker processes (:class:`LocalPool`, the default), Ray tasks (:class:`RayBackend`) or
   the calling process (``workers=0``). A scene whose worker crashed or hung comes back ``lost`` and is queued again, up to
   ``max_retries`` times; then it is recorded as failed. The run always finishes.
4. First Ctrl-C (SIGINT): no new scenes; in-flight ones may finish for ``stop_grace_s``. Second Ctrl-C: workers are killed
   at once (their scenes in progress roll back). Either way the shards are merged and the summary is returned with
   ``interrupted`` set; ``--resume`` continues exactly there.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from policy.dataset import DatasetWriter, WriterConfig, list_shards
from policy.dataset.schema import db_path
from runtime.collect.backend import Backend, InlineBackend, SceneEvent
from runtime.collect.config import CONFIG_FILE, CollectConfig, PoolConfig, RayConfig
from runtime.collect.errors import ResumeError
from runtime.collect.pool import LocalPool, merge_shard_dirs
from runtime.collect.progress import Progress, ProgressState
from runtime.collect.scene import SceneCollector, SceneSummary, SceneTask, scene_tasks

log = logging.getLogger(__name__)

ProgressCallback = Callable[[ProgressState], None]


@dataclass
class CollectReport:
    """The summary of a run (JSON-safe through :meth:`to_dict`)."""

    out: str
    backend: str
    workers: int
    scenes_requested: int
    scenes_already_complete: int  # complete before this run started (skipped)
    scenes_collected: int = 0  # completed by this run
    scenes_failed: list[dict[str, Any]] = field(default_factory=list)  # {scene_id, detail} recorded as failed by this run
    scenes_left: int = 0  # neither complete nor failed when the run ended (interrupted)
    scenes_without_candidates: int = 0
    retried: int = 0
    interrupted: bool = False
    grasps: int = 0
    positives: int = 0
    negatives: int = 0
    task_successes: int = 0
    aborted_attempts: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0  # the whole run: start-up, warm-up, collection, merge
    collect_s: float = 0.0  # from the first worker ready to the last scene
    grasps_per_s: float | None = None  # grasps / collect_s
    grasps_per_s_overall: float | None = None  # grasps / wall_s
    sim_s: float = 0.0  # simulated seconds of every device motion of the collected scenes
    realtime_s: float = 0.0  # sim_s plus the skipped free-space travel: the same motions executed in real time
    realtime_grasps_per_s: float | None = None  # grasps / realtime_s: one real-time simulator (or robot) doing the same
    speedup_vs_realtime: float | None = None  # grasps_per_s / realtime_grasps_per_s
    cpu_s: float = 0.0  # CPU time the workers spent on the collected scenes (collect + write), summed over workers
    cpu_s_per_grasp: float | None = None  # what one grasp costs in CPU time, whatever the machine's load
    warm_up_s: list[float] = field(default_factory=list)
    backend_report: dict[str, Any] = field(default_factory=dict)
    pre_merge: list[dict[str, Any]] = field(default_factory=list)  # shards of an earlier run merged at the start

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _SigintStop:
    """SIGINT handler for the run: the first press asks the driver to stop, the second raises KeyboardInterrupt."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self._old: Any = None
        self._installed = False

    def __enter__(self) -> _SigintStop:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.stop.is_set():
            raise KeyboardInterrupt
        log.warning("stopping: no new scenes; in-flight ones finish (Ctrl-C again to stop at once)")
        self.stop.set()

    def __exit__(self, *exc: object) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._old)


def read_stored_config(out: str | Path) -> CollectConfig | None:
    """The CollectConfig pinned in ``<out>/collect.json`` (None when there is none); ResumeError when it is unreadable."""
    cfg_file = Path(out) / CONFIG_FILE
    if not cfg_file.is_file():
        return None
    try:
        return CollectConfig.from_dict(json.loads(cfg_file.read_text()))
    except (ValueError, OSError) as exc:
        raise ResumeError(str(cfg_file), f"cannot read the stored collect config: {exc}") from exc


def prepare_output(out: Path, config: CollectConfig, *, resume: bool) -> None:
    """Pin ``config`` in ``<out>/collect.json`` (see the module doc); raises ResumeError on a mismatch."""
    stored = read_stored_config(out)
    has_data = db_path(out).is_file() or bool(list_shards(out))
    if stored is not None:
        if not resume:
            raise ResumeError("out", f"{out} already holds a collection", hint="pass --resume to continue it, or another --out")
        diff = config.differences(stored)
        if diff:
            shown = ", ".join(f"{k}: {b!r} there, {a!r} asked" for k, (a, b) in diff.items())
            raise ResumeError("resume", f"{out} was collected with other settings ({shown})",
                              hint="resume with the same seed, objects and grasps per scene, or collect into another --out")
    elif has_data:
        raise ResumeError("out", f"{out} holds a dataset that was not made by `vtgrasp collect`", hint="choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    record = config.to_dict()
    record["scenes"] = max(stored.scenes if stored is not None else 0, config.scenes)
    cfg_file = out / CONFIG_FILE
    tmp = cfg_file.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(cfg_file)


def make_backend(out: Path, config: CollectConfig, pool: PoolConfig, ray: RayConfig | None, writer: DatasetWriter,
                 collector: SceneCollector | None = None) -> Backend:
    if ray is not None:
        from runtime.collect.ray_backend import RayBackend

        return RayBackend(out, config, pool, ray, writer)
    if pool.workers == 0:
        return InlineBackend(config, writer, collector=collector)
    return LocalPool(out, config, pool)


def run_collection(
    out: str | Path,
    config: CollectConfig,
    *,
    pool: PoolConfig | None = None,
    ray: RayConfig | None = None,
    resume: bool = False,
    on_progress: ProgressCallback | None = None,
    stop: threading.Event | None = None,
    handle_sigint: bool = True,
    collector: SceneCollector | None = None,
    writer_config: WriterConfig | None = None,
) -> CollectReport:
    """Collect ``config.scenes`` scenes into the dataset at ``out`` (see the module doc).

    ``stop``: set it (from another thread or ``on_progress``) to stop as a first Ctrl-C would. ``collector``: a warm
    simulator to reuse with ``workers=0`` (tests). Raises ResumeError / WorkerStartError; never loses a completed scene."""
    pool = pool if pool is not None else PoolConfig()
    out = Path(out)
    t_start = time.monotonic()
    prepare_output(out, config, resume=resume)
    stop = stop if stop is not None else threading.Event()
    wc = writer_config if writer_config is not None else WriterConfig(durable=False)
    with DatasetWriter(out, wc) as writer:
        pre = merge_shard_dirs(writer, list_shards(out), keep=pool.keep_shards)
        complete = writer.completed_scene_ids()
        tasks = scene_tasks(config)
        todo = [t for t in tasks if t.scene_id not in complete]
        backend = make_backend(out, config, pool, ray, writer, collector)
        report = CollectReport(out=str(out), backend=backend.name, workers=pool.workers if ray is None else 0,
                               scenes_requested=len(tasks), scenes_already_complete=len(tasks) - len(todo),
                               pre_merge=[r.to_dict() for r in pre])
        log.info("collect: %d scenes requested, %d already complete, %d to do (%s)", len(tasks), len(tasks) - len(todo),
                 len(todo), backend.name)
        progress = Progress(scenes_total=len(tasks), scenes_done=len(tasks) - len(todo))
        lost_failures: dict[str, tuple[SceneTask, str]] = {}
        ctx = _SigintStop(stop) if handle_sigint else None
        runner = _Runner(backend, pool, progress, report, lost_failures, on_progress, stop)
        try:
            if ctx is not None:
                ctx.__enter__()
            runner.run(todo)
        finally:
            if ctx is not None:
                ctx.__exit__()
            report.backend_report = dict(backend.finish(writer))
            report.warm_up_s = [round(w, 3) for w in backend.warm_up_s()]
            for sid, (task, reason) in lost_failures.items():
                if writer.scene_status(sid) != "complete":
                    writer.mark_scene_failed(sid, reason, seed=task.seed)
                    report.scenes_failed.append({"scene_id": sid, "detail": reason})
            done = writer.completed_scene_ids()
            failed_ids = {f["scene_id"] for f in report.scenes_failed}
            report.scenes_left = sum(1 for t in tasks if t.scene_id not in done and t.scene_id not in failed_ids)
    report.wall_s = time.monotonic() - t_start
    if report.grasps:
        if runner.t_first_ready is not None and runner.t_last_done is not None and runner.t_last_done > runner.t_first_ready:
            report.collect_s = runner.t_last_done - runner.t_first_ready
            report.grasps_per_s = report.grasps / report.collect_s
        report.grasps_per_s_overall = report.grasps / report.wall_s
        report.cpu_s_per_grasp = report.cpu_s / report.grasps
        if report.realtime_s > 0:
            report.realtime_grasps_per_s = report.grasps / report.realtime_s
            if report.grasps_per_s:
                report.speedup_vs_realtime = report.grasps_per_s / report.realtime_grasps_per_s
    for k in ("wall_s", "collect_s", "sim_s", "realtime_s", "cpu_s"):
        setattr(report, k, round(getattr(report, k), 3))
    return report


class _Runner:
    """The loop of one run (a class only to keep its state together)."""

    def __init__(self, backend: Backend, pool: PoolConfig, progress: Progress, report: CollectReport,
                 lost_failures: dict[str, tuple[SceneTask, str]], on_progress: ProgressCallback | None,
                 stop: threading.Event) -> None:
        self.backend = backend
        self.pool = pool
        self.progress = progress
        self.report = report
        self.lost_failures = lost_failures
        self.on_progress = on_progress
        self.stop = stop
        self.tries: Counter[str] = Counter()
        self.aborted: Counter[str] = Counter()
        self.t_first_ready: float | None = None
        self.t_last_done: float | None = None
        self.pending: deque[SceneTask] = deque()

    def _emit(self, *, stopping: bool = False) -> None:
        if self.on_progress is not None:
            self.on_progress(self.progress.state(in_flight=self.backend.in_flight(), workers_ready=self.backend.workers_ready(),
                                                 stopping=stopping))

    def _handle(self, events: list[SceneEvent], *, stopping: bool) -> None:
        for ev in events:
            if ev.kind == "done":
                assert ev.summary is not None
                self._done(ev.summary)
            elif stopping:
                continue  # stopped (or crashed while stopping): not a failure, --resume collects it
            else:
                self.tries[ev.task.scene_id] += 1
                if self.tries[ev.task.scene_id] <= self.pool.max_retries:
                    log.warning("scene %s lost (%s); retrying it", ev.task.scene_id, ev.reason)
                    self.pending.appendleft(ev.task)
                    self.progress.retried += 1
                    self.report.retried += 1
                else:
                    log.warning("scene %s lost (%s); recording it as failed", ev.task.scene_id, ev.reason)
                    self.lost_failures[ev.task.scene_id] = (ev.task, ev.reason)
                    self.progress.scene_finished(grasps=0, positives=0, failed=True)

    def _done(self, s: SceneSummary) -> None:
        r = self.report
        self.t_last_done = time.monotonic()
        if s.status == "failed":
            r.scenes_failed.append({"scene_id": s.scene_id, "detail": s.detail})
            self.progress.scene_finished(grasps=0, positives=0, failed=True)
            return
        if s.status == "duplicate":
            self.progress.scene_finished(grasps=0, positives=0)
            return
        r.scenes_collected += 1
        r.grasps += s.attempts
        r.positives += s.positives
        r.negatives += s.negatives
        r.task_successes += s.task_successes
        r.scenes_without_candidates += int(s.candidates == 0)
        r.sim_s += s.sim_s
        r.realtime_s += s.realtime_s
        r.cpu_s += s.cpu_s
        self.aborted.update(s.aborted)
        r.aborted_attempts = dict(self.aborted)
        self.progress.scene_finished(grasps=s.attempts, positives=s.positives)

    def run(self, todo: list[SceneTask]) -> None:
        backend = self.backend
        self.pending = deque(todo)
        backend.start()
        last_emit = 0.0
        try:
            while (self.pending or backend.in_flight()) and not self.stop.is_set():
                backend.maintain(pending=len(self.pending))
                free = backend.free_slots()
                if free and self.pending:
                    backend.submit([self.pending.popleft() for _ in range(min(free, len(self.pending)))])
                    self._emit()  # what is in flight changed
                if self.t_first_ready is None and backend.workers_ready():
                    self.t_first_ready = time.monotonic()
                    self.progress.started(self.t_first_ready)
                events = backend.poll(self.pool.poll_interval_s)
                self._handle(events, stopping=False)
                now = time.monotonic()
                if events or now - last_emit >= 1.0:
                    self._emit()
                    last_emit = now
            if self.stop.is_set():
                self.report.interrupted = True
                self._emit(stopping=True)
                self._handle(backend.stop(grace_s=self.pool.stop_grace_s), stopping=True)
            else:
                self._handle(backend.stop(grace_s=0.0), stopping=True)
        except KeyboardInterrupt:
            self.report.interrupted = True
            log.warning("interrupted: killing the workers")
            self._handle(backend.kill(), stopping=True)
        finally:
            self._emit(stopping=self.report.interrupted)


def summary_line(report: CollectReport) -> str:
    """One human line: what the run did."""
    rate = "n/a" if report.grasps_per_s is None else f"{report.grasps_per_s:.2f}"
    rt = "n/a" if report.realtime_grasps_per_s is None else f"{report.realtime_grasps_per_s:.3f}"
    pos = f"{100.0 * report.positives / report.grasps:.0f}%" if report.grasps else "n/a"
    state = "interrupted" if report.interrupted else "done"
    return (f"{state}: {report.scenes_collected} scenes collected ({report.scenes_already_complete} were complete, "
            f"{len(report.scenes_failed)} failed, {report.scenes_left} left), {report.grasps} grasps ({pos} positive), "
            f"{rate} grasps/s ({rt} grasps/s in real time: {_x(report.speedup_vs_realtime)} faster), "
            f"wall {report.wall_s:.1f} s -> {report.out}")


def _x(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.0f}x"


__all__ = ["CollectReport", "make_backend", "prepare_output", "read_stored_config", "run_collection", "summary_line"]
