#!/usr/bin/env bash
# Install the system packages that ManiSkill/SAPIEN CPU rendering needs.
# Idempotent: does nothing when a usable Vulkan ICD (GPU or lavapipe from Mesa >= 24) is present.
# On Debian 12 the stock Mesa 22.3 lavapipe is rejected by SAPIEN, so Mesa comes from bookworm-backports.
set -euo pipefail

have_lvp() {
  [ -f /usr/share/vulkan/icd.d/lvp_icd.json ] || return 1
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || echo 0)
  dpkg --compare-versions "$v" ge 24 2>/dev/null
}

if ls /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json >/dev/null 2>&1; then
  echo "[setup_system] NVIDIA Vulkan ICD found; no CPU renderer needed."
  exit 0
fi
if have_lvp; then
  echo "[setup_system] lavapipe (Mesa $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)) already installed."
  exit 0
fi
if ! command -v apt-get >/dev/null; then
  echo "[setup_system] no apt-get: install a Vulkan driver (Mesa >= 24 lavapipe or a GPU driver) by hand." >&2
  exit 0
fi
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
. /etc/os-release
if [ "${VERSION_CODENAME:-}" = "bookworm" ]; then
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    echo "[setup_system] adding bookworm-backports to apt sources"
    printf 'Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
      | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
else
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libegl1 libgl1 libglib2.0-0 >/dev/null || true
echo "[setup_system] installed mesa-vulkan-drivers $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)"
