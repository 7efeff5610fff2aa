#!/usr/bin/env bash
# Provide a Vulkan device that SAPIEN accepts.
#
# SAPIEN creates render materials for every actor, so even state-only ManiSkill envs need Vulkan.
# On a machine without a GPU we use Mesa's software rasterizer (lavapipe); SAPIEN rejects
# lavapipe older than Mesa 24.3 (missing descriptorBindingPartiallyBound), so on Debian 12 we take
# mesa-vulkan-drivers from bookworm-backports, served by the mirror the machine already uses.
# Idempotent: exits at once when SAPIEN already finds a device (a GPU driver, or an earlier run).
#
# usage: scripts/setup_vulkan.sh PYTHON   (the interpreter that has sapien installed)
set -euo pipefail
PY=${1:-python3}

probe() { "$PY" -W ignore -c "import sapien; sapien.render.RenderSystem()" >/dev/null 2>&1; }

if probe; then
  echo "[vulkan] SAPIEN finds a rendering device: nothing to do"
  exit 0
fi
echo "[vulkan] no rendering device SAPIEN accepts; installing Mesa lavapipe"

SUDO=""
if [ "$(id -u)" != 0 ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "[vulkan] need root (or sudo) to install mesa-vulkan-drivers" >&2; exit 1
  fi
fi
export DEBIAN_FRONTEND=noninteractive
. /etc/os-release

if [ "${VERSION_CODENAME:-}" = "bookworm" ]; then
  # Same mirror as the machine's own Debian source: no host name is written here.
  uris=""; keyring="/usr/share/keyrings/debian-archive-keyring.gpg"
  if [ -f /etc/apt/sources.list.d/debian.sources ]; then
    uris=$(awk '/^URIs:/{u=$2} /^Suites:/ && / bookworm( |$)/{print u; exit}' /etc/apt/sources.list.d/debian.sources)
    k=$(awk '/^Signed-By:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources); [ -n "$k" ] && keyring=$k
  fi
  if [ -z "$uris" ] && [ -f /etc/apt/sources.list ]; then
    uris=$(awk '$1=="deb" && $3=="bookworm"{print $2; exit}' /etc/apt/sources.list)
  fi
  if [ -z "$uris" ]; then echo "[vulkan] cannot find the machine's Debian mirror" >&2; exit 1; fi
  printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' \
    "$uris" "$keyring" | $SUDO tee /etc/apt/sources.list.d/sarl-backports.sources >/dev/null
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1
else
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1
fi

if probe; then
  echo "[vulkan] lavapipe installed; SAPIEN finds a rendering device"
else
  echo "[vulkan] SAPIEN still finds no rendering device after installing Mesa:" >&2
  "$PY" -c "import sapien; sapien.render.RenderSystem()" >&2 || true
  exit 1
fi
