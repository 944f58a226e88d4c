"""Local worker processes: each keeps one simulator for all its scenes and writes a shard of its own.

Worker ``k`` writes ``<out>/shards/local-<k>/`` (an ordinary dataset, :mod:`policy.dataset.merge`), one committed transaction
per scene, so a worker killed at any moment loses only the scene it was on. The driver merges the shards into ``<out>``
when the run ends (and at the start of a resumed run, so what a killed run left behind is kept).

Protocol, one duplex pipe per worker: the worker sends ``("ready", pid, warm_up_s)`` once its simulator has rendered a
first picture (the shader compilation of the process is paid before any deadline runs), then takes ``("scene", task)``
messages one at a time and answers each with ``("done", summary)`` or ``("error", scene_id, text)``; ``("stop",)`` ends it
after the scene in progress. A worker that exits (crash, OOM kill) is seen through its process sentinel at once; one that
sends nothing for ``scene_timeout_s`` (hung) is killed. Either way its scene comes back to the driver as ``lost`` and the
slot gets a fresh worker while there is work.

Workers ignore SIGINT (Ctrl-C reaches the whole process group; the driver decides what stops) and, on Linux, ask the kernel
to kill them when the driver dies (``PR_SET_PDEATHSIG``), so a killed driver leaves no orphan writing its shard.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing as mp
import os
import shutil
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from policy.dataset import DatasetWriter, MergeReport, WriterConfig, merge_into, shard_path
from policy.dataset.schema import DB_NAME
from runtime.collect.backend import Backend, SceneEvent
from runtime.collect.config import CollectConfig, PoolConfig
from runtime.collect.errors import WorkerStartError
from runtime.collect.scene import SceneCollector, SceneTask, collect_and_write

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
MAX_START_FAILURES = 3  # a slot whose worker failed to start this many times in a row is given up


def _die_with_parent() -> None:
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        log.warning("prctl(PR_SET_PDEATHSIG) failed: errno %d", ctypes.get_errno())


def worker_main(slot: int, conn: Connection, shard: str, config: dict[str, Any], log_level: int) -> None:
    """Entry point of a worker process (spawned)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    logging.basicConfig(level=log_level, format=f"%(asctime)s %(levelname)s local-{slot:02d} %(name)s: %(message)s",
                        stream=sys.stderr)
    name = f"local-{slot:02d}"
    try:
        collector = SceneCollector(CollectConfig.from_dict(config), name=name)
        warm = collector.warm_up()
        writer = DatasetWriter(shard, WriterConfig(durable=False))
    except Exception as exc:  # noqa: BLE001 - process boundary: tell the driver why, then fail with the traceback
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        raise
    conn.send(("ready", os.getpid(), warm))
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break  # the driver is gone
            if msg[0] != "scene":
                break
            task: SceneTask = msg[1]
            try:
                summary = collect_and_write(collector, writer, task)
            except Exception:  # noqa: BLE001 - process boundary: a bug, not a HAL error; the driver logs it and retries the scene
                conn.send(("error", task.scene_id, traceback.format_exc(limit=8)))
                continue
            conn.send(("done", summary))
    except (BrokenPipeError, ConnectionResetError):
        pass  # the driver is gone; what was committed stays in the shard
    finally:
        writer.close()
        collector.close()


@dataclass
class _Slot:
    index: int
    process: Any = None  # mp.Process (spawn context)
    conn: Connection | None = None
    state: str = "down"  # down | starting | idle | busy | given_up
    task: SceneTask | None = None
    deadline: float = 0.0
    pid: int | None = None
    start_failures: int = 0
    last_error: str = ""


