"""A background thread that keeps the newest gripper status fresh, so readers get it without a bus round trip.

Staleness is always visible: every sample carries its ``timestamp_s``; :meth:`StatusPoller.latest` raises StaleDataError when
the sample is older than the caller allows, and also when the last poll failed after the sample was taken (the link is known
to be down, so the old sample must not pass for the present). Poll failures are counted and kept, never hidden.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from hal.errors import HalError, StaleDataError
from hal.types import GripperStatus

logger = logging.getLogger(__name__)

_MAX_BACKOFF_S = 0.2  # between failed polls: a vanished port is retried at least 5 times a second


class StatusPoller:
    """Calls ``read()`` at ``rate_hz`` in a daemon thread and keeps the newest result."""

    def __init__(self, read: Callable[[], GripperStatus], *, rate_hz: float, name: str,
                 initial: GripperStatus | None = None) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self._read = read
        self.period_s = 1.0 / rate_hz
        self.name = name
        self._cond = threading.Condition()
        self._latest = initial
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.samples = 0
        self.errors = 0  # failed polls in total
        self.consecutive_errors = 0
        self.last_error: HalError | None = None
        self._last_error_t = 0.0
        self._fatal: BaseException | None = None

    # --- lifecycle ----------------------------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"poll {self.name}", daemon=True)
        self._thread.start()

    def stop(self, *, timeout_s: float = 2.0) -> None:
        """Stop the thread; waits at most ``timeout_s`` (a transaction in flight is bounded by the transport)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=timeout_s)
            if thread.is_alive():
                logger.warning("%s: polling thread did not stop within %.1f s", self.name, timeout_s)
        with self._cond:
            self._cond.notify_all()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    st = self._read()
                except HalError as exc:
                    with self._cond:
                        self.errors += 1
                        self.consecutive_errors += 1
                        self.last_error = exc
                        self._last_error_t = time.monotonic()
                        self._cond.notify_all()
                    if self.consecutive_errors == 1 or self.consecutive_errors % 100 == 0:
                        logger.warning("%s: status poll failed (%d in a row): %s", self.name, self.consecutive_errors, exc)
                    backoff = min(self.period_s * 2 ** min(self.consecutive_errors, 10), max(_MAX_BACKOFF_S, self.period_s))
                    self._stop.wait(backoff)
                    next_t = time.monotonic()
                    continue
                with self._cond:
                    if self.consecutive_errors:
                        logger.info("%s: status polling recovered after %d failed polls", self.name, self.consecutive_errors)
                    self._latest = st
                    self.samples += 1
                    self.consecutive_errors = 0
                    self._cond.notify_all()
                next_t += self.period_s
                delay = next_t - time.monotonic()
                if delay < -self.period_s:  # more than a period behind (slow link, stalled host): no catch-up burst
                    next_t = time.monotonic()
                if delay > 0:  # less than a period late: the next poll comes at once and the schedule holds
                    self._stop.wait(delay)
        except BaseException as exc:
            self._fatal = exc
            with self._cond:
                self._cond.notify_all()
            raise

    # --- readers ------------------------------------------------------------------------------------------------------

    def _check(self, st: GripperStatus | None, max_age_s: float | None) -> GripperStatus:
        if self._fatal is not None:
            raise StaleDataError(f"{self.name}: the polling thread died: {self._fatal!r}") from self._fatal
        if st is None:
            raise StaleDataError(f"{self.name}: no status polled yet", hint="connect() first") from self.last_error
        age = time.monotonic() - st.timestamp_s
        if self.consecutive_errors and self._last_error_t > st.timestamp_s:
            raise StaleDataError(
                f"{self.name}: the newest status is {age * 1000:.0f} ms old and the last {self.consecutive_errors} "
                f"poll(s) failed: {self.last_error}") from self.last_error
        if max_age_s is not None and age > max_age_s:
            raise StaleDataError(
                f"{self.name}: the newest status is {age * 1000:.0f} ms old (allowed {max_age_s * 1000:.0f} ms)")
        return st

    def latest(self, max_age_s: float | None = None) -> GripperStatus:
        """The newest sample; StaleDataError if it is older than ``max_age_s`` or the link failed since."""
        with self._cond:
            return self._check(self._latest, max_age_s)

    def wait_newer(self, after_t: float, *, timeout_s: float) -> GripperStatus:
        """The first sample taken after ``after_t`` (monotonic s); StaleDataError if none arrives within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                st = self._latest
                if self._fatal is not None or (st is not None and st.timestamp_s > after_t):
                    return self._check(st, None)
                if self.consecutive_errors and self._last_error_t > after_t:
                    return self._check(st, None)  # raises: the link failed after after_t
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set():
                    age = "none yet" if st is None else f"{(time.monotonic() - st.timestamp_s) * 1000:.0f} ms old"
                    raise StaleDataError(f"{self.name}: no new status within {timeout_s:.3g} s (newest: {age})") \
                        from self.last_error
                self._cond.wait(remaining)

    @property
    def age_s(self) -> float | None:
        """Age of the newest sample, or None before the first one."""
        with self._cond:
            return None if self._latest is None else time.monotonic() - self._latest.timestamp_s
