#!/usr/bin/env bash
# Makes sure a Vulkan driver is there. Without a GPU that is Mesa's software
# driver lavapipe (Debian/Ubuntu package mesa-vulkan-drivers); installed here
# when running as root and missing.
#
#   bash scripts/ensure-vulkan.sh [DEB_DIR]
#
# DEB_DIR: a folder holding the Vulkan loader's .deb (scripts/gpu-bundle.sh
# packs one), unpacked into / where the machine has no loader: for a
# machine with a GPU driver but no loader and no package registry.
# A driver named by VK_DRIVER_FILES or VK_ICD_FILENAMES counts as there.
set -euo pipefail
debs="${1:-}"
have_loader() {
  [ -n "$(ldconfig -p 2>/dev/null | grep 'libvulkan.so.1' || true)" ]
}
have_icd() {
  local f found=""
  for f in /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json; do
    [ -e "$f" ] && found=1
  done
  local named="${VK_DRIVER_FILES:-${VK_ICD_FILENAMES:-}}"
  for f in ${named//:/ }; do
    [ -e "$f" ] && found=1
  done
  [ -n "$found" ] && have_loader
}
if have_icd; then
  exit 0
fi
if [ -n "$debs" ] && ! have_loader && [ "$(id -u)" = 0 ]; then
  for f in "$debs"/libvulkan1_*.deb; do
    if [ -e "$f" ]; then
      echo "unpacking the Vulkan loader $f..." >&2
      dpkg -x "$f" /
    fi
  done
  ldconfig
  have_icd && exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing a Vulkan driver (mesa-vulkan-drivers: lavapipe)..." >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
  have_icd && exit 0
fi
echo "no Vulkan driver found: install one, e.g. 'sudo apt-get install mesa-vulkan-drivers' (lavapipe)" >&2
exit 1
