"""The daemon's state machine and its one worker thread, which owns every device, the model's use and the attempt log.

States (``status()["state"]``)::

    starting -> ready <-> busy            (a job runs: grasp, release, recover)
                ready <-> degraded        (a device is degraded: grasps still accepted)
                ready <-> fault           (a device is in fault, or the log failed: grasps refused with the reason)
    any -> stopping -> stopped            (shutdown: the job in flight is aborted at its next safe point)

One job at a time: a request while a job is queued or running is refused (:class:`Busy`, HTTP 409), as is a grasp while the
gripper holds the object of the last one on the robot (release it first). In sim each grasp request builds a fresh seeded
scene, so nothing is held across requests.

Safety rules the worker keeps:

- the fingers are never opened while they hold a lifted object: not on abort, not on errors, not on shutdown. An abort
  before the lift releases the object where it rests (on the table); after the lift the object stays held;
- on a device error mid-grasp the arm is stopped and the fingers are left as they are; the job ends with outcome "error"
  and the device's health says why; probes keep running, and the device recovers when it answers again;
- on shutdown the devices are closed (closing never moves the fingers) and the log is closed after its last commit.

Health: the worker probes the idle devices every ``health.probe_period_s`` (gripper status with its fault code, a tactile
frame and its sequence gaps, the arm's pose, a camera frame every ``camera_probe_period_s``) and reports every operation's
success or error to the :class:`~runtime.daemon.health.HealthMonitor`; a watchdog thread marks silent devices stale.

Beside this module: :mod:`runtime.daemon.errors` (the refusals and their HTTP status), :mod:`runtime.daemon.jobs` (a job
as the API sees it) and :mod:`runtime.daemon.model` (the model slot: load, validate, swap, roll back, fall back, cancel) and
:mod:`runtime.daemon.probes` (the idle probes and reconnects of the worker).
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from hal.errors import DeviceFaultError, FaultSeverity, HalError, VtgraspError
from hal.interfaces import Arm, DepthCamera, Gripper, TactileArray
from hal.sim.world import SimulationDivergedError
from perception.planner import create_planner
from policy.dataset.errors import DatasetError
from policy.executor import AttemptExecutor
from policy.predictor import PredictorError
from policy.selection import AttemptResult, GraspSelector, SelectionResult, SimGroundTruth, TaskMapSource
from policy.taskmap import OnnxTaskMapSource
from runtime.daemon.attempt_log import AttemptLog
from runtime.daemon.config import CATEGORIES, DaemonConfig
from runtime.daemon.devices import DaemonHal
from runtime.daemon.errors import (
    Busy,
    Forbidden,
    InvalidRequest,
    ModelNotFound,
    ModelRejected,
    NotReady,
    ServiceError,
    Starting,
    UnknownJob,
    for_log,
)
from runtime.daemon.health import HealthMonitor, Level, Watchdog
from runtime.daemon.hold import HoldState
from runtime.daemon.jobs import JOB_HISTORY, JOB_KINDS, Job
from runtime.daemon.live import ViewKeeper
from runtime.daemon.metrics import DaemonMetrics
from runtime.daemon.model import LoadedModel, ModelLoading, ModelSlot, check_model_file, load_model, open_ranker
from runtime.daemon.probes import DeviceProbes

log = logging.getLogger(__name__)

LOG_DEVICE = "log"
MODEL_PART = "model"  # names a failed model in a job's reason (it is no device: no health entry, no reconnect)


# --------------------------------------------------------------------------------------------------------------------- service


class DaemonService(DeviceProbes):
    """See the module docstring. ``start()`` launches the worker; ``shutdown()`` stops it safely. Every public method is
    thread-safe and cheap (the API calls them from its event loop)."""

    def __init__(self, config: DaemonConfig, *, hal: DaemonHal | None = None) -> None:
        self.config = config
        self.task_maps_available = config.task_maps_available
        # the task-map model is opened (and a corrupt or mismatched one refused) before anything else is
        tm = config.task_map
        self.task_map_model = OnnxTaskMapSource(tm.model_path, intra_op_threads=tm.intra_op_threads) if tm.source == "model" else None
        # the ranking model too: a missing, corrupt or touch-reading one is refused here, before any device opens
        rk = config.ranker
        self.ranker = None if rk.path is None else open_ranker(rk.path, intra_op_threads=rk.intra_op_threads,
                                                                  task_maps_available=self.task_maps_available)
        self.models = ModelSlot(config, task_maps_available=self.task_maps_available, stopping=lambda: self.stopping)
        self.planner = create_planner(dict(config.planner))
        self.hal = hal if hal is not None else DaemonHal(config)
        h = config.health
        self.devices = (*CATEGORIES, LOG_DEVICE)
        self.metrics = DaemonMetrics(self.devices)
        self.health = HealthMonitor(self.devices, stale_after_s=h.stale_limits(), max_dropped_fraction=h.max_dropped_fraction,
                                    drop_window_frames=h.drop_window_frames)
        self.health.suspended.add(LOG_DEVICE)
        self.watchdog = Watchdog(self.health, period_s=h.watchdog_period_s, tick=self._refresh_metrics)
        self._lock = threading.RLock()
        self._queue: queue.Queue[Job | None] = queue.Queue()
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._current: Job | None = None
        self._phase = "created"  # created | starting | running | stopping | stopped
        self._start_error: str | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._worker: threading.Thread | None = None
        self.hold = HoldState(real_gripper=config.device_type("gripper") != "sim")  # what the fingers hold: runtime.daemon.hold
        self._next_seed = config.sim.seed
        self._attempt_log: AttemptLog | None = None
        self._last_probe: dict[str, float] = {}
        self._last_reconnect: dict[str, float] = {}
        self._failures: dict[str, int] = {c: 0 for c in CATEGORIES}
        self.started_wall_s = time.time()
        self.session = uuid.uuid4().hex[:12]
        self._executor: AttemptExecutor | None = None
        # called on the worker thread with every finished grasp's full result (frames, observations): pictures, the demo
        self.on_result: Callable[[Job, SelectionResult], None] | None = None
        self._ground_truth: SimGroundTruth | None = None
        self._task_maps: TaskMapSource | None = None
        self.views = ViewKeeper()  # the live page's last attempt views, pictures included (runtime.daemon.live)

    # ----------------------------------------------------------------------------------------------------------- lifecycle

    def start(self) -> DaemonService:
        """Start the worker (it builds and connects the devices). Idempotent."""
        with self._lock:
            if self._phase != "created":
                return self
            self._phase = "starting"
        self.metrics.set_state("starting")
        self._worker = threading.Thread(target=self._run, name="vtgrasp-worker", daemon=True)
        self._worker.start()
        self.watchdog.start()
        return self

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until the worker finished starting (devices connected or their faults recorded)."""
        return self._ready.wait(timeout_s)

    def begin_shutdown(self) -> None:
        """Refuse new jobs and abort the one in flight at its next safe point (returns at once)."""
        with self._lock:
            if self._phase in ("stopping", "stopped"):
                return
            self._phase = "stopping"
            if self._current is not None:
                self._current.abort.set()
        self.models.cancel_loads()  # a slow warm-up stops at once instead of holding the shutdown (and the worker's exit)
        self._stop.set()
        self._queue.put(None)
        self.metrics.set_state("stopping")
        log.info("shutdown requested")

    def shutdown(self, *, timeout_s: float = 8.0) -> bool:
        """Stop safely: abort the job in flight, keep a held object held, close the devices and the log. Returns True when
        the worker finished within ``timeout_s``."""
        self.begin_shutdown()
        finished = True
        if self._worker is not None:
            self._worker.join(timeout=timeout_s)
            finished = not self._worker.is_alive()
            if not finished:
                log.error("the worker did not stop within %.1f s", timeout_s)
        self.watchdog.stop()
        with self._lock:
            self._phase = "stopped"
        self.metrics.set_state("stopped")
        return finished

    @property
    def real_gripper(self) -> bool:
        """The gripper is a real (or emulated) one: what it holds survives a new sim scene."""
        return self.config.device_type("gripper") != "sim"

    @property
    def mode(self) -> str:
        """"sim" (every device simulated), "robot" (none) or "mixed" (e.g. emulated hardware with a simulated camera)."""
        return "sim" if self.config.all_sim else ("mixed" if self.config.uses_sim else "robot")

    @property
    def stopping(self) -> bool:
        return self._phase in ("stopping", "stopped")

    # ----------------------------------------------------------------------------------------------------------- state

    def state(self) -> tuple[str, str | None]:
        with self._lock:
            phase, current = self._phase, self._current
        if phase in ("created", "starting"):
            return "starting", None
        if phase in ("stopping", "stopped"):
            return phase, None
        if current is not None and current.state == "running":
            return "busy", f"{current.kind} job {current.id}"
        level, reasons = self.health.overall()
        if level == Level.FAULT:
            return "fault", "; ".join(reasons)
        if level == Level.DEGRADED:
            return "degraded", "; ".join(reasons)
        return "ready", None

    def status(self) -> dict[str, Any]:
        state, reason = self.state()
        level, reasons = self.health.overall()
        with self._lock:
            current = None if self._current is None else {"id": self._current.id, "kind": self._current.kind,
                                                          "state": self._current.state, "task": self._current.task}
            holding = self.hold.value
            n_jobs = len(self._jobs)
        return {
            "state": state, "reason": reason, "health": level.label, "health_reasons": reasons, "job": current,
            "holding": holding, "mode": self.mode, "model": self.model.version,
            "strategy": self.config.selection.strategy, "jobs": n_jobs, "session": self.session,
            "uptime_s": round(time.time() - self.started_wall_s, 3), "start_error": self._start_error, "age_s": 0.0,
            "pid": os.getpid(), "model_loading": self.models.loading_path,
        }

    # ----------------------------------------------------------------------------------------------------------- requests

    def _submit(self, kind: str, **fields: Any) -> Job:
        with self._lock:
            if self._phase in ("stopping", "stopped"):
                raise NotReady("the daemon is shutting down")
            if self._phase != "running":
                raise Starting("the daemon is still starting")
            cur = self._current
            if cur is not None and cur.state != "done":
                raise Busy(f"busy with {cur.kind} job {cur.id} ({cur.state}); one job at a time")
            if kind == "grasp":
                level, reasons = self.health.overall()
                if level == Level.FAULT:
                    raise NotReady("device fault: " + "; ".join(reasons))
                refusal = self.hold.refusal()
                if refusal is not None:
                    raise Busy(refusal)
            job = Job(id=uuid.uuid4().hex[:12], kind=kind, **fields)
            self._current = job
            self._jobs[job.id] = job
            while len(self._jobs) > JOB_HISTORY:
                self._jobs.popitem(last=False)
            self._queue.put(job)
        return job

    def submit_grasp(self, task: str, *, seed: int | None = None, max_attempts: int | None = None) -> Job:
        from policy.selection import TASKS

        if task not in TASKS:
            raise InvalidRequest(f"task must be one of {list(TASKS)}, got {task!r}")
        if seed is not None and not self.config.uses_sim:
            raise InvalidRequest("seed selects a simulated scene; the robot grasps what is in front of it")
        return self._submit("grasp", task=task, seed=seed, max_attempts=max_attempts)

    def submit_release(self) -> Job:
        return self._submit("release")

    def submit_recover(self) -> Job:
        return self._submit("recover")

    def abort(self) -> Job | None:
        """Ask the job in flight to stop at its next safe point. Returns it (None when idle)."""
        with self._lock:
            job = self._current
            if job is None or job.state == "done":
                return None
            job.abort.set()
            return job

    def job(self, job_id: str) -> Job:
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise UnknownJob(f"no job {job_id!r} (the daemon keeps the last {JOB_HISTORY})")
        return job

    def jobs(self, *, limit: int = 20) -> list[Job]:
        with self._lock:
            return list(self._jobs.values())[-limit:][::-1]

    # ----------------------------------------------------------------------------------------------------------- the API's view
    # Plain JSON-safe values only, so the same calls work across a process boundary (runtime.daemon.remote).

    def health_report(self) -> dict[str, Any]:
        return self.health.to_dict()

    def submit(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Submit a job of ``kind`` ("grasp": task, seed, max_attempts; "release"; "recover"); returns it as a dict."""
        if kind == "grasp":
            return self.submit_grasp(str(fields["task"]), seed=fields.get("seed"), max_attempts=fields.get("max_attempts")).to_dict()
        if kind == "release":
            return self.submit_release().to_dict()
        if kind == "recover":
            return self.submit_recover().to_dict()
        raise InvalidRequest(f"unknown job kind {kind!r}; one of {list(JOB_KINDS)}")

    def job_info(self, job_id: str) -> dict[str, Any]:
        return self.job(job_id).to_dict()

    def job_list(self, limit: int = 20) -> list[dict[str, Any]]:
        return [j.to_dict() for j in self.jobs(limit=limit)]

    def abort_job(self) -> dict[str, Any] | None:
        job = self.abort()
        return None if job is None else job.to_dict()

    def attempt_views(self, limit: int = 8, pictures: bool = False) -> list[dict[str, Any]]:
        """The newest attempt views of finished grasps, newest first (the live page); PNG bytes with ``pictures``."""
        return self.views.views(limit, pictures=pictures)

    def metrics_text(self) -> bytes:
        return self.metrics.render()

    @property
    def metrics_content_type(self) -> str:
        return self.metrics.content_type

    @property
    def model(self) -> LoadedModel:
        """The model in use (see :class:`~runtime.daemon.model.ModelSlot`)."""
        return self.models.current

    @property
    def previous_model(self) -> LoadedModel | None:
        """The model before the last swap (the fallback)."""
        return self.models.previous

    def model_info(self) -> dict[str, Any]:
        return self.models.info()

    def rollback_model(self) -> dict[str, Any]:
        """Go back to the model in use before the last swap (the current one becomes the fallback)."""
        return self.models.rollback()

    def swap_model(self, path: str) -> dict[str, Any]:
        """Load and validate ``path``; on success it replaces the model for the next grasp, otherwise the current one
        stays and :class:`ModelRejected` says why (the load never holds up the status, abort or the jobs)."""
        return self.models.swap(path)

    def _model_failed(self, model: LoadedModel, exc: BaseException) -> None:
        """The model's inference failed mid-grasp: fall back to the previous model, if there is one."""
        self.models.failed(model, exc)

    # ----------------------------------------------------------------------------------------------------------- worker

    def _run(self) -> None:
        try:
            self._startup()
        except Exception as exc:  # any startup failure is reported through the API (fault state), never a dead thread
            log.exception("startup failed")
            self._start_error = f"{type(exc).__name__}: {exc}"
            for c in CATEGORIES:
                if not self.hal.is_connected(c):
                    self.health.report_disconnected(c, self._start_error)
        with self._lock:
            if self._phase == "starting":
                self._phase = "running"
        self._ready.set()
        self._refresh_metrics()
        try:
            while not self._stop.is_set():
                try:
                    job = self._queue.get(timeout=self.config.health.probe_period_s)
                except queue.Empty:
                    job = None
                if job is not None:
                    self._run_job(job)
                elif not self._stop.is_set():
                    self._idle()
        finally:
            self._teardown()

    def _startup(self) -> None:
        self.health.suspended.update(CATEGORIES)  # connecting (and the sim's one-time shader compile) is not silence
        try:
            self._startup_devices()
        finally:
            self.health.suspended.difference_update(CATEGORIES)
            for c in CATEGORIES:
                if self.hal.is_connected(c) and self.health.get(c).level == Level.OK:
                    self.health.report_ok(c)

    def _startup_devices(self) -> None:
        self.hal.build()
        for c in CATEGORIES:
            self.health.set_identity(c, self.hal.identity(c))
            self._connect(c)
        try:
            self._attempt_log = AttemptLog(self.config.log.dir, source=self.config.source, durable=self.config.log.durable,
                                           session=self.session)
            self.health.report_ok(LOG_DEVICE, path=str(self.config.log.dir))
        except (DatasetError, OSError) as exc:
            self.health.report_error(LOG_DEVICE, exc)
        if self.hal.all_connected:
            self._make_executor()
            try:
                cam = self.hal.devices["camera"]
                assert isinstance(cam, DepthCamera)
                cam.capture(timeout_s=max(self.config.health.camera_timeout_s, 60.0))  # sim: the one-time shader compile
                self.health.report_ok("camera")
                self._last_probe["camera"] = time.monotonic()
            except HalError as exc:
                self.health.report_error("camera", exc)
            self._initial_holding()
            if self.config.tare_on_start and self.hold.value is False and self.config.device_type("tactile") != "sim":
                self._tare()

    def _tare(self) -> None:
        """Open the fingers (activating the gripper if needed) and tare the taxels with nothing touching them."""
        assert self._executor is not None
        try:
            self._executor.prepare()
            self.health.report_ok("gripper")
        except HalError as exc:
            self.health.report_error(self.hal.device_name_of(exc.device) or "gripper", exc)
            return
        t = self.hal.devices["tactile"]
        assert isinstance(t, TactileArray)
        try:
            t.tare(timeout_s=10.0)
            self.health.report_ok("tactile", tared=True)
        except HalError as exc:
            self.health.report_error("tactile", exc)

    def _make_executor(self) -> None:
        if self._executor is None and self.hal.all_connected:
            self._executor = AttemptExecutor(self.hal.bundle(), config=self.config.executor)
            gt = self.hal.ground_truth()
            self._task_maps = self.task_map_model if self.config.task_map.source == "model" else (
                gt if self.config.task_map.source == "ground_truth" else None)
            self._ground_truth = gt if (gt is not None and self.config.all_sim) else None

    def _initial_holding(self) -> None:
        """A restarted daemon on the robot must not drop what the gripper holds: an object detected = holding."""
        if not self.real_gripper:
            self.hold.at_start(None)
            return
        g = self.hal.devices["gripper"]
        assert isinstance(g, Gripper)
        try:
            self.hold.at_start(g.status())
        except HalError as exc:
            self.health.report_error("gripper", exc)
            self.hold.at_start(None)

    def _teardown(self) -> None:
        if self.hold.value:
            log.warning("stopping while holding an object: the fingers stay closed")
        self.hal.close_all()
        if self._attempt_log is not None:
            try:
                self._attempt_log.close()
            except DatasetError:
                log.exception("closing the attempt log failed")
        log.info("worker stopped (%d attempts logged this session)", 0 if self._attempt_log is None else self._attempt_log.logged)

    # ----------------------------------------------------------------------------------------------------------- jobs

    def _run_job(self, job: Job) -> None:
        job.state = "running"
        job.started_wall_s = time.time()
        self.metrics.set_state("busy")
        self.health.suspended.update(CATEGORIES)  # devices report through the job; a long motion is not silence
        try:
            if job.abort.is_set() or self._stop.is_set():
                job.outcome, job.reason = "aborted", "stopped before it started"
            elif job.kind != "recover" and (not self.hal.all_connected or self._executor is None):
                job.outcome, job.reason = "error", "devices not connected: " + "; ".join(self.health.overall()[1])
            elif job.kind == "grasp":
                self._grasp(job)
            elif job.kind == "release":
                self._release(job)
            else:
                self._recover(job)
        except Exception as exc:  # a bug must not kill the worker that owns the devices; logged with its traceback
            log.exception("job %s failed", job.id)
            job.outcome, job.reason = "error", f"{type(exc).__name__}: {exc}"
            self._make_safe()
        finally:
            self.health.suspended.difference_update(CATEGORIES)
            for c in CATEGORIES:
                self._last_probe[c] = 0.0  # probe everything right after a job
            job.state = "done"
            job.finished_wall_s = time.time()
            if job.kind == "grasp":
                self.metrics.grasp_finished(job.task, job.outcome or "error")
            job.done.set()
            self._refresh_metrics()
            log.info("job %s (%s) done: %s%s", job.id, job.kind, job.outcome, f" ({job.reason})" if job.reason else "")

    def _selector(self) -> GraspSelector:
        assert self._executor is not None
        with self._lock:
            model = self.model
        return GraspSelector(self._executor, self.planner, model.scorer, self.config.selection,
                             task_maps=self._task_maps, ground_truth=self._ground_truth, ranker=self.ranker)

    def _grasp(self, job: Job) -> None:
        seed = job.seed
        if self.config.uses_sim:
            if seed is None:
                seed = self._next_seed
                self._next_seed += 1
            job.seed = seed
            job.scene = self.hal.new_scene(seed)
            self.health.reset_tactile_sequence()
            self.hold.new_scene()
        with self._lock:
            model = self.model
        selector = self._selector()
        alog = self._attempt_log
        objects = self.hal.scene_objects()

        def on_observation(frame: Any, task_map: Any, plan: dict[str, Any]) -> None:
            if alog is None:
                return
            try:
                job.observation_id = alog.log_observation(
                    job.id, frame, task=job.task, task_map=task_map, seed=seed, objects=objects,
                    meta={"model": model.version, "strategy": self.config.selection.strategy, "plan": plan})
                self.health.report_ok(LOG_DEVICE)
            except (DatasetError, OSError) as exc:
                self.health.report_error(LOG_DEVICE, exc)
                raise

        def on_attempt(a: AttemptResult) -> None:
            if a.outcome is not None:
                tf = a.outcome.observation.tactile
                self.health.record_tactile_frame(tf.seq, tf.dropped_before)
                self.metrics.attempt(committed=a.committed, held=a.held, decision_s=a.decision_s,
                                     attempt_s=sum(v for k, v in a.timings_s.items() if not k.startswith("approach_blocked")))
            if alog is not None and job.observation_id is not None and a.outcome is not None:
                oracle_all = self._ground_truth.oracle_labels() if self._ground_truth is not None and a.lifted else None
                meta: dict[str, Any] = {"strategy": self.config.selection.strategy}
                if self._ground_truth is not None and self._ground_truth.last_object_id is not None:
                    meta["object_id"] = self._ground_truth.last_object_id
                try:
                    aid = alog.log_attempt(job.id, job.observation_id, a, task=job.task, model_version=model.version,
                                           encoder_config=model.scorer.encoder.config.to_dict(), oracle_all=oracle_all,
                                           meta=meta)
                except (DatasetError, OSError) as exc:
                    self.health.report_error(LOG_DEVICE, exc)
                    raise
                self.health.report_ok(LOG_DEVICE)
                if aid is not None:
                    a.logged_attempt_id = aid
                    job.logged_attempt_ids.append(aid)
                    self.metrics.logged.inc()
            for c in CATEGORIES:
                self.health.report_ok(c)
            job.attempts.append(a.to_dict())

        t0 = time.perf_counter()
        try:
            result = selector.run(job.task, seed=seed or 0, should_abort=lambda: job.abort.is_set() or self._stop.is_set(),
                                  on_observation=on_observation, on_attempt=on_attempt, max_attempts=job.max_attempts)
        except (VtgraspError, OSError) as exc:  # a device, the model (PredictorError) or the log (DatasetError, OSError)
            self._model_failed(model, exc)
            self._device_error(job, exc)
            return
        finally:
            self.metrics.request_s.observe(time.perf_counter() - t0)
        self._finish_grasp(job, result)

    def _finish_grasp(self, job: Job, result: SelectionResult) -> None:
        if "plan_s" in result.timings_s:
            self.metrics.plan_s.observe(result.timings_s["plan_s"])
        job.result = result.to_dict()
        job.outcome, job.reason = result.outcome, result.reason
        if self.on_result is not None:
            try:
                self.on_result(job, result)
            except Exception:  # a picture writer must never fail a grasp that happened; logged with its traceback
                log.exception("the result callback failed for job %s", job.id)
        try:  # the live page's views: like the pictures above, they must never fail a grasp that happened
            sel = self.config.selection
            self.views.keep(job.to_dict(), result, encoder=self.model.scorer.encoder,
                            threshold=sel.threshold if sel.threshold is not None else self.model.predictor.threshold)
        except Exception:
            log.exception("keeping the live views failed for job %s", job.id)
        self.hold.after_grasp(result.holding)
        for c in CATEGORIES:
            self.health.report_ok(c)

    def _device_error(self, job: Job, exc: BaseException) -> None:
        """A device, the model or the log failed mid-job: report it, make the robot safe, end the job with "error"."""
        job.outcome = "error"
        if isinstance(exc, HalError):  # before OSError: DeviceTimeoutError is a TimeoutError, hence an OSError
            device = self.hal.device_name_of(exc.device)
        elif isinstance(exc, PredictorError):
            device = MODEL_PART  # the model failed: not a device, not the simulation
        else:
            device = LOG_DEVICE  # DatasetError or OSError from the attempt log
        job.reason = f"{device or 'error'}: {exc}"
        log.error("job %s: %s", job.id, job.reason)
        if device is not None and device not in (LOG_DEVICE, MODEL_PART):
            self.health.report_error(device, exc)
            self._failures[device] = self._failures.get(device, 0) + 1
        self._make_safe()
        if self.config.uses_sim and isinstance(exc, SimulationDivergedError):
            # the simulation itself failed (diverged): a fresh scene gives the devices a sane world again
            try:
                self.hal.new_scene(self._next_seed)
            except HalError:
                log.exception("could not rebuild the sim scene after an error")

    def _make_safe(self) -> None:
        """Stop the arm; leave the fingers as they are (they may hold an object)."""
        arm = self.hal.devices.get("arm")
        if isinstance(arm, Arm) and arm.is_connected:
            try:
                arm.stop()
            except HalError as exc:
                log.error("could not stop the arm: %s", exc)
        self.hold.lost_track()  # unknown until the gripper says (probes) or a person releases

    def _release(self, job: Job) -> None:
        g = self.hal.devices["gripper"]
        assert isinstance(g, Gripper)
        cfg = self.config.executor
        try:
            g.open(speed=cfg.close_speed, force=cfg.close_force, timeout_s=cfg.gripper_timeout_s)
        except HalError as exc:
            self._device_error(job, exc)
            return
        self.hold.released()
        self.health.report_ok("gripper")
        job.outcome = "success"

    def _recover(self, job: Job) -> None:
        """Reconnect devices in fault; after a major gripper fault, reset and re-activate it (never while holding)."""
        done: list[str] = []
        for name in CATEGORIES:
            if self.health.get(name).level != Level.FAULT:
                continue
            if name == "gripper" and self.hal.is_connected(name):
                g = self.hal.devices[name]
                assert isinstance(g, Gripper)
                if self.hold.value is not False:
                    job.outcome, job.reason = "error", "the gripper may hold an object: release it (POST /release) first"
                    return
                try:
                    st = g.status()
                    if st.fault.is_fault and st.fault.severity == FaultSeverity.MAJOR:
                        g.reset(timeout_s=self.config.executor.gripper_timeout_s)
                    g.activate(force=True, timeout_s=2 * self.config.executor.gripper_timeout_s)
                    self.health.report_ok(name)
                    done.append(name)
                except (DeviceFaultError, HalError) as exc:
                    self.health.report_error(name, exc)
                continue
            self._reconnect(name)
            if self.health.get(name).level != Level.FAULT:
                done.append(name)
        job.outcome = "success" if self.health.overall()[0] != Level.FAULT else "error"
        job.reason = f"recovered {done}" if done else ("nothing to recover" if job.outcome == "success" else
                                                       "; ".join(self.health.overall()[1]))
        if self.hal.all_connected:
            self._make_executor()

    # ----------------------------------------------------------------------------------------------------------- metrics

    def _refresh_metrics(self) -> None:
        for name, st in self.health.staleness().items():
            self.metrics.staleness.labels(device=name).set(float("nan") if st is None else st)
            self.metrics.device_health.labels(device=name).set(int(self.health.get(name).level))
        self.metrics.dropped.set(self.health.dropped_fraction())
        self.metrics.set_state(self.state()[0])


def run_until(predicate: Callable[[], bool], *, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``predicate`` until true or ``timeout_s``; True when it became true (for callers waiting on the service)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


__all__ = [  # the errors, the job and the model slot live in their own modules; imported from here as before
    "JOB_HISTORY", "JOB_KINDS", "Busy", "DaemonService", "Forbidden", "InvalidRequest", "Job", "LoadedModel", "ModelLoading",
    "ModelNotFound", "ModelRejected", "ModelSlot", "NotReady", "ServiceError", "UnknownJob", "check_model_file", "for_log",
    "load_model", "run_until",
]