class LocalPool(Backend):
    """``workers`` local processes (see the module doc)."""

    name = "local"

    def __init__(self, out: str | Path, config: CollectConfig, pool: PoolConfig) -> None:
        if pool.workers < 1:
            raise ValueError("LocalPool needs at least one worker (0 means InlineBackend)")
        self.out = Path(out)
        self.config = config
        self.pool = pool
        self._ctx = mp.get_context("spawn")
        self._slots = [_Slot(i) for i in range(pool.workers)]
        self._stopping = False
        self._warm: list[float] = []
        self.crashed = 0
        self.hung = 0

    def shard(self, slot: int) -> Path:
        return shard_path(self.out, f"local-{slot:02d}")

    # --- worker lifecycle --------------------------------------------------------------------------------------------------

    def _spawn(self, slot: _Slot) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=worker_main, name=f"vtgrasp-collect-{slot.index:02d}", daemon=True,
            args=(slot.index, child, str(self.shard(slot.index)), self.config.to_dict(), logging.getLogger().getEffectiveLevel()),
        )
        proc.start()
        child.close()
        slot.process, slot.conn, slot.pid = proc, parent, proc.pid
        slot.state, slot.task = "starting", None
        slot.deadline = time.monotonic() + self.pool.startup_timeout_s
        log.info("worker %02d: started (pid %s)", slot.index, proc.pid)

    def _reap(self, slot: _Slot, *, kill: bool) -> None:
        proc = slot.process
        if proc is not None:
            if kill and proc.is_alive():
                proc.kill()
            proc.join(timeout=10.0)
        if slot.conn is not None:
            slot.conn.close()
        slot.process, slot.conn = None, None
        slot.state = "down" if slot.state != "given_up" else slot.state

    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        for slot in self._slots:
            self._spawn(slot)

    def maintain(self, *, pending: int) -> None:
        if self._stopping or pending <= 0:
            return
        live = sum(1 for s in self._slots if s.state in ("starting", "idle", "busy"))
        for slot in self._slots:
            if slot.state == "down" and live < pending + self.in_flight():
                self._spawn(slot)
                live += 1
        if all(s.state == "given_up" for s in self._slots):
            raise WorkerStartError(f"no collection worker could start: {self._slots[0].last_error}")

    # --- Backend -------------------------------------------------------------------------------------------------------------

    def free_slots(self) -> int:
        return 0 if self._stopping else sum(1 for s in self._slots if s.state == "idle")

    def workers_ready(self) -> int:
        return sum(1 for s in self._slots if s.state in ("idle", "busy"))

    def in_flight(self) -> int:
        return sum(1 for s in self._slots if s.state == "busy")

    def submit(self, tasks: list[SceneTask]) -> None:
        idle = [s for s in self._slots if s.state == "idle"]
        if len(tasks) > len(idle):
            raise ValueError(f"{len(tasks)} scenes for {len(idle)} idle workers")
        for slot, task in zip(idle, tasks, strict=False):
            assert slot.conn is not None
            slot.conn.send(("scene", task))
            slot.state, slot.task = "busy", task
            slot.deadline = time.monotonic() + self.pool.scene_timeout_s

    def _lost(self, slot: _Slot, reason: str, events: list[SceneEvent]) -> None:
        if slot.task is not None:
            events.append(SceneEvent("lost", slot.task, reason=reason))
            slot.task = None

    def _on_message(self, slot: _Slot, msg: tuple[Any, ...], events: list[SceneEvent]) -> None:
        kind = msg[0]
        if kind == "ready":
            slot.state, slot.start_failures = "idle", 0
            self._warm.append(float(msg[2]))
            log.info("worker %02d: ready after %.1f s (pid %s)", slot.index, msg[2], msg[1])
        elif kind == "done":
            if slot.task is not None and msg[1].scene_id == slot.task.scene_id:
                events.append(SceneEvent("done", slot.task, summary=msg[1]))
            slot.task, slot.state = None, "idle"
        elif kind == "error":
            log.warning("worker %02d: scene %s raised:\n%s", slot.index, msg[1], msg[2])
            self._lost(slot, f"worker error: {msg[2].strip().splitlines()[-1]}", events)
            slot.state = "idle"
        elif kind == "fatal":
            slot.last_error = str(msg[1])
            log.error("worker %02d could not start: %s", slot.index, msg[1])

    def _on_exit(self, slot: _Slot, events: list[SceneEvent]) -> None:
        was = slot.state
        proc = slot.process
        self._reap(slot, kill=True)
        code = proc.exitcode if proc is not None else None
        if was == "starting":
            slot.start_failures += 1
            if not slot.last_error:
                slot.last_error = f"exited with code {code} while starting"
            if slot.start_failures >= MAX_START_FAILURES:
                slot.state = "given_up"
                log.error("worker %02d: given up after %d failed starts: %s", slot.index, slot.start_failures, slot.last_error)
        elif was == "busy":
            self.crashed += 1
            log.warning("worker %02d (pid %s) died (exit code %s) during scene %s", slot.index, slot.pid, code,
                        slot.task.scene_id if slot.task else "?")
            self._lost(slot, f"worker crashed (exit code {code})", events)

    def poll(self, timeout_s: float) -> list[SceneEvent]:
        events: list[SceneEvent] = []
        live = [s for s in self._slots if s.conn is not None]
        waitables: dict[Any, tuple[_Slot, str]] = {}
        for s in live:
            waitables[s.conn] = (s, "conn")
            waitables[s.process.sentinel] = (s, "exit")
        if waitables:
            now = time.monotonic()
            nearest = min((s.deadline for s in live if s.state in ("starting", "busy")), default=now + timeout_s)
            ready = wait(list(waitables), timeout=max(0.0, min(timeout_s, nearest - now)))
        else:
            time.sleep(timeout_s)
            ready = []
        exited = []
        for obj in ready:
            slot, what = waitables[obj]
            if what == "conn":
                self._drain(slot, events)
            else:
                exited.append(slot)
        for slot in exited:
            if slot.conn is not None:
                self._drain(slot, events)  # what it said before it died
            self._on_exit(slot, events)
        now = time.monotonic()
        for slot in self._slots:
            if slot.state in ("starting", "busy") and now > slot.deadline:
                what = "start" if slot.state == "starting" else f"scene {slot.task.scene_id if slot.task else '?'}"
                limit = self.pool.startup_timeout_s if slot.state == "starting" else self.pool.scene_timeout_s
                log.warning("worker %02d (pid %s) hung: no answer to its %s within %.0f s; killing it", slot.index, slot.pid,
                            what, limit)
                if slot.state == "busy":
                    self.hung += 1
                    self._lost(slot, f"worker hung (no result within {limit:.0f} s)", events)
                else:
                    slot.start_failures += 1
                    slot.last_error = f"no ready message within {limit:.0f} s"
                slot.state = "down" if slot.start_failures < MAX_START_FAILURES else "given_up"
                self._reap(slot, kill=True)
        return events

    def _drain(self, slot: _Slot, events: list[SceneEvent]) -> None:
        conn = slot.conn
        assert conn is not None
        try:
            while conn.poll():
                self._on_message(slot, conn.recv(), events)
        except (EOFError, OSError):
            pass  # the sentinel reports the exit

    def stop(self, *, grace_s: float) -> list[SceneEvent]:
        self._stopping = True
        events: list[SceneEvent] = []
        for slot in self._slots:
            if slot.conn is not None:
                try:
                    slot.conn.send(("stop",))
                except (BrokenPipeError, OSError):
                    pass
        end = time.monotonic() + grace_s
        while self.in_flight() and time.monotonic() < end:
            events += self.poll(min(0.25, max(0.0, end - time.monotonic())))
        events += self.kill()
        return events

    def kill(self) -> list[SceneEvent]:
        self._stopping = True
        events: list[SceneEvent] = []
        for slot in self._slots:
            if slot.conn is not None and slot.process is not None and not slot.process.is_alive():
                self._drain(slot, events)
            if slot.state == "busy":
                self._lost(slot, "stopped", events)
            if slot.process is not None:
                # a worker told to stop exits by itself once its scene is written; give it a moment, then kill it
                slot.process.join(timeout=2.0 if slot.state in ("idle",) else 0.0)
            self._reap(slot, kill=True)
            if slot.state != "given_up":
                slot.state = "down"
        return events

    def finish(self, writer: DatasetWriter) -> dict[str, object]:
        reports = merge_shard_dirs(writer, [self.shard(s.index) for s in self._slots], keep=self.pool.keep_shards)
        return {"shards": [r.to_dict() for r in reports], "crashed": self.crashed, "hung": self.hung}

    def warm_up_s(self) -> list[float]:
        return list(self._warm)


def merge_shard_dirs(writer: DatasetWriter, shards: list[Path], *, keep: bool) -> list[MergeReport]:
    """Merge each existing shard into ``writer``'s dataset; delete it afterwards unless ``keep`` or it held damaged rows."""
    reports = []
    for shard in shards:
        if not (shard / DB_NAME).is_file():
            continue
        report = merge_into(writer, shard)
        reports.append(report)
        if report.corrupt:
            log.warning("shard %s held %d damaged rows; it is kept for inspection", shard, len(report.corrupt))
        elif not keep:
            try:
                shutil.rmtree(shard)
            except OSError as exc:
                log.warning("shard %s merged but not removed: %s", shard, exc)
    for d in {s.parent for s in shards}:
        remove_if_empty(d)
    return reports


def remove_if_empty(folder: Path) -> None:
    """Remove the shards folder once every shard in it was merged (and removed)."""
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()


__all__ = ["LocalPool", "merge_shard_dirs", "remove_if_empty", "worker_main"]
