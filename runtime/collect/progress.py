"""Progress of a collection run: counts, a windowed rate and an ETA, and the one-line bar the CLI draws from them.

Pure: nothing here writes anywhere. The driver updates a :class:`Progress` as scenes finish and hands snapshots
(:class:`ProgressState`) to a callback; ``vtgrasp collect`` renders them with :func:`format_bar` on stderr.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

RATE_WINDOW_S = 60.0  # the rate (and so the ETA) is measured over the scenes finished in the last minute


@dataclass(frozen=True)
class ProgressState:
    scenes_total: int  # scenes of the run (0 .. scenes-1), including those complete before it started
    scenes_done: int  # complete (before or during this run)
    scenes_failed: int  # recorded as failed in this run
    scenes_in_flight: int
    retried: int  # scenes re-queued after their worker crashed or hung
    grasps: int  # labelled grasps collected in this run
    positives: int
    negatives: int
    workers_ready: int
    elapsed_s: float  # since the run started
    grasps_per_s: float | None  # over the last RATE_WINDOW_S (None until a scene finished)
    eta_s: float | None
    stopping: bool = False

    @property
    def fraction(self) -> float:
        return 1.0 if self.scenes_total == 0 else (self.scenes_done + self.scenes_failed) / self.scenes_total

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Progress:
    """Running counts of a collection and the window the rate is measured over."""

    def __init__(self, *, scenes_total: int, scenes_done: int, now: float | None = None) -> None:
        self.t_run = time.monotonic() if now is None else now  # the run's start: elapsed time counts from here
        self.t0 = self.t_run  # rates count from here (moved to the first worker's readiness by started())
        self.scenes_total = scenes_total
        self.scenes_done = scenes_done
        self.scenes_failed = 0
        self.retried = 0
        self.grasps = 0
        self.positives = 0
        self.negatives = 0
        self._window: deque[tuple[float, int, int]] = deque()  # (time, scenes, grasps) of each finished scene

    def started(self, now: float | None = None) -> None:
        """The first worker is ready: rates are measured from here (start-up and warm-up are not collection)."""
        self.t0 = time.monotonic() if now is None else now

    def scene_finished(self, *, grasps: int, positives: int, failed: bool = False, now: float | None = None) -> None:
        t = time.monotonic() if now is None else now
        if failed:
            self.scenes_failed += 1
        else:
            self.scenes_done += 1
        self.grasps += grasps
        self.positives += positives
        self.negatives += grasps - positives
        self._window.append((t, 1, grasps))
        while self._window and self._window[0][0] < t - RATE_WINDOW_S:
            self._window.popleft()

    def rates(self, now: float) -> tuple[float | None, float | None]:
        """(grasps per second, scenes per second) over the window, measured from the run's start while it is younger."""
        if not self._window:
            return None, None
        start = max(self.t0, now - RATE_WINDOW_S)
        span = max(now - start, 1e-6)
        recent = [w for w in self._window if w[0] >= start]
        return sum(w[2] for w in recent) / span, sum(w[1] for w in recent) / span

    def state(self, *, in_flight: int, workers_ready: int, stopping: bool = False, now: float | None = None) -> ProgressState:
        t = time.monotonic() if now is None else now
        gps, sps = self.rates(t)
        remaining = self.scenes_total - self.scenes_done - self.scenes_failed
        eta = None if not sps else remaining / sps
        return ProgressState(
            scenes_total=self.scenes_total, scenes_done=self.scenes_done, scenes_failed=self.scenes_failed,
            scenes_in_flight=in_flight, retried=self.retried, grasps=self.grasps, positives=self.positives,
            negatives=self.negatives, workers_ready=workers_ready, elapsed_s=t - self.t_run, grasps_per_s=gps, eta_s=eta,
            stopping=stopping,
        )


def format_duration(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    s = max(0, int(round(seconds)))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def format_bar(state: ProgressState, *, width: int = 24) -> str:
    """``[#######.....] 120/400 scenes  486 grasps (61% +)  3.1 grasps/s  ETA 02:15  2 workers`` as one line."""
    filled = int(round(state.fraction * width))
    bar = "#" * filled + "." * (width - filled)
    pos = f"{100.0 * state.positives / state.grasps:.0f}% +" if state.grasps else "-- +"
    rate = "--" if state.grasps_per_s is None else f"{state.grasps_per_s:.2f}"
    extra = []
    if state.scenes_failed:
        extra.append(f"{state.scenes_failed} failed")
    if state.retried:
        extra.append(f"{state.retried} retried")
    if state.stopping:
        extra.append("stopping (Ctrl-C again to abort)")
    tail = ("  " + ", ".join(extra)) if extra else ""
    done = state.scenes_done + state.scenes_failed
    return (f"[{bar}] {done}/{state.scenes_total} scenes  {state.grasps} grasps ({pos})  {rate} grasps/s  "
            f"ETA {format_duration(state.eta_s)}  elapsed {format_duration(state.elapsed_s)}  "
            f"{state.workers_ready} ready, {state.scenes_in_flight} in flight{tail}")


__all__ = ["Progress", "ProgressState", "RATE_WINDOW_S", "format_bar", "format_duration"]
