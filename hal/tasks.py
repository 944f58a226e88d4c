"""The paper's four manipulation tasks, named once for every floor (the simulator's labels, the task channel, the API)."""

from __future__ import annotations

TASKS: tuple[str, ...] = ("carry", "pour", "handover", "open")

__all__ = ["TASKS"]
