"""Backends chosen by a ``type`` string in config, imported lazily so ``import hal`` imports no vendor library.

A backend class exposes ``config_class`` (its validated config dataclass) and takes ``(config, **deps)`` in its constructor
(``deps`` carries shared objects such as the sim world). The HAL's own backends are one line each in ``BACKENDS``.

Backends that live on a higher floor (the replay camera serves frames from the dataset format of :mod:`policy.dataset`) or
in another package are never named here, so this bottom floor imports nothing above it. They come in, as python-can's
interfaces do, through the ``vtgrasp.backends`` entry-point group (name ``"<category>.<type>"``, value ``"module:Class"``;
vtgrasp's own pyproject.toml declares ``camera.replay``), or at run time through :func:`register_backend`.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import Mapping
from typing import Any

from hal.config import config_from_dict
from hal.errors import BackendUnavailableError, ConfigError

# category -> type string -> "module:Class"
BACKENDS: dict[str, dict[str, str]] = {
    "gripper": {
        "robotiq": "hal.robotiq.driver:RobotiqGripper",
        "sim": "hal.sim.gripper:SimGripper",
    },
    "tactile": {
        "takktile": "hal.takktile.array:TakkTileArray",
        "sim": "hal.sim.tactile:SimTactileArray",
    },
    "camera": {
        "realsense": "hal.realsense.camera:RealSenseCamera",
        "sim": "hal.sim.camera:SimDepthCamera",
    },
    "arm": {
        "ur": "hal.ur.arm:URArm",
        "sim": "hal.sim.arm:SimArm",
    },
}

# top-level vendor module -> how to get it
INSTALL_HINTS: dict[str, str] = {
    "sapien": "pip install 'vtgrasp[sim]' (and Mesa lavapipe >= 24.3: scripts/install-system-deps.sh)",
    "pyrealsense2": "pip install 'vtgrasp[realsense]'",
    "rtde_control": "pip install 'vtgrasp[ur]'",
    "rtde_receive": "pip install 'vtgrasp[ur]'",
    "pymodbus": "pip install vtgrasp (pymodbus is a core dependency)",
    "can": "pip install vtgrasp (python-can is a core dependency)",
    "smbus2": "pip install vtgrasp (smbus2 is a core dependency)",
}


ENTRY_POINT_GROUP = "vtgrasp.backends"

_registered: dict[str, dict[str, str]] = {}


def register_backend(category: str, type_name: str, target: str) -> None:
    """Make ``type_name`` a backend of ``category`` (``target`` = ``"module:Class"``, imported when a config names it)."""
    if category not in BACKENDS:
        raise ConfigError("category", f"unknown device category {category!r}; known: {sorted(BACKENDS)}")
    if ":" not in target:
        raise ConfigError("target", f"must be 'module:Class', got {target!r}")
    _registered.setdefault(category, {})[type_name] = target


def _entry_point_backends(category: str) -> dict[str, str]:
    """``type -> "module:Class"`` for ``category`` from the installed packages' ``vtgrasp.backends`` entry points."""
    out: dict[str, str] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        cat, _, type_name = ep.name.partition(".")
        if cat == category and type_name:
            out[type_name] = ep.value
    return out


def backends(category: str) -> dict[str, str]:
    """Every backend of ``category``: the HAL's own, those of entry points, those registered at run time (later wins)."""
    table = BACKENDS.get(category)
    if table is None:
        raise ConfigError(f"{category}", f"unknown device category; known: {sorted(BACKENDS)}")
    return {**table, **_entry_point_backends(category), **_registered.get(category, {})}


def resolve(category: str, type_name: str) -> type[Any]:
    """Import and return the backend class for ``category``/``type_name``."""
    table = backends(category)
    target = table.get(type_name)
    if target is None:
        raise ConfigError(f"{category}.type", f"unknown backend {type_name!r}; known: {sorted(table)}")
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        missing = (exc.name or "").split(".")[0]
        hint = INSTALL_HINTS.get(missing, f"install the package that provides {missing!r}")
        raise BackendUnavailableError(
            f"backend {category}.type={type_name!r} needs {missing!r}, which is not importable: {exc}", hint=hint
        ) from exc
    return getattr(module, class_name)  # type: ignore[no-any-return]


def create(category: str, config: Mapping[str, Any], **deps: Any) -> Any:
    """Build the device that ``config`` describes. ``config['type']`` picks the backend; the rest is its config."""
    if "type" not in config:
        raise ConfigError(f"{category}.type", "is required", hint=f"one of {sorted(backends(category))}")
    fields = dict(config)
    type_name = str(fields.pop("type"))
    cls = resolve(category, type_name)
    cfg = config_from_dict(cls.config_class, fields, path=category)
    return cls(cfg, **deps)
