"""Progress of a collection run: counts, a windowed rate and an ETA, and the bar the CLI draws from them.

The driver updates a :class:`Progress` as scenes finish and hands snapshots (:class:`ProgressState`) to a callback; the
counting is pure. ``vtgrasp collect`` passes a :class:`CollectionBar`: a tqdm bar over the scenes (tqdm's own rate and
ETA), with the grasp counts, the positive share and the windowed grasp rate beside it. The bar draws only on a terminal:
off one (CI, a log file) it stays quiet and the command's summary line says what happened.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any, TextIO

from tqdm import tqdm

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


def bar_postfix(state: ProgressState) -> str:
    """What the bar shows beside tqdm's counts: ``486 grasps (61% +), 3.10 grasps/s, 2 ready, 2 in flight``."""
    pos = f"{100.0 * state.positives / state.grasps:.0f}% +" if state.grasps else "-- +"
    rate = "--" if state.grasps_per_s is None else f"{state.grasps_per_s:.2f}"
    parts = [f"{state.grasps} grasps ({pos})", f"{rate} grasps/s", f"{state.workers_ready} ready",
             f"{state.scenes_in_flight} in flight"]
    if state.scenes_failed:
        parts.append(f"{state.scenes_failed} failed")
    if state.retried:
        parts.append(f"{state.retried} retried")
    if state.stopping:
        parts.append("stopping (Ctrl-C again to abort)")
    return ", ".join(parts)


class CollectionBar:
    """A callback for the driver's progress states: a tqdm bar over the run's scenes on ``stream``. ``enabled``: None
    draws only when ``stream`` is a terminal (tqdm's rule), True / False force it."""

    def __init__(self, stream: TextIO, *, enabled: bool | None = None) -> None:
        self.stream = stream
        self.enabled = stream.isatty() if enabled is None else enabled
        self._bar: tqdm[Any] | None = None

    def __call__(self, state: ProgressState) -> None:
        if not self.enabled:
            return
        done = state.scenes_done + state.scenes_failed
        if self._bar is None:  # scenes complete before this run started count as done, not as this run's rate
            self._bar = tqdm(total=state.scenes_total, initial=done, unit="scene", desc="collect", file=self.stream,
                             dynamic_ncols=True, smoothing=0.1)
        self._bar.set_postfix_str(bar_postfix(state), refresh=False)
        self._bar.update(done - self._bar.n)

    def end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


__all__ = ["CollectionBar", "Progress", "ProgressState", "RATE_WINDOW_S", "bar_postfix", "format_duration"]
