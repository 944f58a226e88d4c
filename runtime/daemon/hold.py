"""Whether the gripper holds an object, the one state the daemon's safety rules turn on, kept in one place.

Three values: ``False`` (the fingers hold nothing), ``True`` (they hold the lifted object of the last grasp, or an object the
gripper reported at start) and ``None`` (unknown: a device failed mid-job; until the gripper's own detection or a person
says otherwise, the daemon acts as if something were held). The rules, each a method:

- a finished grasp leaves what its result says (:meth:`HoldState.after_grasp`); an opened gripper holds nothing
  (:meth:`released`); in sim every grasp starts from a fresh scene (:meth:`new_scene`);
- after an error on a real gripper nothing is known (:meth:`lost_track`); the gripper's status then settles it
  (:meth:`observed`: an activated gripper that detects no object holds nothing; one that detects an object after an error
  is holding it);
- a restarted daemon on the robot takes an object the gripper detects at start as held (:meth:`at_start`), so it never
  drops what it holds;
- no grasp may start while something is (or may be) held on a real gripper (:meth:`refusal`), and no recovery may reset it.

Thread-safe: the worker thread writes, the API's status reads.
"""

from __future__ import annotations

import logging
import threading

from hal.types import GripperStatus

log = logging.getLogger(__name__)


class HoldState:
    """The daemon's belief about the gripper's load. ``real_gripper``: on a simulated one nothing outlives its scene."""

    def __init__(self, *, real_gripper: bool) -> None:
        self.real_gripper = real_gripper
        self._lock = threading.Lock()
        self._holding: bool | None = False

    @property
    def value(self) -> bool | None:
        with self._lock:
            return self._holding

    def _set(self, value: bool | None) -> None:
        with self._lock:
            self._holding = value

    def at_start(self, status: GripperStatus | None) -> None:
        """The gripper's status when the daemon starts (None: it could not be read, so nothing is known)."""
        if not self.real_gripper:
            self._set(False)
            return
        if status is None:
            self._set(None)
            return
        held = bool(status.activated and status.object_detected)
        if held:
            log.warning("the gripper reports an object at start: holding it until POST /release")
        self._set(held)

    def new_scene(self) -> None:
        """Sim: a fresh scene, nothing in the (simulated) hand."""
        if not self.real_gripper:
            self._set(False)

    def after_grasp(self, holding: bool) -> None:
        self._set(bool(holding))

    def released(self) -> None:
        self._set(False)

    def lost_track(self) -> None:
        """A device failed mid-job: on a real gripper the load is unknown until the gripper or a person says."""
        if self.real_gripper:
            self._set(None)

    def observed(self, status: GripperStatus) -> None:
        """A probe of the gripper: its object detection settles what is held."""
        with self._lock:
            if self._holding is not False and status.activated and not status.object_detected:
                if self._holding:
                    log.warning("the held object is gone (no object detected any more)")
                self._holding = False
            elif self._holding is None and status.activated and status.object_detected:
                log.warning("after an error the gripper reports an object: holding it until POST /release")
                self._holding = True

    def refusal(self) -> str | None:
        """Why a grasp (or a reset) may not start now, or None."""
        holding = self.value
        if holding is False or not self.real_gripper:
            return None
        what = "holds the object of the last grasp" if holding else "may hold an object (after an error)"
        return f"the gripper {what}: POST /release first"


__all__ = ["HoldState"]
