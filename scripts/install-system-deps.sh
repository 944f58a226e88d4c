#!/usr/bin/env bash
# System packages vtgrasp needs on Debian 12 (bookworm) or 13 (trixie). Idempotent: skips what is present.
#  - python3 + venv (Debian 12 ships 3.11; sapien 3.0.3 and the pinned torch have wheels for it)
#  - Mesa lavapipe >= 24.3 so SAPIEN can render on a CPU (Debian 13 main; Debian 12 from bookworm-backports)
#  - socat (pty pairs for the serial emulators), can-utils and i2c-tools (bench-side debugging of real devices)
#  - libusb-1.0-0 (pyrealsense2 needs it to import)
#  - chromium + chromium-driver (the daemon's live page is tested in headless Chromium, driven by selenium; no browser
#    download: the test uses these two executables)
set -euo pipefail

need=()
have_pkg() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
mesa_ok() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge 24.3
}

if ! command -v python3 >/dev/null 2>&1 || ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then
  need+=(python3 python3-venv python3-pip)
fi
for p in socat can-utils i2c-tools libvulkan1 libusb-1.0-0 chromium chromium-driver; do have_pkg "$p" || need+=("$p"); done
mesa_ok || need+=(mesa-vulkan-drivers)

if [ ${#need[@]} -eq 0 ]; then
  echo "system packages: all present"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
. /etc/os-release
export DEBIAN_FRONTEND=noninteractive
if [ "${VERSION_CODENAME:-}" = "bookworm" ] && ! mesa_ok; then
  # Debian 12's own Mesa 22 lavapipe lacks VK_KHR_external_semaphore_fd; SAPIEN needs >= 24.3 from backports.
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/vtgrasp-backports.list >/dev/null
  fi
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1
else
  $SUDO apt-get update -qq
fi
rest=()
for p in "${need[@]}"; do [ "$p" = mesa-vulkan-drivers ] && mesa_ok && continue; rest+=("$p"); done
[ ${#rest[@]} -eq 0 ] || $SUDO apt-get install -y -qq "${rest[@]}"
mesa_ok || { echo "mesa-vulkan-drivers >= 24.3 could not be installed; SAPIEN will not find a rendering device" >&2; exit 1; }
echo "system packages: installed ${need[*]}"
