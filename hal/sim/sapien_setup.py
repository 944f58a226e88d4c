"""The one place that prepares Vulkan for SAPIEN and imports it. Every sim module gets sapien from here.

SAPIEN's import-time helper points VK_ICD_FILENAMES at its bundled NVIDIA ICD when none is set and no NVIDIA ICD is installed,
which hides Mesa's lavapipe (the CPU Vulkan driver). So, before the first ``import sapien``: if no NVIDIA ICD is installed
and the user set nothing, select lavapipe explicitly.
"""

from __future__ import annotations

import glob
import os
from types import ModuleType

from hal.errors import BackendUnavailableError

ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")


def find_icd(pattern: str) -> str | None:
    for d in ICD_DIRS:
        hits = sorted(glob.glob(os.path.join(d, pattern)))
        if hits:
            return hits[0]
    return None


def configure_vulkan() -> str | None:
    """Set VK_ICD_FILENAMES to lavapipe when no NVIDIA ICD is present and the user set none. Returns the ICD chosen."""
    for var in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES"):
        if os.environ.get(var):
            return os.environ[var]
    if find_icd("nvidia*.json"):
        return None  # a real GPU driver: let the loader pick it
    lvp = find_icd("lvp_icd*.json")
    if lvp:
        os.environ["VK_ICD_FILENAMES"] = lvp
    return lvp


def import_sapien() -> ModuleType:
    """Import sapien after configuring Vulkan; a clear error with the install hint when it is missing."""
    configure_vulkan()
    try:
        import sapien
    except ImportError as exc:
        raise BackendUnavailableError(
            f"the SAPIEN simulator is not importable: {exc}",
            hint="pip install 'vtgrasp[sim]'; for CPU rendering run scripts/install-system-deps.sh (Mesa lavapipe >= 24.3)",
        ) from exc
    return sapien
