"""Errors of the perception floor.

Bad input arrays (wrong shape or dtype, NaN poses, an all-invalid depth image) raise :class:`PerceptionInputError`, a
:class:`hal.errors.ConfigError` (so also a ``ValueError``) that names the offending input instead of a config field. The CLI
maps it to exit code 2 like every other configuration problem.
"""

from __future__ import annotations

from hal.errors import ConfigError, HalError


class PerceptionInputError(ConfigError):
    """An input given to perception code is invalid; ``field`` names the input (``depth_m``, ``taxel_positions_cam``...)."""

    def __init__(self, name: str, message: str, *, hint: str | None = None) -> None:
        self.field = name
        HalError.__init__(self, f"input '{name}': {message}", hint=hint)
